"""Typed readers of the files the report shows. Stage reports are read through the stage-report
schema. The camera, sequence-meta and alignment files have no gsdata-level reader yet (their
readers live in capture/), so the few fields shown are read here from the schema-checked JSON."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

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
