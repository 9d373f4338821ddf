"""Deciding, per step item, whether it is fresh or must run, and why.

An item's key hashes its step name, code version, params and the fingerprints of its inputs.
It is fresh when the state holds an 'ok' record with that key and its outputs are intact
(same size, mtime and inode as published, or, failing that, the same content).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from stat import S_ISDIR
from typing import Any, Literal

from gsdata.config import mapping_hash, to_mapping
from gsdata.fingerprint import Fingerprinter, stat_text
from gsdata.layout import Layout
from gsdata.state import ItemRecord, State
from gsdata.step import Item, ItemFilter, Step

Verdict = Literal["fresh", "run", "blocked"]


@dataclass(slots=True)
class PlannedItem:
    """One item's verdict, the reasons for it, and what running it needs."""

    step: Step
    item: Item
    verdict: Verdict
    reasons: list[str]
    inputs: list[str]
    outputs: list[str]
    phash: str = ""
    key: str | None = None
    input_fps: dict[str, str] = field(default_factory=dict)
    had_record: bool = False
    failed_before: bool = False
    inputs_sig: str = ""
    """Stats signature of the inputs when planned (recorded with the item's key)."""
    refreshed: tuple[str, str] | None = None
    """Set when inputs or outputs were touched but not changed: (inputs_sig, outputs_sig) to store."""

    @property
    def label(self) -> str:
        return self.item.label


@dataclass
class StepPlan:
    step: Step
    params: Any
    items: list[PlannedItem]

    def to_run(self) -> list[PlannedItem]:
        return [p for p in self.items if p.verdict == "run"]


class Pending:
    """Paths that items planned to run will (re)write, for upstream-change propagation."""

    def __init__(self) -> None:
        self.paths: set[str] = set()
        self.ancestors: set[str] = set()

    def add(self, path: str) -> None:
        self.paths.add(path)
        parent = os.path.dirname(path)
        while parent and parent not in self.ancestors:
            self.ancestors.add(parent)
            parent, prev = os.path.dirname(parent), parent
            if parent == prev:
                break

    def touches(self, path: str) -> str | None:
        """The pending path that `path` is, contains, or lies within; None if unaffected."""
        if not self.paths:
            return None
        if path in self.paths or path in self.ancestors:
            return path
        parent = os.path.dirname(path)
        while parent:
            if parent in self.paths:
                return parent
            parent, prev = os.path.dirname(parent), parent
            if parent == prev:
                break
        return None


def item_key(step: Step, phash: str, input_fps: dict[str, str]) -> str:
    parts = [step.name, step.version, phash, *(f"{rel}={fp}" for rel, fp in sorted(input_fps.items()))]
    return hashlib.sha256("\0".join(parts).encode("utf-8", "surrogateescape")).hexdigest()


def stats_signature(paths: list[str]) -> str:
    """A cheap signature of the stats (size, mtime, inode) of every file the paths cover: the
    stats themselves when short (most items), else their SHA-1."""
    parts = []
    for path in paths if len(paths) < 2 else sorted(paths):
        try:
            st = os.stat(path)
        except FileNotFoundError:
            parts.append("-")
            continue
        # a file inline (the common case, 1e5 times in a no-op run); a directory walked
        parts.append(stat_text(path) if S_ISDIR(st.st_mode) else f"{st.st_size}:{st.st_mtime_ns}:{st.st_ino}")
    text = "\0".join(parts)
    return text if len(text) <= 200 else hashlib.sha1(text.encode("utf-8", "surrogateescape")).hexdigest()


def _param_changes(old: dict, new: dict, prefix: str = "") -> list[str]:
    changes = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "<unset>"), new.get(k, "<unset>")
        if isinstance(a, dict) and isinstance(b, dict):
            changes += _param_changes(a, b, f"{prefix}{k}.")
        elif a != b:
            changes.append(f"param {prefix}{k}: {json.dumps(a)} -> {json.dumps(b)}")
    return changes


class Planner:
    """Plans steps against one root's files and state."""

    def __init__(self, layout: Layout, state: State, fingerprinter: Fingerprinter, force: bool = False):
        self.layout = layout
        self.state = state
        self.fp = fingerprinter
        self.force = force
        self.pending = Pending()
        self.producers: dict[str, tuple[str, str]] = {}
        self.prefix = os.fspath(layout.root).rstrip("/") + "/"

    def rel(self, path: str) -> str:
        return self.layout.relative(path)

    def full(self, recorded: str) -> str:
        """The path a record names: root-relative, or absolute for an input outside the root."""
        return recorded if recorded.startswith("/") else self.prefix + recorded

    def plan(self, step: Step, params: Any, flt: ItemFilter) -> StepPlan:
        cached_params = step.key_params(to_mapping(params, cached_only=True))
        phash = mapping_hash(cached_params)
        # The no-op fast path: for steps with static paths, an 'ok' record with this code
        # version and params whose files have the stats they had when recorded is fresh. Only
        # the columns that decision needs are read; full records load once something misses.
        fast: dict[str, tuple[str, str, str, str, str]] = {}
        if step.static_paths and not self.force and not self.pending.paths:
            fast = self.state.fresh_candidates(step.name, step.version, phash)
        records: dict[str, ItemRecord] | None = None
        planned = []
        for item in step.items(self.layout, params):
            if not flt.keeps(item):
                continue
            label = item.label
            cand = fast.get(label)
            if cand is not None and self._unchanged(cand):
                planned.append(PlannedItem(step, item, "fresh", [], [], [], phash=phash, key=cand[0],
                                           had_record=True))
                continue
            if records is None:
                records = self.state.records(step.name)
            planned.append(self._plan_item(step, item, params, phash, cached_params, records.get(label)))
        for p in planned:
            if p.verdict == "run":
                for out in p.outputs:
                    self.producers[out] = (step.name, p.label)
                    self.pending.add(out)
        return StepPlan(step, params, planned)

    def _paths(self, step: Step, item: Item, params: Any, phash: str,
               rec: ItemRecord | None) -> tuple[list[str], list[str]]:
        """Input and output paths; for steps with static paths, those recorded last time when
        code version and params are unchanged (no-op runs over 1e5 items skip building them)."""
        if (step.static_paths and rec is not None and rec.status == "ok" and rec.code_version == step.version
                and rec.params_hash == phash):
            return [self.full(r) for r in rec.inputs], [self.full(r) for r in rec.outputs]
        return ([os.fspath(p) for p in step.inputs(self.layout, item, params)],
                [os.fspath(p) for p in step.all_outputs(self.layout, item, params)])

    def _unchanged(self, cand: tuple[str, str, str, str, str]) -> bool:
        """Inputs and outputs of a fast-path candidate (key, inputs, outputs, inputs_sig,
        outputs_sig) have the stats they had when recorded."""
        _, inputs_text, outputs_text, inputs_sig, outputs_sig = cand
        inputs = [self.full(line[:line.index("\t")]) for line in inputs_text.split("\n")] if inputs_text else []
        if stats_signature(inputs) != inputs_sig:
            return False
        outputs = [self.full(line[:line.index("\t")]) for line in outputs_text.split("\n")] if outputs_text else []
        return stats_signature(outputs) == outputs_sig

    def _plan_item(self, step: Step, item: Item, params: Any, phash: str, cached_params: dict,
                   rec: ItemRecord | None) -> PlannedItem:
        inputs, outputs = self._paths(step, item, params, phash, rec)
        planned = PlannedItem(step, item, "run", [], inputs, outputs, phash=phash, had_record=rec is not None,
                              failed_before=rec is not None and rec.status == "failed")
        upstream = [(i, t) for i in inputs if (t := self.pending.touches(i)) is not None]
        if upstream:
            i, t = upstream[0]
            producer = self.producers.get(t)
            who = f"{producer[0]} {producer[1]}" if producer else "an upstream step"
            planned.reasons.append(f"upstream {who} will rewrite {self.rel(t)}")
            return planned
        planned.inputs_sig = stats_signature(inputs)
        fps: dict[str, str] = {}
        for i in inputs:
            fpi = self.fp.path(i)
            if fpi is None:
                planned.verdict = "blocked"
                planned.reasons.append(f"missing input {self.rel(i)}")
                return planned
            fps[self.rel(i)] = fpi
        planned.input_fps = fps
        planned.key = key = item_key(step, phash, fps)
        if self.force:
            planned.reasons.append("forced (--force)")
            return planned
        if rec is None:
            planned.reasons.append("never run")
            return planned
        if rec.status == "failed":
            first = (rec.error or "").strip().splitlines()
            planned.reasons.append(f"failed last time: {first[-1] if first else 'unknown error'}")
            return planned
        if rec.key != key:
            if rec.code_version != step.version:
                planned.reasons.append(f"code version {rec.code_version} -> {step.version}")
            planned.reasons += _param_changes(step.key_params(rec.params), cached_params)
            old = rec.inputs
            for rel in sorted(set(old) | set(fps)):
                if rel not in old:
                    planned.reasons.append(f"new input {rel}")
                elif rel not in fps:
                    planned.reasons.append(f"input no longer read {rel}")
                elif old[rel] != fps[rel]:
                    planned.reasons.append(f"input changed {rel}")
            if not planned.reasons:
                planned.reasons.append("cache key changed")
            return planned
        planned.verdict = "fresh"
        planned.inputs_sig = stats_signature(inputs)
        sig = stats_signature(outputs)
        if sig != rec.outputs_sig:
            changed = self._changed_outputs(rec.outputs, outputs)
            if changed:
                planned.verdict = "run"
                planned.reasons += changed
                return planned
        if sig != rec.outputs_sig or planned.inputs_sig != rec.inputs_sig:
            planned.refreshed = (planned.inputs_sig, sig)
        return planned
    def _changed_outputs(self, recorded: dict[str, Any], outputs: list[str]) -> list[str]:
        """Outputs whose content differs from what was published (stats alone may differ)."""
        changed = []
        for out in outputs:
            rel = self.rel(out)
            want = recorded.get(rel)
            have = self.fp.path(out)
            if have is None:
                changed.append(f"output missing {rel}")
            elif want != have:
                changed.append(f"output modified {rel}")
        return changed
