"""The colour model photometric fitting uses: per-vertex linear albedo lit by second-order spherical
harmonics (9 coefficients per colour channel) in world space, as VHAP's SH lighting."""

from __future__ import annotations

import math

import torch

from tracking.render.differentiable import render
from tracking.render.shade import vertex_normals

SH_C0 = 0.5 / math.sqrt(math.pi)
SH_C1 = math.sqrt(3.0 / (4.0 * math.pi))
SH_C2 = (0.5 * math.sqrt(15.0 / math.pi), 0.25 * math.sqrt(5.0 / math.pi), 0.25 * math.sqrt(15.0 / math.pi))


def sh_basis(normals: torch.Tensor) -> torch.Tensor:
    """Real spherical harmonics up to band 2 at unit normals. normals: (..., 3) -> (..., 9)."""
    x, y, z = normals.unbind(-1)
    return torch.stack((
        torch.full_like(x, SH_C0),
        SH_C1 * y, SH_C1 * z, SH_C1 * x,
        SH_C2[0] * x * y, SH_C2[0] * y * z, SH_C2[1] * (3 * z * z - 1), SH_C2[0] * x * z,
        SH_C2[2] * (x * x - y * y),
    ), dim=-1)


def initial_lighting(ambient: float = 1.0) -> torch.Tensor:
    """(9, 3) SH coefficients of a uniform light giving shading ``ambient`` in every direction."""
    sh = torch.zeros(9, 3)
    sh[0] = ambient / SH_C0
    return sh


def shade(albedo: torch.Tensor, normals: torch.Tensor, sh: torch.Tensor) -> torch.Tensor:
    """Linear colour = albedo * (SH irradiance at the normal), clamped at 0.

    albedo: (..., 3); normals: (..., 3), any length (normalised here); sh: (9, 3) -> (..., 3).
    """
    n = torch.nn.functional.normalize(normals, dim=-1, eps=1e-8)
    irradiance = (sh_basis(n) @ sh).clamp(min=0.0)
    return albedo * irradiance



@torch.no_grad()
def sample_albedo(vertices: torch.Tensor, faces: torch.Tensor, refs, sh: torch.Tensor,
                  depth_tol_m: float = 0.004) -> torch.Tensor:
    """A starting albedo: every vertex's colour averaged over the views and frames that see it, divided by
    the shading of ``sh``; unseen vertices get the mean. vertices: (B, V, 3) world, one row per FrameRef
    -> (V, 3)."""

    V = vertices.shape[1]
    total = torch.zeros(V, 3)
    count = torch.zeros(V)
    for b, ref in enumerate(refs):
        irradiance = shade(torch.ones(V, 3), vertex_normals(vertices[b], faces), sh).clamp(min=0.05)
        for c, view in enumerate(ref.obs.views):
            image, matte = ref.obs.image(c, ref.frame), ref.obs.matte(c, ref.frame)
            if image is None or matte is None:
                continue
            cam = view.to_camera(vertices[b])
            out = render(cam, faces, view.K_image, view.height, view.width)
            uv = cam[:, :2] / cam[:, 2:] * torch.stack((view.K_image[0, 0], view.K_image[1, 1])) + view.K_image[:2, 2]
            col, row = uv[:, 0].round().long(), uv[:, 1].round().long()
            inside = (col >= 0) & (col < view.width) & (row >= 0) & (row < view.height)
            col, row = col.clamp(0, view.width - 1), row.clamp(0, view.height - 1)
            seen = inside & ((out.depth[row, col] - cam[:, 2]).abs() < depth_tol_m)
            seen &= torch.from_numpy(matte)[row, col] > 0.9
            colour = torch.from_numpy(image)[row, col] / irradiance
            total[seen] += colour[seen]
            count[seen] += 1
    albedo = total / count.clamp(min=1)[:, None]
    if bool((count > 0).any()):
        albedo[count == 0] = albedo[count > 0].mean(0)
    else:
        albedo[:] = 0.5
    return albedo.clamp(0.0, 1.0)
