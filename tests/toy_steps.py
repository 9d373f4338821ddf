"""A two-step toy pipeline used as a gsdata plug-in by the DAG tests (GSDATA_PLUGINS)."""

from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path

from gsdata.config import runtime_field
from gsdata.layout import Layout
from gsdata.step import Item, RunContext, Step


@dataclass(frozen=True)
class FramesConfig:
    gain: int = 2
    """Multiplier applied to each frame's value."""
    sleep_s: float = runtime_field(0.0)
    """Pause half-way through writing (lets tests kill a run mid-step)."""
    fail_camera: str = runtime_field("")
    """Camera serial whose items raise (failure injection)."""
    crash_camera: str = runtime_field("")
    """Camera serial whose items kill their own process (a crashed pool worker)."""
    outside_input: str = runtime_field("")
    """A file outside the root every item also reads (as ingest reads the recording)."""


class ToyFrames(Step):
    name = "toy-frames"
    help = "multiply the value in frame 0 of each camera"
    version = "1"
    axes = ("subject", "sequence", "camera")
    config = FramesConfig
    static_paths = True

    def inputs(self, layout: Layout, item: Item, params: FramesConfig) -> list[Path]:
        extra = [Path(params.outside_input)] if params.outside_input else []
        return [layout.image(item.subject, item.sequence, item.camera, 0), *extra]

    def outputs(self, layout: Layout, item: Item, params: FramesConfig) -> list[Path]:
        return [layout.derived(self.name, "value.txt", item.subject, item.sequence, item.camera),
                layout.derived(self.name, "parts", item.subject, item.sequence, item.camera)]

    def run(self, ctx: RunContext) -> None:
        item, p = ctx.item, ctx.params
        if item.camera == p.fail_camera:
            raise ValueError(f"injected failure on camera {item.camera}")
        if item.camera == p.crash_camera:
            os.kill(os.getpid(), signal.SIGKILL)
        src = self.inputs(ctx.layout, item, p)[0]
        started = time.time()
        value = int(src.read_text()) * p.gain
        value_file, parts = self.outputs(ctx.layout, item, p)
        with open(ctx.out(value_file), "w") as fh:
            fh.write(str(value)[:1])
            fh.flush()
            if p.sleep_s:
                marker = ctx.layout.root / "started.marker"
                # whole or not at all: a test polls for the marker and reads the pid from it at once
                partial = marker.with_name(f".{marker.name}.{os.getpid()}")
                partial.write_text(str(os.getpid()))
                os.replace(partial, marker)
                time.sleep(p.sleep_s)
            fh.write(str(value)[1:])
        staged = ctx.out(parts)
        staged.mkdir()
        (staged / "a.txt").write_text(f"{value}a")
        (staged / "b.txt").write_text(f"{value}b")
        ctx.report(metrics={"value": value, "cores": ctx.cores, "started": started, "ended": time.time()})


@dataclass(frozen=True)
class SumConfig:
    offset: int = 0
    """Added to the subject's sum."""


class ToySum(Step):
    name = "toy-sum"
    help = "sum the toy-frames values of each subject"
    axes = ("subject",)
    config = SumConfig
    after = ("toy-frames",)

    def _sources(self, layout: Layout, subject: str) -> list[Path]:
        from gsdata.step import subject_cameras

        return [layout.derived("toy-frames", "value.txt", subject, q, c)
                for q in layout.sequences(subject) for c in subject_cameras(layout, subject)]

    def inputs(self, layout: Layout, item: Item, params: SumConfig) -> list[Path]:
        return self._sources(layout, item.subject)

    def outputs(self, layout: Layout, item: Item, params: SumConfig) -> list[Path]:
        return [layout.derived(self.name, "sum.txt", item.subject)]

    def run(self, ctx: RunContext) -> None:
        total = sum(int(p.read_text()) for p in self.inputs(ctx.layout, ctx.item, ctx.params))
        (out,) = self.outputs(ctx.layout, ctx.item, ctx.params)
        ctx.out(out).write_text(str(total + ctx.params.offset))


STEPS = [ToyFrames(), ToySum()]
