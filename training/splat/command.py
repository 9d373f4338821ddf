"""`gsdata render-splats PLY --cameras cameras.json --camera SERIAL -o out.png`: a debug picture.

A command, not a DAG step. Colours are written as stored (3DGS and GaussianAvatars fit them to the
sRGB images directly), clipped to 0..1, 8-bit; the camera must be undistorted (GaussianAvatars'
export is).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from gsdata import console
from gsdata.errors import GsdataError
from gsdata.registry import Stage
from training.splat.settings import SplatSettings


@dataclass(frozen=True)
class RenderSplatsConfig:
    """How to draw the picture."""

    backend: Literal["auto", "torch", "cpu", "gsplat"] = "auto"
    """Renderer backend; auto: gsplat on a GPU, else the numba cpu one."""
    background: float = 1.0
    """Background grey level, 0..1."""
    alpha: bool = False
    """Also write the alpha image next to the picture (OUT stem + '.alpha.png')."""
    splat: SplatSettings = field(default_factory=SplatSettings)
    """Splatting maths settings."""


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("ply", type=Path, help="Gaussian PLY (3DGS layout, optionally GaussianAvatars' binding)")
    parser.add_argument("--cameras", type=Path, required=True, help="cameras.json (calibration export)")
    parser.add_argument("-o", "--out", type=Path, required=True, help="output PNG")


def _command(args: argparse.Namespace, config: RenderSplatsConfig) -> int:
    import numpy as np
    import torch

    from gsdata.atomic import write_bytes
    from gsdata.media.image import encode_png
    from gsdata.records.cameras import read_cameras_json
    from training.splat.camera import SplatCamera
    from training.splat.dispatch import render
    from training.splat.ply import read_ply

    if not args.camera or len(args.camera) != 1:
        raise GsdataError("gsdata render-splats: give exactly one --camera SERIAL")
    serial = args.camera[0]
    cameras = read_cameras_json(args.cameras)
    if serial not in cameras:
        raise GsdataError(f"{args.cameras}: no camera {serial!r}; it has {', '.join(sorted(cameras))}")
    try:
        camera = SplatCamera.from_calibrated(cameras[serial], name=f"{args.cameras}: camera {serial}")
    except ValueError as error:
        raise GsdataError(str(error)) from error
    gaussians = read_ply(args.ply)
    device = "cuda" if config.backend in ("auto", "gsplat") and torch.cuda.is_available() else "cpu"
    gaussians = type(gaussians)(**{k: v.to(device) for k, v in gaussians.tensors().items()})
    background = torch.full((3,), float(config.background), device=device)
    with torch.no_grad():
        out = render(gaussians, camera, background, backend=config.backend, settings=config.splat)
    images = {args.out: out.rgb}
    if config.alpha:
        images[args.out.with_suffix(".alpha.png")] = out.alpha[..., None]
    for path, image in images.items():
        pixels = np.round(np.clip(image.detach().cpu().numpy(), 0.0, 1.0) * 255).astype(np.uint8)
        write_bytes(path, encode_png(pixels if pixels.shape[-1] == 3 else pixels[..., 0], path))
    console.summary(f"gsdata render-splats: {len(gaussians)} Gaussians, {int(out.visible.sum())} visible, "
                    f"camera {serial} {camera.width}x{camera.height}, backend {out.backend} -> {args.out}")
    return 0


STAGE = Stage(description="Render a Gaussian PLY from one calibrated camera to a PNG "
              "(a debug picture).", config=RenderSplatsConfig, add_arguments=_arguments, command=_command)
