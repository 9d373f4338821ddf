"""The `gsdata synth-rig` stage (a command, not a DAG step: it makes a recording from nothing)."""

from __future__ import annotations

import argparse
from pathlib import Path

from gsdata import console
from gsdata.registry import Stage
from synth.config import SynthRigConfig


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", type=Path, help="output folder: OUT/recording and OUT/ground_truth are written")


def _command(args: argparse.Namespace, config: SynthRigConfig) -> int:
    from synth.generate import synth_rig

    summary = synth_rig(args.out, config, jobs=args.jobs, force=args.force)
    speech_rig = (f"; speech rig: one frontal {config.tracked_width}x{config.tracked_height} camera, each take's "
                  f"performance supplied as its tracking (synthetic-ground-truth)") if config.tracked else ""
    console.summary(
        f"gsdata synth-rig: {summary.cameras} cameras, {summary.takes} takes, {summary.frames} frames, "
        f"{summary.files} files in {summary.seconds:.1f} s -> {summary.out / 'recording'} "
        f"(ground truth in {summary.out / 'ground_truth'}; synthetic FLAME-format head, not FLAME{speech_rig})")
    return 0


STAGE = Stage(description="Generate a synthetic miniature rig recording (a FLAME-format head "
              "speaking TIMIT prompts, filmed by N cameras) and its ground truth.",
              config=SynthRigConfig, add_arguments=_arguments, command=_command)
