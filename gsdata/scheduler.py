"""Running a target: plan each step once its upstream steps settle, dispatch the stale items,
publish their outputs and record their keys.

Publishing follows one order, which is what makes SIGKILL at any moment safe:
1. the items' old records are deleted (committed);
2. each staged output is renamed over its final path;
3. the new records, with the outputs' fingerprints, are committed.
A kill before 3 leaves no record, so the next run redoes the item; a kill after 3 leaves
outputs that match their record. Nothing outside staging is written before step 1.
"""

from __future__ import annotations

import datetime as dt
import logging
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gsdata import __version__, atomic, console, schema
from gsdata.config import dump_toml, to_mapping
from gsdata.errors import GsdataError
from gsdata.executors import ExecutorConfig, WorkChunk, make_executor
from gsdata.executors.base import ExecutorKind, Handle
from gsdata.executors.work import ItemResult
from gsdata.fingerprint import Fingerprinter
from gsdata.layout import Layout
from gsdata.lock import RootLock
from gsdata.planner import Pending, PlannedItem, Planner, StepPlan, stats_signature
from gsdata.state import RecordRow, State
from gsdata.step import ItemFilter, Step, staged_name

log = logging.getLogger("gsdata.run")


@dataclass(frozen=True)
class RunOptions:
    """Everything a run needs besides the root and the steps."""

    target: str = "all"
    filter: ItemFilter = ItemFilter()
    jobs: int = 1
    executor: ExecutorKind = "local"
    executor_config: ExecutorConfig = ExecutorConfig()
    force: bool = False
    keep_going: bool = False
    params: dict[str, Any] = field(default_factory=dict)
    """Step name -> its effective params (missing steps get their config's defaults)."""
    plugins: tuple[str, ...] = ()
    command: tuple[str, ...] = ()

    def params_for(self, step: Step) -> Any:
        return self.params.get(step.name) or step.config()


@dataclass
class RunSummary:
    ran: int = 0
    fresh: int = 0
    failed: int = 0
    skipped: int = 0
    failures: list[tuple[str, str, str]] = field(default_factory=list)
    seconds: float = 0.0
    run_id: str = ""

    @property
    def ok(self) -> bool:
        return self.failed == 0 and self.skipped == 0

    def line(self, target: str) -> str:
        parts = [f"{self.ran} ran", f"{self.fresh} fresh", f"{self.failed} failed"]
        if self.skipped:
            parts.append(f"{self.skipped} skipped (upstream failed)")
        return f"gsdata run {target}: {', '.join(parts)} in {self.seconds:.1f} s (run {self.run_id})"


def new_run_id() -> str:
    """Sortable by start time, unique across processes and within one."""
    return dt.datetime.now().strftime("%Y%m%d-%H%M%S-%f") + f"-{os.getpid()}"


def plan_all(layout: Layout, steps: list[Step], opts: RunOptions) -> list[StepPlan]:
    """Plan every step without running anything (--dry-run, status): items downstream of
    items that would run are marked to run too."""
    with State(layout.state_db, readonly=True) as state:
        planner = Planner(layout, state, Fingerprinter(state.known_files), force=opts.force)
        return [planner.plan(step, opts.params_for(step), opts.filter) for step in steps]


def save_run_record(layout: Layout, run_id: str, steps: list[Step], opts: RunOptions) -> None:
    run_dir = layout.run_dir(run_id)
    sections = {s.name: to_mapping(opts.params_for(s)) for s in steps}
    sections["executor"] = to_mapping(opts.executor_config)
    atomic.write_text(run_dir / "config.toml", dump_toml(sections), fsync=False)
    schema.write(run_dir / "run.json", "run", {
        "run_id": run_id, "started": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "command": list(opts.command) or ["gsdata", *sys.argv[1:]], "gsdata_version": __version__,
        "target": opts.target, "executor": opts.executor, "jobs": max(1, opts.jobs),
    }, fsync=False)


class Scheduler:
    """One run over one root. Holds the root lock for its whole life."""

    def __init__(self, layout: Layout, steps: list[Step], opts: RunOptions,
                 prepare: Callable[[Layout], None] | None = None):
        self.prepare = prepare
        """Called under the root lock before anything is planned (ingest writes source.json there)."""
        self.layout = layout
        self.steps = steps
        self.opts = opts
        self.run_id = new_run_id()
        self.summary = RunSummary(run_id=self.run_id)
        self.failed_outputs = Pending()
        self.stop = False

    def run(self) -> RunSummary:
        start = time.time()
        with RootLock(self.layout.lock_file):
            if self.prepare is not None:
                self.prepare(self.layout)
            self._clear_leftovers()
            save_run_record(self.layout, self.run_id, self.steps, self.opts)
            with State(self.layout.state_db) as state:
                state.start_run(self.run_id, list(self.opts.command))
                self.state = state
                self.fp = Fingerprinter(state.known_files)
                executor = make_executor(self.opts.executor, self.opts.jobs, self.opts.executor_config,
                                         self.layout.executor_logs(self.run_id, "_"))
                try:
                    self._loop(executor)
                finally:
                    executor.shutdown()
                    state.remember_files(self.fp.fresh)
                    state.finish_run(self.run_id, "ok" if self.summary.ok else "failed")
                    atomic.remove_tree(self.layout.staging_dir / self.run_id)
        self.summary.seconds = time.time() - start
        return self.summary

    def _clear_leftovers(self) -> None:
        """Staging of runs that died is garbage: no record points into it."""
        for path in (self.layout.staging_dir, self.layout.state_dir / "trash"):
            atomic.remove_tree(path)

    def _loop(self, executor: Any) -> None:
        names = {s.name for s in self.steps}
        waiting = list(self.steps)
        settled: set[str] = set()
        outstanding: dict[str, int] = {}
        in_flight: dict[Handle, tuple[StepPlan, dict[str, PlannedItem]]] = {}
        progress = console.Progress()
        with progress.shown():
            while True:
                progressed = False
                for step in list(waiting):
                    deps = [d for d in step.after if d in names]
                    if all(d in settled for d in deps) or self.stop:
                        waiting.remove(step)
                        progressed = True
                        if self.stop:
                            settled.add(step.name)
                            continue
                        plan, todo = self._plan(step)
                        if not todo:
                            settled.add(step.name)
                            continue
                        progress.add(step.name, len(todo))
                        outstanding[step.name] = len(todo)
                        for chunk, by_label in self._chunks(plan, todo):
                            (handle,) = executor.submit(step.name, [chunk])
                            in_flight[handle] = (plan, by_label)
                if not in_flight:
                    if waiting and progressed:
                        continue
                    if waiting:
                        raise GsdataError(f"internal: steps {[s.name for s in waiting]} can never be planned")
                    break
                for handle in executor.wait_any(list(in_flight), timeout=0.5):
                    plan, by_label = in_flight.pop(handle)
                    results = handle.result()
                    self._publish(plan, by_label, results)
                    progress.advance(plan.step.name, len(results))
                    outstanding[plan.step.name] -= len(results)
                    if outstanding[plan.step.name] <= 0:
                        settled.add(plan.step.name)
                if self.stop and in_flight:
                    self._cancel_unstarted(in_flight, settled)

    def _cancel_unstarted(self, in_flight: dict, settled: set[str]) -> None:
        for handle in list(in_flight):
            cancel = getattr(handle, "cancel", None)
            if cancel is not None and cancel():
                plan, by_label = in_flight.pop(handle)
                settled.add(plan.step.name)

    def _plan(self, step: Step) -> tuple[StepPlan, list[PlannedItem]]:
        planner = Planner(self.layout, self.state, self.fp, force=self.opts.force)
        plan = planner.plan(step, self.opts.params_for(step), self.opts.filter)
        todo: list[PlannedItem] = []
        failed_rows = []
        for p in plan.items:
            if p.verdict == "fresh":
                self.summary.fresh += 1
                if p.refreshed:
                    self.state.refresh_signatures(step.name, p.label, *p.refreshed)
                continue
            upstream = next((t for i in p.inputs if (t := self.failed_outputs.touches(i))), None)
            if upstream is not None:
                self.summary.skipped += 1
                log.warning("%s %s skipped: its input %s comes from a failed item", step.name, p.label,
                            self.layout.relative(upstream))
                for out in p.outputs:
                    self.failed_outputs.add(out)
                continue
            if p.verdict == "blocked":
                error = f"{step.name} {p.label}: {'; '.join(p.reasons)}"
                failed_rows.append(self._failed_row(p, plan, error, 0.0))
                self._note_failure(p, error)
                continue
            log.debug("%s %s: %s", step.name, p.label, "; ".join(p.reasons))
            todo.append(p)
        if failed_rows:
            self.state.record(failed_rows)
        self.state.remember_files(self.fp.fresh)
        self.fp.fresh = {}
        if self.stop:
            return plan, []
        return plan, todo

    def _chunks(self, plan: StepPlan, todo: list[PlannedItem]):
        jobs = max(1, self.opts.jobs)
        size = max(1, min(self.opts.executor_config.max_chunk, len(todo) // (jobs * 4) or 1))
        for i in range(0, len(todo), size):
            part = todo[i:i + size]
            chunk = WorkChunk(root=str(self.layout.root), step_name=plan.step.name, params=plan.params,
                              items=tuple(p.item for p in part), run_id=self.run_id,
                              plugins=self.opts.plugins)
            yield chunk, {p.label: p for p in part}

    def _failed_row(self, p: PlannedItem, plan: StepPlan, error: str, duration: float) -> RecordRow:
        return RecordRow(step=plan.step.name, item=p.label, status="failed", key=p.key or "",
                         code_version=plan.step.version, params_hash=p.phash,
                         params=to_mapping(plan.params, cached_only=True),
                         inputs=p.input_fps, run_id=self.run_id, duration_s=duration, error=error)

    def _note_failure(self, p: PlannedItem, error: str) -> None:
        self.summary.failed += 1
        self.summary.failures.append((p.step.name, p.label, error))
        first = error.strip().splitlines()[0] if error.strip() else "unknown error"
        log.error("%s %s failed: %s", p.step.name, p.label, first)
        for out in p.outputs:
            self.failed_outputs.add(out)
        if not self.opts.keep_going:
            self.stop = True

    def _publish(self, plan: StepPlan, by_label: dict[str, PlannedItem], results: list[ItemResult]) -> None:
        ok = [r for r in results if r.ok]
        trash = self.layout.state_dir / "trash" / self.run_id
        self.state.forget(plan.step.name, [r.label for r in ok])
        rows = []
        for r in ok:
            p = by_label[r.label]
            for out in p.outputs:
                atomic.publish(Path(r.staging) / staged_name(p.item, out), Path(out), trash)
            fps = {self.layout.relative(o): self.fp.path(o) for o in p.outputs}
            sig = stats_signature(p.outputs)
            rows.append(RecordRow(step=plan.step.name, item=r.label, status="ok", key=p.key or "",
                                  code_version=plan.step.version, params_hash=p.phash,
                                  params=to_mapping(plan.params, cached_only=True), inputs=p.input_fps,
                                  run_id=self.run_id, duration_s=r.duration_s, outputs=fps, outputs_sig=sig,
                                  inputs_sig=p.inputs_sig))
        for r in results:
            if not r.ok:
                p = by_label[r.label]
                rows.append(self._failed_row(p, plan, r.error or "unknown error", r.duration_s))
                self._note_failure(p, r.error or "unknown error")
        self.state.record(rows)
        self.state.remember_files(self.fp.fresh)
        self.fp.fresh = {}
        self.summary.ran += len(ok)
        atomic.remove_tree(trash)


def run_target(layout: Layout, steps: list[Step], opts: RunOptions,
               prepare: Callable[[Layout], None] | None = None) -> RunSummary:
    if not steps:
        raise GsdataError(f"target {opts.target!r} has no steps")
    return Scheduler(layout, steps, opts, prepare).run()


def dump_plan(plans: list[StepPlan]) -> dict[str, list[dict[str, Any]]]:
    """A JSON-ready view of a dry-run plan: every item that is not fresh, with its reasons."""
    return {
        plan.step.name: [{"item": p.label, "verdict": p.verdict, "reasons": p.reasons}
                         for p in plan.items if p.verdict != "fresh"]
        for plan in plans
    }
