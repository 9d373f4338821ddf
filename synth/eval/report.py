"""What an evaluator returns beyond its metrics, and the eval report `gsdata eval` writes of it.

An evaluator returns either a plain ``{name: number or bool}`` or an `Evaluation`: the same metrics plus
details (what ran: backbones, weight files, notes) and tables (e.g. an ablation table). `gsdata eval`
prints the tables and writes everything to ``reports/eval/<stage>.json`` (Layout.eval_report).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

from gsdata import schema
from gsdata.layout import Layout

Cell = str | float | int | bool | None


@dataclass(frozen=True)
class Table:
    """A titled table of rows, printed as Markdown."""

    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[Cell, ...], ...]

    def __post_init__(self) -> None:
        for row in self.rows:
            if len(row) != len(self.columns):
                raise ValueError(f"table {self.title!r}: row {row!r} has {len(row)} cells, {len(self.columns)} columns")

    def text(self) -> str:
        cells = [list(self.columns)] + [[_cell(c) for c in row] for row in self.rows]
        widths = [max(len(r[i]) for r in cells) for i in range(len(self.columns))]
        line = lambda r: "| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |"  # noqa: E731
        return "\n".join([self.title, "", line(cells[0]), "|" + "|".join("-" * (w + 2) for w in widths) + "|",
                          *(line(r) for r in cells[1:])])


def _cell(value: Cell) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.4f}" if abs(value) < 10 else f"{value:.2f}"
    return str(value)


@dataclass(frozen=True)
class Evaluation:
    metrics: dict[str, Cell]
    """{name: number or bool}, as `gsdata eval --json` prints them."""
    details: dict[str, object] = field(default_factory=dict)
    """JSON-ready facts about how the numbers were made (networks, weight files, notes)."""
    tables: tuple[Table, ...] = ()


def as_evaluation(result: dict | Evaluation) -> Evaluation:
    return result if isinstance(result, Evaluation) else Evaluation(metrics=dict(result))


def write_report(layout: Layout, stage: str, evaluation: Evaluation, metrics: dict[str, Cell]) -> Path:
    """reports/eval/<stage>.json (schema eval-report) with the (JSON-safe) ``metrics``, the details and the tables."""
    path = layout.eval_report(stage)
    doc = {"stage": stage, "metrics": metrics, "details": evaluation.details,
           "tables": [{**asdict(t), "text": t.text()} for t in evaluation.tables]}
    path.parent.mkdir(parents=True, exist_ok=True)
    schema.write(path, "eval-report", json.loads(json.dumps(_json_safe(doc), default=str, allow_nan=False)))
    return path


def _json_safe(value: object) -> object:
    """NaN and infinities as null (JSON has neither)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value
