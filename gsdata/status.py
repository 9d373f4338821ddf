"""`gsdata status`: what is fresh, stale, missing or failed, per step and subject."""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field

from gsdata import console
from gsdata.layout import Layout
from gsdata.planner import PlannedItem
from gsdata.scheduler import plan_all
from gsdata.state import State

STATES = ("fresh", "stale", "missing", "failed")


@dataclass
class StatusTable:
    counts: dict[str, dict[str, dict[str, int]]] = field(default_factory=dict)
    """step -> subject ('-' for steps without a subject axis) -> state -> count."""
    failures: list[tuple[str, str, str]] = field(default_factory=list)


def classify(p: PlannedItem) -> str:
    """fresh; failed (last attempt failed, or an input is missing); stale (made once, now out of
    date); missing (never made, or its outputs are gone)."""
    if p.verdict == "fresh":
        return "fresh"
    if p.verdict == "blocked" or p.failed_before:
        return "failed"
    if not p.had_record or any(r.startswith("output missing") for r in p.reasons):
        return "missing"
    return "stale"


def status_table(layout: Layout, steps: list, opts) -> StatusTable:
    table = StatusTable()
    plans = plan_all(layout, steps, opts)
    with State(layout.state_db, readonly=True) as state:
        for plan in plans:
            per: dict[str, dict[str, int]] = defaultdict(lambda: dict.fromkeys(STATES, 0))
            records = state.records(plan.step.name)
            for p in plan.items:
                kind = classify(p)
                per[p.item.subject or "-"][kind] += 1
                if kind == "failed":
                    rec = records.get(p.label)
                    error = rec.error if rec is not None and rec.error else "; ".join(p.reasons)
                    table.failures.append((plan.step.name, p.label, error))
            table.counts[plan.step.name] = dict(per)
    return table


def print_status(table: StatusTable, layout: Layout, as_json: bool, show_failed: bool) -> None:
    if as_json:
        doc = {"counts": table.counts}
        if show_failed:
            doc["failed"] = [{"step": s, "item": i, "error": e} for s, i, e in table.failures]
        print(json.dumps(doc, indent=2))
        return
    from rich.table import Table

    t = Table(title=f"gsdata status: {layout.root}")
    t.add_column("step")
    t.add_column("subject")
    for s in STATES:
        t.add_column(s, justify="right")
    for step, per in table.counts.items():
        if not per:
            t.add_row(step, "(no items)", *["0"] * len(STATES))
        for subject, counts in sorted(per.items()):
            t.add_row(step, subject, *[str(counts[s]) for s in STATES])
    console.stderr().print(t)
    if show_failed:
        for step, label, error in table.failures:
            console.say(f"{step} {label}: {error.strip()}")
    totals = {s: sum(c[s] for per in table.counts.values() for c in per.values()) for s in STATES}
    console.summary("gsdata status: " + ", ".join(f"{totals[s]} {s}" for s in STATES))
