"""Typed readers of the reports the report pages show: the stage reports (reports/<step>/<item>.json) and
`gsdata eval`'s (reports/eval/<stage>.json), each read through its schema. The dataset files themselves
(meta.json, cameras.json, alignment) are read through gsdata.records."""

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
class EvalTable:
    """One table `gsdata eval` printed (an ablation): its title, column names and rows."""

    title: str
    columns: list[str]
    rows: list[list[float | int | bool | str | None]]


@dataclass(frozen=True)
class EvalReport:
    """What `gsdata eval` measured for one stage against the synthetic rig's ground truth
    (reports/eval/<stage>.json); the report shows it, it never reads the ground truth itself."""

    path: Path
    stage: str
    metrics: dict[str, float | int | bool | str | None]
    tables: list[EvalTable]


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
        if path.parent == layout.eval_reports_dir:
            continue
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


def eval_reports(layout: Layout) -> tuple[list[EvalReport], list[Unreadable]]:
    """Every `gsdata eval` report of the root (reports/eval/*.json), by stage; unreadable ones listed apart."""
    good: list[EvalReport] = []
    bad: list[Unreadable] = []
    for path in sorted(layout.eval_reports_dir.glob("*.json")):
        try:
            doc = schema.read(path, "eval-report")
        except GsdataError as e:
            bad.append(Unreadable(path, str(e)))
            continue
        good.append(EvalReport(path, doc["stage"], dict(doc["metrics"]),
                               [EvalTable(t["title"], list(t["columns"]), [list(r) for r in t["rows"]])
                                for t in doc["tables"]]))
    return good, bad
