"""The step contract: what a cached pipeline step declares and what it is given when it runs.

A step names the axes it fans out over, its typed params (a config dataclass), its code
version, and per item the input and output paths (from the layout). It writes every output
through `RunContext.out(final_path)`, which points into a staging directory; the scheduler
publishes the staged tree by rename and only then records the item's key.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

from gsdata import schema
from gsdata.layout import Layout
from gsdata.rig import read_rig

Axis = Literal["subject", "sequence", "camera"]
AXES: tuple[Axis, ...] = ("subject", "sequence", "camera")


@dataclass(frozen=True, order=True)
class Item:
    """One unit of a step's fan-out: the values of the axes it runs over (others are None)."""

    subject: str | None = None
    sequence: str | None = None
    camera: str | None = None

    @property
    def label(self) -> str:
        """Unique within a step: the present axis values joined by '/', or 'all'."""
        parts = [v for v in (self.subject, self.sequence, self.camera) if v is not None]
        return "/".join(parts) if parts else "all"

    def as_dict(self) -> dict[str, str | None]:
        return {"subject": self.subject, "sequence": self.sequence, "camera": self.camera}


@dataclass(frozen=True)
class ItemFilter:
    """The --subject / --sequence / --camera selection (empty means all)."""

    subjects: tuple[str, ...] = ()
    sequences: tuple[str, ...] = ()
    cameras: tuple[str, ...] = ()

    def keeps(self, item: Item) -> bool:
        return (
            (not self.subjects or item.subject is None or item.subject in self.subjects)
            and (not self.sequences or item.sequence is None or item.sequence in self.sequences)
            and (not self.cameras or item.camera is None or item.camera in self.cameras)
        )


@dataclass(frozen=True)
class NoParams:
    """A step without parameters."""


class Step:
    """Base class of every pipeline step. Subclasses set the class attributes and override
    `inputs`, `outputs` and `run` (and `items` when the default fan-out does not fit)."""

    name: ClassVar[str]
    """Unique step name (also its reports folder)."""
    help: ClassVar[str] = ""
    version: ClassVar[str] = "1"
    """Bump when the code changes what the step writes: every item becomes stale."""
    axes: ClassVar[tuple[Axis, ...]] = ()
    config: ClassVar[type] = NoParams
    after: ClassVar[tuple[str, ...]] = ()
    """Steps whose outputs this step reads: it is planned once they have settled."""
    static_paths: ClassVar[bool] = False
    """True when `inputs` and `outputs` depend only on the item and params, never on what is on
    disk: a no-op run then reuses the recorded paths instead of asking the step again."""
    writes_report: ClassVar[bool] = True
    """Each item writes a stage report (reports/<step>/...), an output like any other."""

    def items(self, layout: Layout, params: Any) -> Iterable[Item]:
        """Default fan-out: every subject, sequence and camera present in the root."""
        if not self.axes:
            yield Item()
            return
        for subject in layout.subjects():
            if self.axes == ("subject",):
                yield Item(subject=subject)
                continue
            cameras = subject_cameras(layout, subject) if "camera" in self.axes else [None]
            sequences = layout.sequences(subject) if "sequence" in self.axes else [None]
            for sequence in sequences:
                for camera in cameras:
                    yield Item(subject=subject, sequence=sequence, camera=camera)

    def inputs(self, layout: Layout, item: Item, params: Any) -> list[Path]:
        """Files or directories the item reads; their content is part of its key."""
        return []

    def outputs(self, layout: Layout, item: Item, params: Any) -> list[Path]:
        """Files or directories the item writes (the report is added by the scheduler)."""
        raise NotImplementedError(f"step {self.name} declares no outputs")

    reads: ClassVar[tuple[str, ...] | None] = None
    """The config's top-level fields and groups (nested configs) this step's outputs depend on: its cache
    key's params. None: all of them but :attr:`ignores`. Steps that share a stage config name the groups
    they read, so a setting of one step does not rerun the others."""
    ignores: ClassVar[tuple[str, ...]] = ()
    """Groups of the config this step never reads (for a step that reads all the rest)."""

    def key_params(self, params: dict[str, Any]) -> dict[str, Any]:
        """The part of the config table that changes what this step writes (its cache key's params)."""
        if self.reads is not None:
            return {k: v for k, v in params.items() if k in self.reads}
        return {k: v for k, v in params.items() if k not in self.ignores}

    def run(self, ctx: RunContext) -> None:
        raise NotImplementedError(f"step {self.name} has no run()")

    def all_outputs(self, layout: Layout, item: Item, params: Any) -> list[Path]:
        outs = list(self.outputs(layout, item, params))
        if self.writes_report:
            outs.append(self.report_path(layout, item))
        return outs

    def report_path(self, layout: Layout, item: Item) -> Path:
        return layout.report(self.name, item.subject, item.sequence, item.camera)


def subject_cameras(layout: Layout, subject: str) -> list[str]:
    """Camera serials of a subject's rig (none when the subject has no rig.json yet)."""
    path = layout.rig_file(subject)
    if not path.exists():
        return []
    return read_rig(path).serials


def staged_name(item: Item, final: Path | str) -> str:
    """Flat name of one of an item's declared outputs in its step's staging folder: no
    per-item folders to create and delete (they dominate the cost of tiny items)."""
    text = os.fspath(final)
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    return f"{item.label.replace('/', '__')}--{digest}-{os.path.basename(text)}"


@dataclass
class RunContext:
    """What a running step item gets: where to read, where to write, its params and a log."""

    layout: Layout
    step: Step
    item: Item
    params: Any
    staging: Path
    """The step's staging folder of this run (shared by its items; names are per item)."""
    run_id: str
    outputs: list[Path] = field(default_factory=list)
    """The item's declared outputs (the report included)."""
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("gsdata.step"))
    started: float = field(default_factory=time.time)
    cores: int = 1
    """CPU cores this item may use: the cores of the machine (or the Slurm task) shared among the items
    that run at once. Steps with their own thread pools (torch) size them by it."""
    _report_written: bool = False

    def threads(self, requested: int) -> int:
        """Threads for this item's pools: ``requested`` when > 0, else (0 = auto) the item's :attr:`cores`."""
        return requested if requested > 0 else self.cores

    def out(self, final: Path) -> Path:
        """The staging path to write `final` to: a declared output, or a path inside a declared
        output directory (whose parents are then created)."""
        final = Path(final)
        for declared in self.outputs:
            staged = self.staging / staged_name(self.item, declared)
            if final == declared:
                return staged
            if declared in final.parents:
                path = staged / final.relative_to(declared)
                path.parent.mkdir(parents=True, exist_ok=True)
                return path
        raise ValueError(f"step {self.step.name} {self.item.label}: {final} is not one of its declared outputs "
                         f"({', '.join(self.layout.relative(o) for o in self.outputs)})")

    def report(self, metrics: dict[str, float | int | bool | None] | None = None,
               warnings: Iterable[str] = (), pictures: Iterable[Path] = (),
               details: dict[str, Any] | None = None, status: str = "ok") -> None:
        """Write this item's stage report (validated against the stage-report schema)."""
        warnings = list(warnings)
        body = {
            "step": self.step.name,
            "item": self.item.as_dict(),
            "code_version": self.step.version,
            "status": "warning" if warnings and status == "ok" else status,
            "started": _iso(self.started),
            "duration_s": round(time.time() - self.started, 6),
            "metrics": dict(metrics or {}),
            "warnings": warnings,
            "pictures": [self.layout.relative(p) for p in pictures],
        }
        if details:
            body["details"] = json.loads(json.dumps(details, default=str))
        schema.write(self.out(self.step.report_path(self.layout, self.item)), "stage-report", body,
                     fsync=False)
        self._report_written = True


def _iso(t: float) -> str:
    import datetime as dt

    return dt.datetime.fromtimestamp(t, dt.UTC).isoformat(timespec="seconds")
