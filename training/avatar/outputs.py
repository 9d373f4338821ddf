"""What a trained avatar leaves in training/<subject>/avatar/.

- avatar.pt: the whole model (AvatarModel.load); colour_mlp.pt: the colour MLP, its meta and the latents
  (what the speech model refines);
- point_cloud.ply: GaussianAvatars' layout (local positions / scales / rotations, binding_0), f_dc the
  MLP's neutral-expression frontal colour; flame_param.npz beside it: the FLAME table of every timestep
  (GaussianAvatars' keys, rows in timestep order, shape and static_offset once);
- config.json (the effective config), report.json;
- pictures: heldout.png (renders beside the captured frames, error maps), curves.png (loss, PSNR,
  Gaussian count), orbit.mp4 (a test sequence from a camera swinging around the head).
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from gsdata.atomic import write_bytes, write_text
from gsdata.media.image import encode_png
from training.avatar.checkpoint import Curves, save_torch
from training.avatar.dataset import AvatarView, FlameParams
from training.avatar.evaluate import render_view
from training.avatar.model import AvatarModel
from training.avatar.train import Frames
from training.splat.gaussians import Gaussians
from training.splat.ply import write_ply
from training.splat.reference import SH_C0

PICTURE_VIEWS = 4
VIDEO_YAW_DEG = 30.0


def ply_gaussians(model: AvatarModel) -> Gaussians:
    """The model as GaussianAvatars stores it: local attributes, SH (or the MLP's frontal colour as f_dc)."""
    sh = model.sh.detach() if model.mode == "sh" else ((model.neutral_frontal_rgb() - 0.5) / SH_C0)[:, None]
    return Gaussians(means=model.means.detach(), log_scales=model.log_scales.detach(), quats=model.quats.detach(),
                     opacity_logits=model.opacity_logits.detach(), sh=sh, binding=model.binding.int())


def flame_table(params: FlameParams) -> bytes:
    arrays = {k: v.numpy() for k, v in params.poses.items()}
    arrays.update(expr=params.expr.numpy(), shape=params.shape.numpy(),
                  timesteps=np.asarray(params.timesteps, np.int64))
    if params.static_offset is not None:
        arrays["static_offset"] = params.static_offset.numpy()
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def write_model_files(model: AvatarModel, params: FlameParams, folder: Path) -> None:
    save_torch(model.state(), folder / "avatar.pt")
    if model.mode == "mlp":
        save_torch({"meta": model.meta(), "mlp": model.mlp.state_dict(), "latents": model.latents.detach().clone(),
                    "binding": model.binding.clone()}, folder / "colour_mlp.pt")
    write_ply(folder / "point_cloud.ply", ply_gaussians(model))
    write_bytes(folder / "flame_param.npz", flame_table(params))


def _pixels(image: torch.Tensor) -> np.ndarray:
    return np.round(image.clamp(0, 1).numpy() * 255).astype(np.uint8)


def heldout_picture(model: AvatarModel, frames: Frames, views: tuple[AvatarView, ...], backend: str,
                    settings, path: Path) -> None:
    """Rows of (captured, rendered, |error| x 4) for up to PICTURE_VIEWS views spread over ``views``."""
    picks = [views[i] for i in np.linspace(0, len(views) - 1, min(PICTURE_VIEWS, len(views))).astype(int)]
    rows = []
    for view in picks:
        rendered = render_view(model, frames, view, backend, settings)
        target, _ = frames.image(view)
        error = ((rendered - target).abs().mean(-1, keepdim=True) * 4).clamp(0, 1).expand(-1, -1, 3)
        rows.append(np.concatenate([_pixels(target), _pixels(rendered), _pixels(1 - error)], axis=1))
    write_bytes(path, encode_png(np.concatenate(rows, axis=0), path))


def curves_picture(curves: Curves, path: Path) -> None:
    from gsdata.report.plots import _pyplot

    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    for ax, values, label in zip(axes, (curves.loss, curves.psnr, curves.n_gaussians),
                                 ("training loss", "training PSNR (dB)", "Gaussians")):
        ax.plot(curves.iteration, values)
        ax.set_xlabel("iteration")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    write_bytes(path, buffer.getvalue())


def _orbit(view: AvatarView, centre: np.ndarray, angle: float) -> AvatarView:
    """``view``'s camera turned by ``angle`` radians about the vertical axis through ``centre``."""
    c, s = math.cos(angle), math.sin(angle)
    turn = np.eye(4)
    turn[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    shift, back = np.eye(4), np.eye(4)
    shift[:3, 3], back[:3, 3] = -centre, centre
    return replace(view, world_2_cam=view.world_2_cam @ back @ turn.T @ shift)


def orbit_video(model: AvatarModel, frames: Frames, views: tuple[AvatarView, ...], n_frames: int, backend: str,
                settings, path: Path, fps: int = 24) -> int:
    """An mp4 (PyAV, h264) of the timesteps of ``views`` seen from the first view's camera swinging
    +-VIDEO_YAW_DEG around the head; returns the number of frames written."""
    import av

    timesteps = sorted({v.timestep for v in views})
    by_step = {t: next(v for v in views if v.timestep == t) for t in timesteps}
    base = views[0]
    centre = frames.vertices(base.timestep).mean(0).numpy().astype(np.float64)
    buffer = io.BytesIO()
    with av.open(buffer, mode="w", format="mp4") as container:
        w, h = base.width // frames.downscale // 2 * 2, base.height // frames.downscale // 2 * 2
        stream = container.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        for i in range(n_frames):
            t = timesteps[i % len(timesteps)]
            angle = math.radians(VIDEO_YAW_DEG) * math.sin(2 * math.pi * i / n_frames)
            view = _orbit(by_step[t], centre, angle)
            rgb = _pixels(render_view(model, frames, view, backend, settings))[:h, :w]
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    write_bytes(path, buffer.getvalue())
    return n_frames


def write_json(path: Path, value: dict) -> None:
    write_text(path, json.dumps(value, indent=2, default=str) + "\n")
