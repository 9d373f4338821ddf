"""The unit of work an executor runs: a chunk of items of one step, in any process."""

from __future__ import annotations

import importlib
import logging
import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gsdata import atomic
from gsdata.layout import Layout
from gsdata.step import Item, RunContext, Step

log = logging.getLogger("gsdata.work")


@dataclass(frozen=True)
class WorkChunk:
    """Picklable description of items to run: workers rebuild the step from the registry."""

    root: str
    step_name: str
    params: Any
    items: tuple[Item, ...]
    run_id: str
    plugins: tuple[str, ...] = ()
    cores: int = 1
    """CPU cores each item of the chunk may use; the executor sets it when it starts the chunk (the machine's
    cores shared by the items running then, or a Slurm task's own)."""


@dataclass(frozen=True)
class ItemResult:
    label: str
    ok: bool
    staging: str
    duration_s: float
    error: str | None = None


def staging_dir(layout: Layout, run_id: str, step: str) -> Path:
    return layout.staging_dir / run_id / step


def _find_step(chunk: WorkChunk) -> Step:
    from gsdata.registry import step_graph

    for module in chunk.plugins:
        importlib.import_module(module)
    return step_graph(chunk.plugins).steps[chunk.step_name]


def execute_chunk(chunk: WorkChunk) -> list[ItemResult]:
    """Run each item into its own staging directory; failures are captured, not raised."""
    layout = Layout(Path(chunk.root))
    step = _find_step(chunk)
    results = []
    for item in chunk.items:
        results.append(run_item(layout, step, chunk.params, item, chunk.run_id, chunk.cores))
    return results


def run_item(layout: Layout, step: Step, params: Any, item: Item, run_id: str, cores: int = 1) -> ItemResult:
    staging = staging_dir(layout, run_id, step.name)
    staging.mkdir(parents=True, exist_ok=True)
    outputs = step.all_outputs(layout, item, params)
    start = time.time()
    ctx = RunContext(layout=layout, step=step, item=item, params=params, staging=staging, run_id=run_id,
                     outputs=outputs, log=logging.getLogger(f"gsdata.step.{step.name}"), started=start,
                     cores=max(1, cores))
    for o in outputs:
        atomic.remove_tree(ctx.out(o))
    try:
        step.run(ctx)
        if step.writes_report and not ctx._report_written:
            ctx.report()
        missing = [layout.relative(o) for o in outputs if not os.path.lexists(ctx.out(o))]
        if missing:
            raise RuntimeError(f"step {step.name} {item.label} did not write declared output(s): {', '.join(missing)}")
    except Exception as exc:  # every failure is recorded against its item
        detail = traceback.format_exc(limit=8)
        log.debug("%s %s failed:\n%s", step.name, item.label, detail)
        return ItemResult(item.label, False, str(staging), time.time() - start,
                          f"{type(exc).__name__}: {exc}\n{detail}")
    return ItemResult(item.label, True, str(staging), time.time() - start)
