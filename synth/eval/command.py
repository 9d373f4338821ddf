"""The `gsdata eval` command: a command, not a DAG step (it reads ground truth, which no step may)."""

from __future__ import annotations

import argparse
from pathlib import Path

from gsdata.cli import item_filter
from gsdata.registry import Stage
from gsdata.step import NoParams


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--gt", type=Path, required=True, help="the ground_truth folder written by gsdata synth-rig")
    parser.add_argument("--stage", default="all", help="a stage to evaluate, or 'all' (default)")
    parser.add_argument("--json", action="store_true", help="print {stage: {metrics: {...}}} as JSON on stdout")
    parser.add_argument("--ablate", action="store_true",
                        help="also retrain and judge the ablations of stages that have them (speech: Table 4)")


def _command(args: argparse.Namespace, config: NoParams) -> int:
    from synth.eval.run import run_eval

    return run_eval(args.root, args.gt, args.stage, item_filter(args), as_json=args.json, ablate=args.ablate)


STAGE = Stage(description="Judge each stage's outputs against a synthetic rig's ground truth (the only "
              "reader of it); prints every metric, or JSON with --json.",
              config=NoParams, add_arguments=_arguments, command=_command)
