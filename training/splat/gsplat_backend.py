"""The `gsplat` backend: `gsplat.rasterization` (1.5.3) on CUDA, with our conventions.

Conventions translated: OpenCV K (pixel centres at integers) -> gsplat's (centres at j + 0.5) by
cx + 0.5, cy + 0.5, and means2d back by -0.5; log-scales and opacity logits activated here (gsplat
takes scales and opacities); depth is gsplat's "RGB+ED" expected depth. gsplat fixes alpha_max at
0.999, alpha_min at 1/255 and the transmittance floor at 1e-4 (SplatSettings' values for those are not
used by this backend). Never called on CPU: gsplat's CUDA wrappers there try to JIT-build CUDA sources.
"""

from __future__ import annotations

import torch

from training.splat.camera import SplatCamera
from training.splat.gaussians import Gaussians
from training.splat.result import SplatRender
from training.splat.settings import SplatSettings


def render_gsplat(gaussians: Gaussians, camera: SplatCamera, background: torch.Tensor,
                  settings: SplatSettings) -> SplatRender:
    """One view with gsplat; the Gaussians (and background) must be CUDA tensors."""
    if gaussians.means.device.type != "cuda" or not torch.cuda.is_available():
        raise ValueError("backend 'gsplat' needs CUDA tensors and a GPU torch can see; "
                         "use backend='cpu' (or 'auto') on this machine")
    from gsplat import rasterization

    K = camera.K.clone()
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    if gaussians.rgb is not None:
        colors, sh_degree = gaussians.rgb, None
    else:
        colors, sh_degree = gaussians.sh, gaussians.sh_degree
    renders, alphas, meta = rasterization(
        means=gaussians.means, quats=gaussians.quats, scales=torch.exp(gaussians.log_scales),
        opacities=torch.sigmoid(gaussians.opacity_logits), colors=colors,
        viewmats=camera.world_2_cam[None], Ks=K[None], width=camera.width, height=camera.height,
        near_plane=settings.near_plane, far_plane=settings.far_plane, eps2d=settings.eps2d, sh_degree=sh_degree,
        packed=False, tile_size=settings.tile_size, backgrounds=background[None], render_mode="RGB+ED",
        rasterize_mode="antialiased" if settings.antialiased else "classic")
    means2d = meta["means2d"]  # (1, N, 2): the tensor the screen-space gradient lands on
    if means2d.requires_grad:
        means2d.retain_grad()
    radii = meta["radii"][0].to(torch.int32)
    return SplatRender(rgb=renders[0, ..., :3], alpha=alphas[0, ..., 0], depth=renders[0, ..., 3], radii=radii,
                       visible=(radii > 0).any(-1), means2d=means2d[0].detach() - 0.5, backend="gsplat",
                       means2d_source=means2d)
