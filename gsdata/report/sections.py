"""Parts every report page has: the pictures of its stage reports and one metric table per step; and
the summary of a report being built (the pages written, what could not be drawn)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from gsdata.layout import Layout
from gsdata.report import html as H
from gsdata.report.assets import Assets
from gsdata.report.config import ReportConfig
from gsdata.report.records import StageReport


@dataclass
class ReportSummary:
    index: Path
    pages: list[Path] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    """What could not be drawn (file and reason); the rest of the report is still written."""


def pictures(reports: list[StageReport], layout: Layout, assets: Assets, summary: ReportSummary) -> list[H.Figure]:
    figures = []
    for r in reports:
        for rel in r.pictures:
            src = layout.absolute(rel)
            if not src.is_file():
                summary.problems.append(f"{r.path}: picture {rel} does not exist")
                continue
            try:
                figures.append(assets.picture(src, rel.replace("/", "__"), f"{r.step} {r.label}: {Path(rel).name}"))
            except OSError as e:
                summary.problems.append(f"{src}: not a readable picture ({e})")
    return figures


def step_tables(reports: list[StageReport], config: ReportConfig,
                 links: Callable[[StageReport], str | None] | None = None) -> list[str]:
    by_step: dict[str, list[StageReport]] = defaultdict(list)
    for r in reports:
        by_step[r.step].append(r)
    body = []
    for step, rs in by_step.items():
        body += [f"<h3 id=\"step-{H.esc(step)}\">{H.esc(step)}</h3>", H.metric_table(rs, config.max_rows, links),
                 H.warnings_list(rs)]
    return body
