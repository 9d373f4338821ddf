"""Which recording a subject comes from, and which take became which dataset sequence.

`gsdata ingest` writes subjects/<S>/source.json (schema ingest-source) from the recording's
rig.json and manifest.json before the ingest steps run; the steps read it to find their
inputs. Sequence ids are the prompt ids (SA1, SX3, ...) when a prompt was read once, the take
name otherwise.
"""

from __future__ import annotations

import functools
import hashlib
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from capture.recording import RecordingLayout
from gsdata import schema
from gsdata.errors import GsdataError
from gsdata.layout import Layout, check_id
from gsdata.rig import Rig
from gsdata.step import Item


@dataclass(frozen=True)
class SuppliedTracking:
    """A sequence take's FLAME tracking that came with the recording (the synthetic speech rig's performance)."""

    path: str
    """NeRSemble tracking.npz, relative to the recording."""
    source: str
    """What it is: 'synthetic-ground-truth' (the tracking manifest's source)."""


@dataclass(frozen=True)
class SourceTake:
    take: str
    kind: str
    sequence: str | None
    """Dataset sequence id (sequence takes only)."""
    prompt_id: str | None
    cameras: tuple[str, ...]
    """Serials that delivered frames in this take."""
    tracking: SuppliedTracking | None = None
    """The take's tracking when the recording supplies it (then no step fits it)."""


@dataclass(frozen=True)
class IngestSource:
    subject: str
    recording: Path
    rig_sha256: str
    takes: tuple[SourceTake, ...]
    missing_cameras: tuple[str, ...]
    """Rig cameras that delivered nothing in any take of the subject."""

    @property
    def layout(self) -> RecordingLayout:
        return RecordingLayout(self.recording)

    def takes_of(self, kind: str) -> list[SourceTake]:
        return [t for t in self.takes if t.kind == kind]

    @property
    def tracking_supplied(self) -> bool:
        """The recording supplies the tracking of the subject's sequences (all of them: ingest refuses a mix)."""
        return any(t.tracking is not None for t in self.takes)

    def sequence_take(self, sequence: str) -> SourceTake:
        for t in self.takes:
            if t.sequence == sequence:
                return t
        raise GsdataError(f"source.json of {self.subject}: no take became sequence {sequence!r}")

    def to_json(self) -> dict:
        return {"subject": self.subject, "recording": str(self.recording), "rig_sha256": self.rig_sha256,
                "takes": [_take_json(t) for t in self.takes], "missing_cameras": list(self.missing_cameras)}

    @classmethod
    def from_json(cls, doc: dict) -> IngestSource:
        return cls(doc["subject"], Path(doc["recording"]), doc["rig_sha256"],
                   tuple(SourceTake(t["take"], t["kind"], t["sequence"], t.get("prompt_id"), tuple(t["cameras"]),
                                    SuppliedTracking(**t["tracking"]) if "tracking" in t else None)
                         for t in doc["takes"]), tuple(doc["missing_cameras"]))


def _take_json(t: SourceTake) -> dict:
    doc = {"take": t.take, "kind": t.kind, "sequence": t.sequence, "prompt_id": t.prompt_id,
           "cameras": list(t.cameras)}
    if t.tracking is not None:
        doc["tracking"] = {"path": t.tracking.path, "source": t.tracking.source}
    return doc


def read_source(path: Path) -> IngestSource:
    return IngestSource.from_json(schema.read(path, "ingest-source"))


def sources_from_recording(recording: Path) -> tuple[Rig, dict[str, IngestSource]]:
    """The rig and, per subject, what ingest will read. Errors name the file and the field;
    nothing is written, so a refused recording leaves the root as it was."""
    rec = RecordingLayout(Path(recording).absolute())
    if not rec.root.is_dir():
        raise GsdataError(f"{rec.root}: no such recording folder")
    rig = Rig.from_json(schema.read(rec.rig_file, "rig"))
    _refuse_repeats(rec.rig_file, "camera serial", rig.serials)
    manifest = schema.read(rec.manifest, "recording-manifest")
    _refuse_repeats(rec.manifest, "take", [t["take"] for t in manifest["takes"]])
    rig_sha = hashlib.sha256(rec.rig_file.read_bytes()).hexdigest()
    serials = set(rig.serials)
    by_subject: dict[str, list[dict]] = {}
    for take in manifest["takes"]:
        unknown = sorted(set(take["cameras"]) - serials)
        if unknown:
            raise GsdataError(f"{rec.manifest}: take {take['take']} has cameras {unknown} "
                              f"that {rec.rig_file} does not list")
        _check_prompt_id(rec.manifest, take)
        if take["kind"] == "sequence":
            _check_audio(rec, rig, take["take"])
        by_subject.setdefault(take["subject"], []).append(take)
    sources = {}
    for subject, takes in by_subject.items():
        counts = Counter(t.get("prompt_id") for t in takes if t["kind"] == "sequence")
        entries = []
        for t in takes:
            sequence = None
            if t["kind"] == "sequence":
                pid = t.get("prompt_id")
                sequence = pid if pid and counts[pid] == 1 else t["take"]
            present = tuple(s for s in rig.serials if s in t["cameras"] and t["cameras"][s]["frames"] > 0)
            entries.append(SourceTake(t["take"], t["kind"], sequence, t.get("prompt_id"), present,
                                      _supplied_tracking(rec, t)))
        _refuse_mixed_tracking(rec.manifest, subject, entries)
        _refuse_repeats(rec.manifest, f"subject {subject}: sequence", [e.sequence for e in entries if e.sequence],
                        hint="a take named like another take's prompt_id")
        seen = {s for e in entries for s in e.cameras}
        missing = tuple(s for s in rig.serials if s not in seen)
        sources[subject] = IngestSource(subject, rec.root, rig_sha, tuple(entries), missing)
    return rig, sources


@functools.lru_cache(maxsize=64)
def _source(path: str, mtime_ns: int) -> IngestSource:
    return read_source(Path(path))


def source_of(layout: Layout, subject: str) -> IngestSource:
    """The subject's source.json (what ingest read it from), cached while the file is unchanged."""
    path = layout.ingest_source(subject)
    return _source(str(path), path.stat().st_mtime_ns)


def _refuse_repeats(path: Path, what: str, values: list[str], hint: str = "") -> None:
    repeated = sorted(v for v, n in Counter(values).items() if n > 1)
    if repeated:
        raise GsdataError(f"{path}: {what} {', '.join(repeated)} is listed twice"
                          + (f" ({hint})" if hint else "") + "; each must be unique")


def _check_audio(rec: RecordingLayout, rig: Rig, take: str) -> None:
    """A sequence take's audio must have every channel rig.json names, at rig.json's rate.
    An absent or unreadable file is left to the ingest step, which fails that take alone."""
    from gsdata.media.wav import WavFormatError, wav_header

    path = rec.audio(take)
    try:
        n_channels, rate = wav_header(path)
    except (OSError, WavFormatError):
        return
    for channel in rig.channels:
        if channel.index >= n_channels:
            raise GsdataError(f"{path}: has {n_channels} channel(s); {rec.rig_file} puts the {channel.role!r} "
                              f"role on channel {channel.index} (0-based)")
    if rate != rig.sample_rate:
        raise GsdataError(f"{path}: sampled at {rate} Hz; {rec.rig_file} says the rig records at {rig.sample_rate} Hz")


def _supplied_tracking(rec: RecordingLayout, take: dict) -> SuppliedTracking | None:
    """A take's supplied tracking: a sequence take's file inside the recording."""
    doc = take.get("tracking")
    if doc is None:
        return None
    where = f"{rec.manifest}: take {take['take']}: tracking"
    if take["kind"] != "sequence":
        raise GsdataError(f"{where}: only a sequence take has tracking, this one is a {take['kind']} take")
    path = (rec.root / doc["path"]).resolve()
    if rec.root.resolve() not in path.parents or not path.is_file():
        raise GsdataError(f"{where}: {doc['path']!r} is not a file inside the recording")
    return SuppliedTracking(doc["path"], doc["source"])


def _refuse_mixed_tracking(manifest: Path, subject: str, takes: list[SourceTake]) -> None:
    """A subject's sequences are all tracked by the pipeline or all supplied: the fitting steps run per subject."""
    sequences = [t for t in takes if t.kind == "sequence"]
    bare = [t.take for t in sequences if t.tracking is None]
    if bare and len(bare) < len(sequences):
        raise GsdataError(f"{manifest}: subject {subject}: takes {', '.join(bare)} have no tracking while its other "
                          f"sequence takes supply theirs; a subject's tracking is supplied for every take or for none")


def tracking_supplied(layout: Layout, subject: str) -> bool:
    """Whether the subject's recording supplied its tracking (the synthetic speech rig): then calibration, mattes,
    landmarks, fitting, the export and the avatar are not planned for it, and `track-supplied` writes its
    tracking outputs."""
    return layout.ingest_source(subject).exists() and source_of(layout, subject).tracking_supplied


def fitted_only(layout: Layout, items: Iterable[Item]) -> Iterator[Item]:
    """The items of subjects whose tracking the pipeline fits (a step that only serves fitting keeps these)."""
    for item in items:
        if not tracking_supplied(layout, item.subject):
            yield item


def _check_prompt_id(manifest: Path, take: dict) -> None:
    """A sequence take's prompt_id names its dataset sequence, so it must be a valid id."""
    pid = take.get("prompt_id")
    if take["kind"] != "sequence" or pid is None:
        return
    try:
        check_id("sequence", pid)
    except GsdataError as exc:
        raise GsdataError(f"{manifest}: take {take['take']}: prompt_id {pid!r} cannot be a sequence id "
                          f"({exc})") from exc
