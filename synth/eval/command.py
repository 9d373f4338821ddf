"""The `gsdata eval` command: a command, not a DAG step (it reads ground truth, which no step may)."""

from __future__ import annotations

import argparse
from pathlib import Path

from gsdata.cli import item_filter
from gsdata.registry import Stage
from synth.eval.config import EvalConfig


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--gt", type=Path, required=True, help="the ground_truth folder written by gsdata synth-rig")
    parser.add_argument("--stage", default="all", help="a stage to evaluate, or 'all' (default)")
    parser.add_argument("--json", action="store_true", help="print {stage: {metrics: {...}}} as JSON on stdout")
    parser.add_argument("--ablate", action="store_true",
                        help="also retrain and judge the ablations of stages that have them (avatar: Table 2, "
                             "trained into training/<subject>/avatar-ablation/; speech: Table 4)")
    parser.add_argument("--ablate-iterations", type=int, default=None, metavar="N",
                        help="with --ablate: train each avatar ablation row (and the full recipe beside them) N "
                             "iterations instead of the avatar config's count")


def _command(args: argparse.Namespace, config: EvalConfig) -> int:
    from gsdata.errors import ConfigError
    from synth.eval.ablation import AblateOptions
    from synth.eval.run import run_eval

    if args.ablate_iterations is not None and (not args.ablate or args.ablate_iterations < 1):
        raise ConfigError(f"--ablate-iterations {args.ablate_iterations}: needs --ablate and N >= 1")
    ablate = AblateOptions(iterations=args.ablate_iterations) if args.ablate else None
    return run_eval(args.root, args.gt, args.stage, item_filter(args), as_json=args.json, ablate=ablate,
                    config=config)


STAGE = Stage(description="Judge each stage's outputs against a synthetic rig's ground truth (the only "
              "reader of it); prints every metric, or JSON with --json.",
              config=EvalConfig, add_arguments=_arguments, command=_command)
