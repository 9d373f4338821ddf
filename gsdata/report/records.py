"""Typed readers of the files the report shows. Stage reports are read through the stage-report
schema. The camera, sequence-meta and alignment files have no gsdata-level reader yet (their
readers live in capture/), so the few fields shown are read here from the schema-checked JSON."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gsdata import schema
from gsdata.errors import GsdataError
from gsdata.layout import Layout


@dataclass(frozen=True)
class StageReport:
    """One step item's report (reports/<step>/<item>.json)."""

    path: Path
    step: str
    subject: str | None
    sequence: str | None
    camera: str | None
    status: str
    duration_s: float
    metrics: dict[str, float | int | bool | None]
    warnings: list[str]
    pictures: list[str]
    """Paths relative to the root."""
    details: dict

    @property
    def label(self) -> str:
        return "/".join(p for p in (self.subject, self.sequence, self.camera) if p) or "all"


@dataclass(frozen=True)
class Unreadable:
    """A report file that could not be read, and why (shown on the page, never fatal)."""

    path: Path
    error: str


def stage_reports(layout: Layout) -> tuple[list[StageReport], list[Unreadable]]:
    """Every stage report under reports/, sorted by step and item; unreadable ones listed apart."""
    good: list[StageReport] = []
    bad: list[Unreadable] = []
    for path in sorted(layout.reports_dir.glob("*/*.json")):
        try:
            doc = schema.read(path, "stage-report")
        except GsdataError as e:
            # Steps keep other JSON (calibrate's S1.calibration.json) beside their reports.
            if '"gsdata/stage-report@1"' in path.read_text(errors="replace")[:200]:
                bad.append(Unreadable(path, str(e)))
            continue
        item = doc["item"]
        good.append(StageReport(path, doc["step"], item["subject"], item["sequence"], item["camera"],
                                doc["status"], float(doc["duration_s"]), dict(doc["metrics"]),
                                list(doc["warnings"]), list(doc["pictures"]), dict(doc.get("details", {}))))
    return good, bad


@dataclass(frozen=True)
class Camera:
    """One calibrated camera: K and world_2_cam (OpenCV), image size in pixels."""

    serial: str
    width: int
    height: int
    K: np.ndarray
    world_2_cam: np.ndarray

    @property
    def centre(self) -> np.ndarray:
        R, t = self.world_2_cam[:3, :3], self.world_2_cam[:3, 3]
        return -R.T @ t


def read_cameras(path: Path) -> list[Camera]:
    """The cameras of a subject's cameras.json (schema gsdata/cameras@1)."""
    doc = schema.read(path, "cameras")
    return [Camera(serial, int(c["width"]), int(c["height"]), np.asarray(c["K"], float),
                   np.asarray(c["world_2_cam"], float)) for serial, c in sorted(doc["cameras"].items())]


@dataclass(frozen=True)
class FrameIssue:
    camera: str
    frame: int
    kind: str
    """'dropped', 'corrupt', ... as ingest names them."""


@dataclass(frozen=True)
class SequenceMeta:
    """The fields of meta.json the report draws: sync fit, frames, audio channels, issues."""

    path: Path
    text: str
    fps: float
    n_frames: int
    cameras: list[str]
    sample_rate: int
    speech_channel: int
    sync_channel: int
    offset_s: float | None
    drift_ppm: float | None
    issues: list[FrameIssue] = field(default_factory=list)


def read_meta(path: Path) -> SequenceMeta:
    doc = schema.read(path, "sequence-meta")
    audio, sync = doc["audio"], doc.get("sync") or {}
    issues = [FrameIssue(camera, int(i["frame"]), i["kind"])
              for camera, f in sorted(doc.get("frames", {}).items()) for i in f.get("issues", [])]
    return SequenceMeta(Path(path), doc.get("text", ""), float(doc["fps"]), int(doc["n_frames"]), list(doc["cameras"]),
                        int(audio["sample_rate"]), int(audio["speech_channel"]), int(audio["sync_channel"]),
                        sync.get("offset_s"), sync.get("drift_ppm"), issues)


@dataclass(frozen=True)
class Word:
    label: str
    start_s: float
    end_s: float


def read_words(path: Path) -> list[Word]:
    """The aligned words of alignment.json, in seconds of the sequence's speech audio."""
    doc = schema.read(path, "alignment")
    return [Word(w["label"], float(w["start_s"]), float(w["end_s"])) for w in doc.get("words", [])]
