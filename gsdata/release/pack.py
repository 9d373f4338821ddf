"""Build one release version: consent filtering, reproducible archives (reused by hash from the
previous version when unchanged), the manifest, its signature, the datasheet and Croissant file."""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from gsdata import __version__, atomic, console
from gsdata.dataset import now_iso
from gsdata.errors import GsdataError
from gsdata.fingerprint import Fingerprinter
from gsdata.layout import FORMAT_VERSION, Layout
from gsdata.release.archive import VolumeWriter, hash_file, member_bytes, tar_bytes
from gsdata.release.config import PackConfig, ReleaseConfig
from gsdata.release.consent import Decision, decide
from gsdata.release.manifest import ArchiveEntry, FileEntry, Manifest, MemberEntry, read_manifest, sign, write_manifest
from gsdata.release.parts import BY_NAME, check_parts
from gsdata.state import State

Provenance = dict[str, tuple[str, str]]


@dataclass(frozen=True)
class Slice:
    """The files of one part of one subject (sequence None) or one sequence."""

    subject: str
    sequence: str | None
    part: str
    files: tuple[Path, ...]


@dataclass(frozen=True)
class Released:
    """What `build_release` made."""

    directory: Path
    archives: tuple[ArchiveEntry, ...]
    decisions: tuple[Decision, ...]
    removed: tuple[dict, ...]
    signed_by: str | None


def refuse_synthetic(layout: Layout, subjects: list[str]) -> None:
    """A root whose tracking is the synthetic rig's own ground truth is a fixture: never released."""
    for s in subjects:
        for q in layout.sequences(s):
            path = layout.tracking_manifest(s, q)
            if path.exists() and json.loads(path.read_text()).get("source") == "synthetic-ground-truth":
                raise GsdataError(f"{path}: tracking is the synthetic rig's ground truth (source: "
                                  f"synthetic-ground-truth); such a root is a test fixture and is never released")


def provenance(layout: Layout) -> Provenance:
    """Root-relative output path -> (step, code version) of its last successful item."""
    out: Provenance = {}
    if not layout.state_db.exists():
        return out
    with State(layout.state_db, readonly=True) as state:
        for step in state.steps():
            for record in state.records(step).values():
                if record.status == "ok":
                    out.update(dict.fromkeys(record.outputs, (step, record.code_version)))
    return out


def _source(prov: Provenance, rel: str) -> tuple[str | None, str | None]:
    path = rel
    while path:
        if path in prov:
            return prov[path]
        path = path.rpartition("/")[0]
    return None, None


def slices(layout: Layout, decision: Decision) -> Iterator[Slice]:
    """Every non-empty slice of the parts the decision allows, in a fixed order."""
    s = decision.subject
    for name in decision.parts:
        part = BY_NAME[name]
        if part.subject_files is not None:
            files = tuple(sorted(part.subject_files(layout, s), key=layout.relative))
            if files:
                yield Slice(s, None, name, files)
        if part.sequence_files is not None:
            for q in layout.sequences(s):
                files = tuple(sorted(part.sequence_files(layout, s, q), key=layout.relative))
                if files:
                    yield Slice(s, q, name, files)


def volumes(files: tuple[Path, ...], limit: int) -> list[list[tuple[Path, int]]]:
    """Files cut, in order, into groups whose tar stays below `limit` bytes (a larger file alone)."""
    budget = int(limit * 0.99) - (1 << 16)  # zstd frames can outgrow incompressible input a little
    groups: list[list[tuple[Path, int]]] = [[]]
    body = 0  # tar bytes of the members of the last group
    for path in files:
        size = path.stat().st_size
        if groups[-1] and tar_bytes(body + member_bytes(size)) > budget:
            groups.append([])
            body = 0
        groups[-1].append((path, size))
        body += member_bytes(size)
    return groups


def archive_name(sl: Slice, volume: int, volumes_: int, compressed: bool) -> str:
    stem = "__".join(p for p in (sl.subject, sl.sequence, sl.part) if p)
    suffix = f".{volume:03d}" if volumes_ > 1 else ""
    return f"{sl.subject}/{stem}{suffix}.tar{'.zst' if compressed else ''}"


def _compressed(files: list[tuple[Path, int]], pack: PackConfig) -> bool:
    return not all(p.suffix.lower() in pack.stored_suffixes for p, _ in files)


class Packer:
    """Packs (with `writer`) or reuses each archive of a release into its staging folder."""

    def __init__(self, layout: Layout, config: ReleaseConfig, staging: Path, previous: Manifest | None,
                 writer: VolumeWriter):
        self.layout, self.config, self.staging, self.writer = layout, config, staging, writer
        self.previous = previous
        self.prev_dir = layout.release_dir(previous.version) if previous else None
        self.prev = {a.path: a for a in previous.archives} if previous else {}
        self.prov = provenance(layout)
        state = State(layout.state_db, readonly=True) if layout.state_db.exists() else None
        self.fp = Fingerprinter(state.known_files() if state else {})
        if state:
            state.close()

    def slice(self, sl: Slice) -> list[ArchiveEntry]:
        groups = volumes(sl.files, self.config.pack.split_bytes)
        out = []
        for i, group in enumerate(groups, 1):
            compressed = _compressed(group, self.config.pack)
            name = archive_name(sl, i, len(groups), compressed)
            files = [(self.layout.relative(p), p) for p, _ in group]
            out.append(self._reused(name, files) or self._packed(sl, name, files, i, len(groups), compressed))
        return out

    def _members(self, files: list[tuple[str, Path]]) -> list[tuple[str, int, str]]:
        return [(rel, os.stat(p).st_size, self.fp.file(os.fspath(p))) for rel, p in files]

    def _reused(self, name: str, files: list[tuple[str, Path]]) -> ArchiveEntry | None:
        old = self.prev.get(name)
        if not self.config.pack.reuse or old is None or self.prev_dir is None:
            return None
        src = self.prev_dir / name
        same_names = [m.path for m in old.members] == [r for r, _ in files]
        if not same_names or not src.is_file() or src.stat().st_size != old.size:
            return None
        if [(m.path, m.size, m.sha256) for m in old.members] != self._members(files):
            return None
        dest = self.staging / name
        dest.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(src, dest)
        except OSError:
            import shutil
            shutil.copyfile(src, dest)
        reused_from = old.reused_from or self.previous.version  # type: ignore[union-attr]
        return dataclasses.replace(old, reused_from=reused_from)

    def _packed(self, sl: Slice, name: str, files: list[tuple[str, Path]], volume: int, volumes_: int,
                compressed: bool) -> ArchiveEntry:
        dest = self.staging / name
        dest.parent.mkdir(parents=True, exist_ok=True)
        written = self.writer.volume(dest, files, self.config.pack.zstd_level if compressed else None)
        members = tuple(MemberEntry(m.path, m.size, m.sha256, *_source(self.prov, m.path)) for m in written.members)
        return ArchiveEntry(name, written.size, written.sha256, "zstd" if compressed else "none", sl.subject,
                            sl.sequence, sl.part, volume, volumes_, None, members)


def previous_manifest(layout: Layout, version: str, wanted: str) -> Manifest | None:
    """The named previous version, or the same version being rebuilt, or the newest other one."""
    if wanted:
        path = layout.release_manifest(wanted)
        if not path.exists():
            raise GsdataError(f"previous release {wanted!r}: no {path}")
        return read_manifest(path)
    if layout.release_manifest(version).exists():
        return read_manifest(layout.release_manifest(version))
    found = sorted((p.stat().st_mtime, p) for p in layout.releases_dir.glob("*/manifest.json"))
    return read_manifest(found[-1][1]) if found else None


def _removed(previous: Manifest | None, archives: list[ArchiveEntry], decisions: list[Decision]) -> list[dict]:
    if previous is None:
        return []
    now = {a.path for a in archives}
    why = {d.subject: d.reason for d in decisions if d.reason}
    return [{"path": a.path, "subject": a.subject,
             "reason": why.get(a.subject) or "no longer produced by the root"}
            for a in previous.archives if a.path not in now]


def _dropped(layout: Layout, subjects: list[str]) -> list[dict]:
    from gsdata.records.sequence import read_sequence_meta

    out = []
    for s in subjects:
        for q in layout.sequences(s):
            if not layout.sequence_meta(s, q).exists():
                continue
            meta = read_sequence_meta(layout, s, q)
            for cam, frames in sorted(meta.frames.items()):
                out += [{"subject": s, "sequence": q, "camera": cam, "frame": i.frame, "kind": i.kind}
                        for i in frames.issues]
    return out


def build_release(layout: Layout, config: ReleaseConfig, version: str, today: dt.date | None = None) -> Released:
    """Write ROOT/release/VERSION (replacing an older build of the same version only once complete)."""
    check_parts(config.parts, "release parts")
    subjects = layout.subjects()
    if not subjects:
        raise GsdataError(f"{layout.root}: no subjects to release")
    refuse_synthetic(layout, subjects)
    decisions = [decide(layout, s, config.parts, today or dt.datetime.now(dt.UTC).date()) for s in subjects]
    released = [d.subject for d in decisions if d.parts]
    if not released:
        raise GsdataError(f"{layout.root}: nothing to release: consent leaves out every subject ("
                          + "; ".join(f"{d.subject}: {d.reason}" for d in decisions) + ")")
    previous = previous_manifest(layout, version, config.previous)
    staging = layout.releases_dir / f".{version}.staging"
    atomic.remove_tree(staging)
    staging.mkdir(parents=True)
    try:
        archives, body, signed_by = _stage(layout, config, version, previous, decisions, staging)
    except BaseException:
        atomic.remove_tree(staging)  # a failed build leaves nothing half-made beside the published ones
        raise
    final = layout.release_dir(version)
    atomic.publish(staging, final, layout.state_dir / "trash" / f"release-{version}")
    atomic.remove_tree(layout.state_dir / "trash" / f"release-{version}")
    return Released(final, tuple(archives), tuple(decisions), tuple(body["removed"]), signed_by)


def _stage(layout: Layout, config: ReleaseConfig, version: str, previous: Manifest | None,
           decisions: list[Decision], staging: Path) -> tuple[list[ArchiveEntry], dict, str | None]:
    """Pack the archives, describe them and write the (signed) manifest into `staging`."""
    from gsdata.release.describe import write_descriptions

    archives: list[ArchiveEntry] = []
    with VolumeWriter() as writer:  # the last volumes' fsyncs overlap the descriptions; all done on leaving
        packer = Packer(layout, config, staging, previous, writer)
        for d in decisions:
            for sl in slices(layout, d):
                archives += packer.slice(sl)
                console.say(f"release {version}: {archives[-1].path}"
                            f"{' (reused from ' + archives[-1].reused_from + ')' if archives[-1].reused_from else ''}")
        body = _body(layout, config, version, previous, decisions, archives)
        side = write_descriptions(layout, config, version, body, staging)
    body["files"] = [FileEntry(p.name, *hash_file(p)).__dict__ for p in side]
    data = write_manifest(staging / "manifest.json", body)
    signed_by = sign(data, config.signing_key, staging / "manifest.json.sig") if config.signing_key else None
    return archives, body, signed_by


def _body(layout: Layout, config: ReleaseConfig, version: str, previous: Manifest | None,
          decisions: list[Decision], archives: list[ArchiveEntry]) -> dict:
    """The manifest's contents, but for the side files' entries."""
    released = [d.subject for d in decisions if d.parts]
    removed = _removed(previous, archives, decisions)
    return {"name": config.name, "version": version, "created": now_iso(), "gsdata_version": __version__,
            "dataset_format_version": FORMAT_VERSION, "previous": previous.version if previous else None,
            "parts": list(config.parts), "subjects": released,
            "licences": {d.subject: d.licence for d in decisions if d.parts and d.licence},
            "excluded": [{"subject": d.subject, "parts": list(d.excluded), "reason": d.reason}
                         for d in decisions if d.excluded],
            "removed": removed, "archives": [a.to_json() for a in archives],
            "dropped_frames": _dropped(layout, released)}
