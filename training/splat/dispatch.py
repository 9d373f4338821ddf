"""`render`: one interface to the splat backends (torch reference, numba cpu, gsplat on CUDA); it picks the
backend and dispatches."""

from __future__ import annotations

import torch

from gsdata.geometry.camera import CalibratedCamera
from training.splat import reference
from training.splat.camera import SplatCamera
from training.splat.gaussians import Gaussians
from training.splat.result import SplatRender
from training.splat.settings import SplatSettings

BACKENDS = ("auto", "torch", "cpu", "gsplat")


def pick_backend(backend: str, device: torch.device) -> str:
    """Resolve "auto": gsplat on CUDA tensors, else cpu."""
    if backend not in BACKENDS:
        raise ValueError(f"render: unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
    if backend != "auto":
        return backend
    return "gsplat" if device.type == "cuda" and torch.cuda.is_available() else "cpu"


def as_splat_camera(camera: SplatCamera | CalibratedCamera) -> SplatCamera:
    if isinstance(camera, SplatCamera):
        return camera
    if isinstance(camera, CalibratedCamera):
        return SplatCamera.from_calibrated(camera)
    raise TypeError(f"render: camera must be a SplatCamera or CalibratedCamera, got {type(camera).__name__}")


def colours(gaussians: Gaussians, camera: SplatCamera) -> torch.Tensor:
    """(N,3) per-Gaussian colour towards this camera."""
    if gaussians.rgb is not None:
        return gaussians.rgb
    return reference.sh_to_rgb(gaussians.sh, gaussians.means - camera.centre)


def render(gaussians: Gaussians, camera: SplatCamera | CalibratedCamera, background: torch.Tensor | None = None,
           backend: str = "auto", settings: SplatSettings | None = None) -> SplatRender:
    """Draw `gaussians` seen by `camera` over `background` (3,) (default black); see `reference` for the maths."""
    settings = settings or SplatSettings()
    means = gaussians.means
    name = pick_backend(backend, means.device)
    cam = as_splat_camera(camera).to(means.dtype, means.device)
    if background is None:
        background = torch.zeros(3, dtype=means.dtype, device=means.device)
    if tuple(background.shape) != (3,):
        raise ValueError(f"render: background must have shape (3,), got {tuple(background.shape)}")
    if name == "gsplat":
        from training.splat.gsplat_backend import render_gsplat

        return render_gsplat(gaussians, cam, background, settings)
    if name == "cpu" and means.device.type != "cpu":
        raise ValueError("render: backend 'cpu' takes CPU tensors; move the Gaussians to the CPU or use 'gsplat'")
    if name == "cpu":
        from training.splat.cpu_project import project_cpu as project
    else:
        project = reference.project
    projected = project(means, gaussians.log_scales, gaussians.quats, gaussians.opacity_logits,
                        cam.K, cam.world_2_cam, cam.width, cam.height, settings)
    if projected.means2d.requires_grad:
        projected.means2d.retain_grad()
    colors = colours(gaussians, cam)
    if name == "torch":
        sums = reference.composite_tiled(projected, colors, cam.width, cam.height, settings)
    else:
        from training.splat.cpu import composite_cpu

        sums = composite_cpu(projected, colors, cam.width, cam.height, settings)
    rgb, alpha, depth = reference.finish(*sums, background)
    return SplatRender(rgb=rgb, alpha=alpha, depth=depth, radii=projected.radii, visible=projected.visible,
                       means2d=projected.means2d, backend=name)
