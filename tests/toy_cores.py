"""A toy step that runs beside toy-frames (no dependency between them), for the core-sharing test.

`toy-gather` runs after both, so targeting it plans toy-census and toy-frames in one pass; every item
reports the cores it was given and when it ran (GSDATA_PLUGINS=toy_steps,toy_cores).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from gsdata.layout import Layout
from gsdata.step import Item, RunContext, Step


@dataclass(frozen=True)
class CensusConfig:
    sleep_s: float = 1.0
    """How long each item runs (long enough to overlap the toy-frames items)."""


class ToyCensus(Step):
    name = "toy-census"
    help = "note the cores one item per subject was given"
    axes = ("subject",)
    config = CensusConfig

    def inputs(self, layout: Layout, item: Item, params: CensusConfig) -> list[Path]:
        return [layout.rig_file(item.subject)]

    def outputs(self, layout: Layout, item: Item, params: CensusConfig) -> list[Path]:
        return [layout.derived(self.name, "cores.txt", item.subject)]

    def run(self, ctx: RunContext) -> None:
        started = time.time()
        time.sleep(ctx.params.sleep_s)
        (out,) = self.outputs(ctx.layout, ctx.item, ctx.params)
        ctx.out(out).write_text(str(ctx.cores))
        ctx.report(metrics={"cores": ctx.cores, "started": started, "ended": time.time()})


@dataclass(frozen=True)
class GatherConfig:
    pass


class ToyGather(Step):
    name = "toy-gather"
    help = "join toy-census and toy-frames"
    axes = ("subject",)
    config = GatherConfig
    after = ("toy-census", "toy-frames")

    def inputs(self, layout: Layout, item: Item, params: GatherConfig) -> list[Path]:
        return [layout.derived("toy-census", "cores.txt", item.subject)]

    def outputs(self, layout: Layout, item: Item, params: GatherConfig) -> list[Path]:
        return [layout.derived(self.name, "cores.txt", item.subject)]

    def run(self, ctx: RunContext) -> None:
        (src,) = self.inputs(ctx.layout, ctx.item, ctx.params)
        (out,) = self.outputs(ctx.layout, ctx.item, ctx.params)
        ctx.out(out).write_text(src.read_text())


STEPS = [ToyCensus(), ToyGather()]
