"""The `gsdata train` stage: each subject's Gaussian avatar (`avatar`, from its GaussianAvatars export) and
speech model (`speech`).

`gsdata train --from-export DIR --flame-dir DIR -o OUT` trains on a GaussianAvatars folder made elsewhere
(VHAP / GaussianAvatars) without a dataset root.
"""

from __future__ import annotations

import argparse
import shutil
from collections.abc import Iterable
from pathlib import Path

from capture.ingest.source import fitted_only
from gsdata.errors import GsdataError
from gsdata.layout import Layout
from gsdata.registry import Stage
from gsdata.step import Item, RunContext, Step
from training.config import TrainConfig
from training.speech.steps import SPEECH_STEPS


class Avatar(Step):
    name = "avatar"
    help = "the Gaussian avatar (paper Sec. 4.1): FLAME-bound Gaussians with an expression-dependent colour MLP"
    version = "1"
    axes = ("subject",)
    config = TrainConfig
    after = ("track-export",)

    reads = ("avatar",)

    def items(self, layout: Layout, params: TrainConfig) -> Iterable[Item]:
        return fitted_only(layout, super().items(layout, params))

    def inputs(self, layout: Layout, item: Item, params: TrainConfig) -> list[Path]:
        return [layout.export_dir(item.subject, "gaussianavatars"), layout.flame_model_dir]

    def outputs(self, layout: Layout, item: Item, params: TrainConfig) -> list[Path]:
        return [layout.training_dir(item.subject, "avatar")]

    def run(self, ctx: RunContext) -> None:
        from training.avatar.checkpoint import CHECKPOINT_FILE
        from training.avatar.run import train_and_write

        s, config = ctx.item.subject, ctx.params.avatar
        out = ctx.out(ctx.layout.training_dir(s, "avatar"))
        checkpoints = ctx.layout.training_checkpoints(s, "avatar")

        def progress(it: int, total: int, loss: float, psnr: float, n: int) -> None:
            ctx.log.info("avatar %s: iteration %d/%d, loss %.4f, PSNR %.2f dB, %d Gaussians", s, it, total, loss,
                         psnr, n)

        metrics, warnings = train_and_write(ctx.layout.export_dir(s, "gaussianavatars"), ctx.layout.flame_model_dir,
                                            config, out, checkpoints, progress, threads=ctx.threads(config.threads))
        shutil.copy2(checkpoints / CHECKPOINT_FILE, out / CHECKPOINT_FILE)
        final = ctx.layout.training_dir(s, "avatar")
        ctx.report(metrics=metrics, warnings=warnings, pictures=[final / "heldout.png", final / "curves.png"])
        shutil.rmtree(checkpoints, ignore_errors=True)


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--from-export", type=Path, default=None, metavar="DIR",
                        help="train on this GaussianAvatars folder (ours, VHAP's or GaussianAvatars') instead of a "
                             "dataset root's subjects")
    parser.add_argument("--flame-dir", type=Path, default=None, metavar="DIR",
                        help="with --from-export: the FLAME folder the tracking used (teeth are added if missing)")
    parser.add_argument("-o", "--out", type=Path, default=None, metavar="DIR",
                        help="with --from-export: where the avatar goes (its checkpoints in DIR/.checkpoints)")


def _command(args: argparse.Namespace, config: TrainConfig) -> int:
    if args.from_export is None:
        from gsdata.cli import run_stage_steps

        return run_stage_steps(args)
    if args.flame_dir is None or args.out is None:
        raise GsdataError("gsdata train --from-export DIR: also give --flame-dir DIR and -o OUT")
    from gsdata import console
    from training.avatar.dataset import AvatarDataError
    from training.avatar.run import train_and_write

    def progress(it: int, total: int, loss: float, psnr: float, n: int) -> None:
        console.say(f"avatar: {it}/{total} loss {loss:.4f} PSNR {psnr:.2f} dB, {n} Gaussians")

    try:
        metrics, warnings = train_and_write(args.from_export, args.flame_dir, config.avatar, args.out,
                                            args.out / ".checkpoints", progress, threads=config.avatar.threads or 1)
    except (AvatarDataError, ValueError, OSError) as error:
        raise GsdataError(str(error)) from error
    for warning in warnings:
        console.say(f"warning: {warning}")
    console.summary("gsdata train: " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                                 for k, v in metrics.items() if k.startswith(("psnr", "ssim", "n_"))))
    return 0


STEPS = (Avatar(), *SPEECH_STEPS)

STAGE = Stage(description="Train each subject's Gaussian avatar (GaussianSpeech Sec. 4.1) on its GaussianAvatars "
              "export: Gaussians bound to FLAME faces, teeth subdivided, densified by screen-space gradient, "
              "volume-based top-K pruning, colour from an MLP of expression, latent and view direction; "
              "--from-export trains on a GaussianAvatars folder made by other tools. Then the speech model (Sec. 4.2): "
              "wav2vec2 conv features, lip / wrinkle / expression encoders, a masked transformer decoder to FLAME "
              "vertex offsets.",
              config=TrainConfig, steps=STEPS, add_arguments=_arguments, command=_command)
