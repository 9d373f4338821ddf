"""Train an avatar on a GaussianAvatars folder and write everything it leaves (`outputs`): the work of the
`avatar` step and of `gsdata train --from-export DIR --flame-dir DIR`."""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path

from training.avatar.dataset import AvatarFolder, AvatarView, held_out_split, read_avatar_folder
from training.avatar.evaluate import score_views
from training.avatar.head import AvatarHead
from training.avatar.outputs import curves_picture, heldout_picture, orbit_video, write_json, write_model_files
from training.avatar.train import Frames, Progress, TrainResult, train_avatar
from training.config import AvatarConfig

log = logging.getLogger(__name__)
PERCEPTUAL_OFF = "perceptual, patch and wrinkle losses not run (avatar.loss.perceptual is off)"


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def fit(folder: AvatarFolder, flame_dir: Path, config: AvatarConfig, checkpoint_dir: Path,
        progress: Progress | None = None, threads: int = 1
        ) -> tuple[TrainResult, AvatarHead, tuple[AvatarView, ...], tuple[AvatarView, ...]]:
    """Train (or resume) on ``folder``'s views but the held-out camera's, with the head model in ``flame_dir``:
    (the result, the head, the train views, the held-out views)."""
    head = AvatarHead.from_dir(flame_dir, config.teeth_subdivision)
    head.check(folder.flame, folder.root)
    train_views, held_out = held_out_split(folder, config.val_camera)
    result = train_avatar(folder, head, train_views, config, checkpoint_dir, progress, threads=threads)
    return result, head, train_views, held_out


def train_and_write(export: Path, flame_dir: Path, config: AvatarConfig, out: Path, checkpoint_dir: Path,
                    progress: Progress | None = None, threads: int = 1) -> tuple[dict, list[str]]:
    """Train on ``export`` with the head model in ``flame_dir``; write the outputs into ``out``. Returns the
    report's metrics and warnings."""
    folder = read_avatar_folder(export)
    result, head, train_views, held_out = fit(folder, flame_dir, config, checkpoint_dir, progress, threads)
    frames = Frames(folder, head, config.downscale)
    backend, splat = config.backend, config.splat
    val = score_views(result.model, frames, held_out, backend, splat)
    test_views = folder.views("test")
    test = score_views(result.model, frames, test_views, backend, splat)
    out.mkdir(parents=True, exist_ok=True)
    write_model_files(result.model, folder.flame, out)
    write_json(out / "config.json", dataclasses.asdict(config))
    heldout_picture(result.model, frames, held_out or train_views, backend, splat, out / "heldout.png")
    curves_picture(result.curves, out / "curves.png")
    video_views = test_views or held_out or train_views
    orbit_video(result.model, frames, video_views, config.video_frames, backend, splat, out / "orbit.mp4")
    warnings = [] if config.loss.perceptual else [PERCEPTUAL_OFF]
    if result.global_backbone is not None and "stand-in" in result.global_backbone:
        warnings.append(f"global perceptual loss: {result.global_backbone}")
    if not held_out:
        warnings.append("no held-out views: psnr_val is not measured")
    metrics = {"psnr_val": _finite(val.psnr), "ssim_val": _finite(val.ssim), "psnr_test": _finite(test.psnr),
               "ssim_test": _finite(test.ssim), "n_gaussians": len(result.model), "iterations": result.iterations,
               "resumed_from": result.resumed_from, "train_s": round(result.elapsed_s, 1),
               "n_train_views": len(train_views), "n_val_views": len(held_out), "n_test_views": len(test_views),
               "subdivided_teeth": head.subdivided, **{f"time_{k}_s": round(v, 2) for k, v in result.timings.items()}}
    held_camera = held_out[0].camera_id if held_out else None
    write_json(out / "report.json", {"metrics": metrics, "warnings": warnings, "held_out_camera": held_camera,
                                     "colour": config.colour.mode,
                                     "perceptual": result.global_backbone or "off", "export": str(export),
                                     "flame_dir": str(flame_dir), "curves": result.curves.as_dict()})
    return metrics, warnings
