"""The split step of the DAG: avatar / train / val / test lists per subject."""

from __future__ import annotations

import json
from pathlib import Path

from capture.split.config import SplitConfig
from capture.split.splits import candidates_of, make_splits
from gsdata import schema
from gsdata.layout import Layout
from gsdata.records.sequence import read_sequence_meta
from gsdata.registry import Stage
from gsdata.step import Item, RunContext, Step


class Split(Step):
    name = "split"
    help = "avatar / train / val / test sequence lists per subject, mismatched and flagged takes left out"
    version = "1"
    """Bump when this step's outputs change for the same inputs and params."""
    axes = ("subject",)
    config = SplitConfig
    after = ("align",)

    def inputs(self, layout: Layout, item: Item, params: SplitConfig) -> list[Path]:
        paths: list[Path] = []
        for sequence in layout.sequences(item.subject):
            paths += [layout.sequence_meta(item.subject, sequence), layout.alignment_file(item.subject, sequence)]
        return paths

    def outputs(self, layout: Layout, item: Item, params: SplitConfig) -> list[Path]:
        return [layout.splits_file(item.subject)]

    def run(self, ctx: RunContext) -> None:
        layout, subject, config = ctx.layout, ctx.item.subject, ctx.params
        takes = []
        for sequence in layout.sequences(subject):
            meta = read_sequence_meta(layout, subject, sequence)
            path = layout.alignment_file(subject, sequence)
            alignment = schema.read(path, "alignment") if path.exists() else None
            takes.append((sequence, meta, alignment))
        splits = make_splits(candidates_of(takes, config.exclude_flags), config)
        doc = splits.to_json(subject, config)
        schema.write(ctx.out(layout.splits_file(subject)), "splits", doc, fsync=False)
        ctx.report(metrics={"avatar": len(splits.avatar), "train": len(splits.train), "val": len(splits.val),
                            "test": len(splits.test), "excluded": len(splits.excluded)},
                   warnings=[f"sequence {e.sequence} left out: {e.reason}" for e in splits.excluded],
                   details={"excluded": json.loads(json.dumps(doc["excluded"]))})


STEPS = (Split(),)

STAGE = Stage(description="Seeded avatar / train / val / test splits per subject (300 / 50 / 50, "
              "stratified by prompt category, no prompt in two splits, mismatched takes left out).",
              config=SplitConfig, steps=STEPS)
