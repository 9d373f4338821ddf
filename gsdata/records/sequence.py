"""A sequence's meta.json (schema ``sequence-meta``) as a typed record."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gsdata import schema
from gsdata.layout import Layout
from gsdata.step import subject_cameras


@dataclass(frozen=True)
class FrameIssue:
    """A frame that ingest could not use as recorded (dropped, corrupt, ...)."""

    frame: int
    kind: str
    detail: str


@dataclass(frozen=True)
class CameraFrames:
    """One camera's frames of a sequence: which are usable, and why the others are not."""

    valid: tuple[bool, ...]
    issues: tuple[FrameIssue, ...] = ()


@dataclass(frozen=True)
class SyncFit:
    """The audio-video clock fit: audio time = offset_s + frame time * (1 + drift_ppm * 1e-6)."""

    offset_s: float
    drift_ppm: float
    within_tolerance: bool
    residual_rms_s: float | None = None
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class ImageSize:
    width: int
    height: int


@dataclass(frozen=True)
class SequenceMeta:
    """What ingest recorded about one sequence (a take)."""

    subject: str
    sequence: str
    fps: float
    n_frames: int
    cameras: tuple[str, ...]
    """Serials that filmed the sequence, in the recording's order."""
    take: str | None = None
    prompt_id: str | None = None
    text: str | None = None
    """The prompt's text (None for free speech)."""
    frame_range: tuple[int, int] | None = None
    image_size: ImageSize | None = None
    """Full-resolution frame size (every camera of the rig films the same size)."""
    sync: SyncFit | None = None
    frames: dict[str, CameraFrames] = field(default_factory=dict)
    flags: tuple[str, ...] = ()
    audio: dict[str, Any] = field(default_factory=dict)
    """sample_rate, n_samples, speech_channel, sync_channel of the original audio."""

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> SequenceMeta:
        sync = doc.get("sync")
        size = doc.get("image_size")
        return cls(
            subject=doc["subject"], sequence=doc["sequence"], fps=float(doc["fps"]), n_frames=int(doc["n_frames"]),
            cameras=tuple(doc["cameras"]), take=doc.get("take"), prompt_id=doc.get("prompt_id"), text=doc.get("text"),
            frame_range=tuple(doc["frame_range"]) if "frame_range" in doc else None,
            image_size=ImageSize(int(size["width"]), int(size["height"])) if size else None,
            sync=SyncFit(offset_s=float(sync["offset_s"]), drift_ppm=float(sync["drift_ppm"]),
                         within_tolerance=bool(sync["within_tolerance"]), residual_rms_s=sync.get("residual_rms_s"),
                         notes=tuple(sync.get("notes", ()))) if sync else None,
            frames={c: CameraFrames(valid=tuple(bool(v) for v in f["valid"]),
                                    issues=tuple(FrameIssue(**i) for i in f.get("issues", ())))
                    for c, f in doc.get("frames", {}).items()},
            flags=tuple(doc.get("flags", ())), audio=dict(doc.get("audio", {})))


    @property
    def frame_issues(self) -> list[tuple[str, FrameIssue]]:
        """(camera, issue) for every frame issue, cameras in name order."""
        return [(c, i) for c, f in sorted(self.frames.items()) for i in f.issues]


def read_sequence_meta_file(path: Path) -> SequenceMeta:
    """A meta.json, validated against its schema (errors name the file)."""
    return SequenceMeta.from_json(schema.read(Path(path), "sequence-meta"))


def read_sequence_meta(layout: Layout, subject: str, sequence: str) -> SequenceMeta:
    """The sequence's meta.json, validated against its schema (errors name the file)."""
    return read_sequence_meta_file(layout.sequence_meta(subject, sequence))


def sequence_cameras(layout: Layout, subject: str, sequence: str) -> list[str]:
    """Cameras of the sequence (meta.json) that the subject's rig has, in meta.json's order."""
    rig = set(subject_cameras(layout, subject))
    return [c for c in read_sequence_meta(layout, subject, sequence).cameras if c in rig]
