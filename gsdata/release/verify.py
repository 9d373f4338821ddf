"""`gsdata release verify DIR`: every archive, every member and every side file against the manifest's
sizes and SHA-256, and the manifest against its ed25519 signature."""

from __future__ import annotations

import os
import tarfile
from dataclasses import dataclass, field
from pathlib import Path

from gsdata.errors import GsdataError, SchemaError
from gsdata.release.archive import copy_member, hash_file, read_volume
from gsdata.release.manifest import ArchiveEntry, check_signature, read_manifest

MANIFEST = "manifest.json"
SIGNATURE = "manifest.json.sig"


@dataclass
class Verdict:
    """What verify found: each problem names the file (and member) and what was expected."""

    problems: list[str] = field(default_factory=list)
    archives: int = 0
    members: int = 0
    bytes: int = 0
    signed: str = "unsigned"

    @property
    def ok(self) -> bool:
        return not self.problems


def verify_release(directory: Path, trusted_key: str | None = None) -> Verdict:
    """Check a release folder; a manifest that cannot be read is the one error raised."""
    directory = Path(directory)
    manifest_path = directory / MANIFEST
    if not manifest_path.exists():
        raise GsdataError(f"{directory}: no {MANIFEST}: not a gsdata release folder")
    try:
        manifest = read_manifest(manifest_path)
    except SchemaError as exc:
        raise GsdataError(f"{manifest_path}: not a valid release manifest:\n{exc}") from exc
    verdict = Verdict()
    _signature(directory, manifest_path.read_bytes(), trusted_key, verdict)
    listed = {MANIFEST, SIGNATURE} | {a.path for a in manifest.archives} | {f.path for f in manifest.files}
    verdict.problems += [f"extra: {rel} (not in the manifest)" for rel in _files(directory) if rel not in listed]
    for f in manifest.files:
        _check_file(directory / f.path, f.path, f.size, f.sha256, verdict)
    for a in manifest.archives:
        check_archive(directory / a.path, a, verdict)
    return verdict


def verify_extracted(directory: Path, root: Path, parts: tuple[str, ...], trusted_key: str | None = None) -> Verdict:
    """Check the files of a root extracted from a release (the members of the archives of `parts`)
    against the release's manifest, and the manifest against its signature."""
    directory = Path(directory)
    manifest = read_manifest(directory / MANIFEST)
    verdict = Verdict()
    _signature(directory, (directory / MANIFEST).read_bytes(), trusted_key, verdict)
    for a in manifest.archives:
        if a.part in parts:
            verdict.archives += 1
            for m in a.members:
                _check_file(Path(root) / m.path, m.path, m.size, m.sha256, verdict)
                verdict.members += 1
    return verdict


def _signature(directory: Path, data: bytes, trusted: str | None, verdict: Verdict) -> None:
    sig = directory / SIGNATURE
    if not sig.exists():
        if trusted:
            verdict.problems.append(f"missing: {SIGNATURE} (a trusted key was given, the manifest is unsigned)")
        return
    problem = check_signature(data, sig, trusted)
    if problem:
        verdict.problems.append(f"corrupt: {problem}")
    else:
        verdict.signed = "signed by the trusted key" if trusted else "signed (checked against the key it names only)"


def _files(directory: Path) -> list[str]:
    out = []
    for dirpath, dirnames, filenames in os.walk(directory):
        dirnames.sort()
        rel = os.path.relpath(dirpath, directory).replace(os.sep, "/")
        out += [n if rel == "." else f"{rel}/{n}" for n in sorted(filenames)]
    return out


def _check_file(path: Path, rel: str, size: int, sha: str, verdict: Verdict) -> None:
    if not path.is_file():
        verdict.problems.append(f"missing: {rel}")
        return
    got_size, got_sha = hash_file(path)
    verdict.bytes += got_size
    if got_size != size:
        verdict.problems.append(f"corrupt: {rel}: {got_size} bytes, the manifest says {size}")
    elif got_sha != sha:
        verdict.problems.append(f"corrupt: {rel}: SHA-256 {got_sha}, the manifest says {sha}")


def check_archive(path: Path, entry: ArchiveEntry, verdict: Verdict) -> None:
    """The archive's own hash and, in the same pass, every member's name, order, size and hash."""
    if not path.is_file():
        verdict.problems.append(f"missing: {entry.path}")
        return
    verdict.archives += 1
    import zstandard

    expected = {m.path: m for m in entry.members}
    seen: set[str] = set()
    try:
        with read_volume(path, entry.compression == "zstd") as (raw, tar):
            for info in tar:
                seen.add(info.name)
                want = expected.get(info.name)
                if want is None or not info.isreg():
                    verdict.problems.append(f"extra: {entry.path}: member {info.name} (not in the manifest)")
                    continue
                sha = copy_member(tar, info, None)
                verdict.members += 1
                if info.size != want.size or sha != want.sha256:
                    verdict.problems.append(f"corrupt: {entry.path}: member {info.name}: {info.size} bytes, SHA-256 "
                                            f"{sha}; the manifest says {want.size} bytes, {want.sha256}")
            raw.drain()
    except (tarfile.TarError, zstandard.ZstdError, OSError, GsdataError, ValueError) as exc:
        verdict.problems.append(f"corrupt: {entry.path}: unreadable ({type(exc).__name__}: {exc})")
        return
    verdict.bytes += raw.size
    verdict.problems += [f"missing: {entry.path}: member {m}" for m in expected if m not in seen]
    if raw.size != entry.size or raw.sha.hexdigest() != entry.sha256:
        verdict.problems.append(f"corrupt: {entry.path}: {raw.size} bytes, SHA-256 {raw.sha.hexdigest()}; the "
                                f"manifest says {entry.size} bytes, {entry.sha256}")
