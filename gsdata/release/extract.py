"""`gsdata release extract DIR --to ROOT`: unpack a release safely, resumably and idempotently.

Safe: only regular files whose names are relative, free of '..', and listed in the manifest with the
same size and SHA-256 are written; an archive is staged inside ROOT and its files are moved into place
only once the whole archive checked out, so a refused archive leaves nothing behind, and nothing is
ever written outside ROOT. Resumable: a finished archive leaves a marker; a killed run redoes only the
archive it was in."""

from __future__ import annotations

import os
import shutil
import tarfile
from dataclasses import dataclass, field
from pathlib import Path

from gsdata import atomic, console
from gsdata.dataset import init_root
from gsdata.errors import GsdataError
from gsdata.layout import Layout
from gsdata.release.archive import copy_member, read_volume
from gsdata.release.manifest import ArchiveEntry, check_signature, read_manifest
from gsdata.release.verify import SIGNATURE

_REGULAR = (tarfile.REGTYPE, tarfile.AREGTYPE)


class Refused(GsdataError):
    """An archive (or one of its members) extract will not write."""


@dataclass
class Extracted:
    """What one extract run did."""

    extracted: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)
    files: int = 0
    bytes: int = 0


def unsafe_name(name: str) -> str:
    """Why a member name may not be written under a target folder ('' when it may)."""
    if not name or "\x00" in name:
        return "an empty name"
    if name.startswith("/") or (len(name) > 1 and name[1] == ":"):
        return "an absolute path"
    if "\\" in name:
        return "a backslash in the name"
    if any(p in ("", ".", "..") for p in name.split("/")):
        return "a '..', '.' or empty path component"
    return ""


def _inside(target: Path, rel: str) -> bool:
    """No folder between `target` and the member's place is a link (checked before any is created)."""
    folder = target
    for part in rel.split("/")[:-1]:
        folder = folder / part
        if folder.is_symlink():
            return False
        if not folder.exists():
            return True
    return True


def extract_release(directory: Path, target: Path, parts: tuple[str, ...], max_bytes: int,
                    trusted_key: str | None = None) -> Extracted:
    """Extract the archives of `parts` from a release folder into the root `target`."""
    directory = Path(directory)
    manifest = read_manifest(directory / "manifest.json")
    sig = directory / SIGNATURE
    if sig.exists() or trusted_key:
        problem = check_signature((directory / "manifest.json").read_bytes(), sig, trusted_key) if sig.exists() \
            else f"{SIGNATURE}: missing (a trusted key was given)"
        if problem:
            raise GsdataError(f"{directory}: refusing to extract: {problem}")
    layout = init_root(Path(target))
    archives = [a for a in manifest.archives if a.part in parts]
    done = layout.extract_state_dir / "done"
    todo = [a for a in archives if not _finished(layout, a, done)]
    need = sum(m.size for a in todo for m in a.members)
    if need > max_bytes:
        raise GsdataError(f"{directory}: extracting {need} bytes exceeds the limit of {max_bytes} (max_extract_bytes)")
    free = shutil.disk_usage(layout.root).free
    if need > free:
        raise GsdataError(f"{layout.root}: {need} bytes to extract, {free} free")
    out = Extracted(skipped=[a.path for a in archives if a not in todo])
    for a in todo:
        try:
            out.files += _extract(directory / a.path, a, layout)
        except Refused as exc:
            out.refused.append(str(exc))
            console.say(f"extract: refused {exc}")
            continue
        out.bytes += sum(m.size for m in a.members)
        done.mkdir(parents=True, exist_ok=True)
        atomic.write_text(done / a.sha256, a.path + "\n")
        out.extracted.append(a.path)
    return out


def _finished(layout: Layout, a: ArchiveEntry, done: Path) -> bool:
    if not (done / a.sha256).exists():
        return False
    for m in a.members:
        path = layout.root / m.path
        if not path.is_file() or path.stat().st_size != m.size:
            return False
    return True


def _extract(path: Path, entry: ArchiveEntry, layout: Layout) -> int:
    for m in entry.members:
        why = unsafe_name(m.path)
        if why:
            raise Refused(f"{entry.path}: member {m.path!r}: {why}")
    stage = layout.extract_state_dir / "staging" / entry.sha256
    atomic.remove_tree(stage)
    stage.mkdir(parents=True)
    try:
        _stage(path, entry, stage)
        for m in entry.members:
            if not _inside(layout.root, m.path):
                raise Refused(f"{entry.path}: member {m.path!r}: its folder leads outside {layout.root} (a link)")
        for m in entry.members:
            final = layout.root / m.path
            final.parent.mkdir(parents=True, exist_ok=True)
            os.replace(stage / m.path, final)
    finally:
        atomic.remove_tree(stage)
    return len(entry.members)


def _stage(path: Path, entry: ArchiveEntry, stage: Path) -> None:
    import zstandard

    if not path.is_file():
        raise Refused(f"{entry.path}: missing from the release folder")
    expected = {m.path: m for m in entry.members}
    seen: set[str] = set()
    try:
        with read_volume(path, entry.compression == "zstd") as (raw, tar):
            for info in tar:
                why = unsafe_name(info.name) or ("" if info.type in _REGULAR else "not a regular file (a link, "
                                                 "device, folder or fifo)")
                want = expected.get(info.name)
                if not why and (want is None or info.name in seen):
                    why = "not in the manifest" if want is None else "listed twice"
                if not why and info.size != want.size:
                    why = f"{info.size} bytes, the manifest says {want.size}"
                if why:
                    raise Refused(f"{entry.path}: member {info.name!r}: {why}")
                seen.add(info.name)
                dest = stage / info.name
                dest.parent.mkdir(parents=True, exist_ok=True)
                with open(dest, "wb") as fh:
                    sha = copy_member(tar, info, fh)
                if sha != want.sha256:
                    raise Refused(f"{entry.path}: member {info.name!r}: SHA-256 {sha}, the manifest says {want.sha256}")
            raw.drain()
    except (tarfile.TarError, zstandard.ZstdError, OSError) as exc:
        raise Refused(f"{entry.path}: unreadable ({type(exc).__name__}: {exc})") from exc
    missing = sorted(set(expected) - seen)
    if missing:
        raise Refused(f"{entry.path}: members missing from the archive: {', '.join(missing[:5])}")
    if raw.sha.hexdigest() != entry.sha256:
        raise Refused(f"{entry.path}: SHA-256 {raw.sha.hexdigest()}, the manifest says {entry.sha256}")
