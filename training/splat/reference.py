"""The splatting maths in plain PyTorch: the specification every backend is tested against.

Everything here is a small pure function on tensors, differentiable by autograd (checked with
`torch.autograd.gradcheck` in float64). Notation: N Gaussians, P pixels, OpenCV pinhole camera
(integer pixel coordinates are pixel centres), camera-space z forward.

Projection (per Gaussian; 3DGS, Kerbl et al. 2023, Sec. 4; gsplat's `fully_fused_projection`):

- Rotation R from the normalised quaternion q = (w, x, y, z); S = diag(exp(log_scales)).
  World covariance  Sigma = R S S^T R^T.
- Camera space: mu_c = W mu + t, Sigma_c = W Sigma W^T, (W, t) = world_2_cam.
  Gaussians with z < near_plane or z > far_plane are culled (so are those behind the camera).
- EWA splatting (Zwicker et al. 2002): the 2D covariance is J Sigma_c J^T with the Jacobian of the
  perspective map at mu_c, J = [[fx/z, 0, -fx tx/z^2], [0, fy/z, -fy ty/z^2]], where (tx, ty) is
  (x, y) with x/z, y/z clamped to the view frustum widened by 30% of the half field of view on each
  side (3DGS / gsplat: keeps J bounded for Gaussians far outside the image). The 2D mean is the
  unclamped projection (fx x/z + cx, fy y/z + cy).
- Low-pass dilation: cov2d += eps2d I (eps2d = 0.3 px^2, so a Gaussian covers at least about a pixel).
  In gsplat's "antialiased" mode (Mip-Splatting's 2D filter) opacity is also multiplied by
  sqrt(det(cov2d) / det(cov2d + eps2d I)), so that dilation keeps the Gaussian's energy.
  A Gaussian whose dilated covariance is not positive definite is culled. conic = inverse(cov2d).
- Support: a Gaussian of opacity o affects a pixel only where alpha = o exp(-sigma) >= 1/255, i.e.
  sigma <= log(255 o), sigma = 1/2 d^T conic d, d = pixel - mean2d. A Gaussian with o < 1/255 is
  culled. Screen radii (per image axis, for densification and tiling) are gsplat's opacity-aware
  box: r = ceil(k sqrt(cov2d_axis)), k = min(extent_sigma, sqrt(2 log(255 o))), extent_sigma = 3.33;
  Gaussians whose box lies wholly outside the image are culled. 3DGS uses a square of 3 sigma of the
  major axis instead (see below).

Compositing (per pixel, front to back in camera depth z; per-tile depth sorting gives the same order
because each tile holds the globally depth-sorted list restricted to the Gaussians touching it):

- alpha_i = min(alpha_max, o_i exp(-sigma_i)); a Gaussian with alpha_i < 1/255 (or sigma_i < 0) is
  skipped at that pixel; alpha_max = 0.99 (3DGS; gsplat hard-codes 0.999: a setting here).
- T_i = prod_{j<i} (1 - alpha_j). The pixel stops *before* the first Gaussian whose inclusion would
  take T to 1e-4 or below (that Gaussian and all behind it are dropped), as in 3DGS and gsplat.
- colour = sum_i alpha_i T_i c_i + T_final background; alpha = 1 - T_final;
  expected depth = sum_i alpha_i T_i z_i / alpha (gsplat "RGB+ED"; 0 where alpha is 0).
- Colour c_i is the given RGB, or the SH expansion (degree <= 3, 3DGS constants) towards the
  camera centre, plus 0.5, clamped below at 0 (3DGS / gsplat).

Where we differ from the references, and why:

- Pixel convention: OpenCV K, pixel centres at integers. gsplat puts pixel centres at j + 0.5, so the
  gsplat backend passes cx + 0.5, cy + 0.5 and the frustum-clamp limits here use the shifted centre,
  which makes the two identical. means2d is reported in OpenCV pixels.
- Support is exactly {alpha >= 1/255}, independent of tiling: 3DGS evaluates every pixel of every
  tile its 3-sigma square touches (so it can also draw, at alpha up to 0.011 o, pixels between 3 and
  3.33 sigma that happen to share a tile) and gsplat the tiles of its 3.33-sigma box (which contains
  the alpha >= 1/255 set, so gsplat and this agree). A tile-independent support makes the image a
  function of the Gaussians alone, which is what the tests check backends against.
- Gradients respect the alpha clamp (zero where o exp(-sigma) > alpha_max), as gsplat's backward and
  autograd do; 3DGS's CUDA backward ignores the clamp.
- The screen-space mean gradient is d loss / d means2d in pixels (gsplat's), not 3DGS's NDC-scaled one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from training.splat.settings import SplatSettings

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
         -0.4570457994644658, 1.445305721320277, -0.5900435899266435)


@dataclass(frozen=True, eq=False)
class Projected:
    """Per-Gaussian screen-space quantities (N rows; rows of culled Gaussians are finite but unused)."""

    means2d: torch.Tensor
    """(N,2) projected means, OpenCV pixels."""
    conics: torch.Tensor
    """(N,3) inverse dilated 2D covariance (a, b, c): sigma = a dx^2/2 + b dx dy + c dy^2/2."""
    opacities: torch.Tensor
    """(N,) opacity used for compositing (sigmoid of the logit, times the compensation if antialiased)."""
    depths: torch.Tensor
    """(N,) camera-space z, metres."""
    radii: torch.Tensor
    """(N,2) int32 screen radii along x and y, pixels; 0 for culled Gaussians."""
    visible: torch.Tensor
    """(N,) bool: not culled (in front, inside the depth range, on screen, opaque enough)."""


def quat_to_rotmat(quats: torch.Tensor) -> torch.Tensor:
    """(N,4) quaternions (w, x, y, z), any norm -> (N,3,3) rotation matrices."""
    w, x, y, z = torch.nn.functional.normalize(quats, dim=-1).unbind(-1)
    rows = [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]
    return torch.stack(rows, -1).reshape(quats.shape[:-1] + (3, 3))


def covariance(log_scales: torch.Tensor, quats: torch.Tensor) -> torch.Tensor:
    """(N,3) log-scales, (N,4) quaternions -> (N,3,3) world covariance R S S^T R^T."""
    M = quat_to_rotmat(quats) * torch.exp(log_scales)[:, None, :]
    return M @ M.transpose(-1, -2)


def to_camera(means: torch.Tensor, cov: torch.Tensor, world_2_cam: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(N,3) means, (N,3,3) covariances, (4,4) world_2_cam -> camera-space means (N,3), covariances (N,3,3)."""
    W, t = world_2_cam[:3, :3], world_2_cam[:3, 3]
    return means @ W.T + t, W @ cov @ W.T


def perspective_jacobian(means_c: torch.Tensor, K: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """(N,3) camera-space means (z > 0), (3,3) K -> (N,2,3) Jacobian of the pixel projection, frustum-clamped."""
    fx, fy = K[0, 0], K[1, 1]
    cx, cy = K[0, 2] + 0.5, K[1, 2] + 0.5  # image-corner origin, as the gsplat limits are written
    x, y, z = means_c.unbind(-1)
    lim_x = 0.3 * 0.5 * width / fx
    lim_y = 0.3 * 0.5 * height / fy
    tx = z * torch.clamp(x / z, min=-(cx / fx + lim_x), max=(width - cx) / fx + lim_x)
    ty = z * torch.clamp(y / z, min=-(cy / fy + lim_y), max=(height - cy) / fy + lim_y)
    zero = torch.zeros_like(z)
    rows = [fx / z, zero, -fx * tx / (z * z), zero, fy / z, -fy * ty / (z * z)]
    return torch.stack(rows, -1).reshape(-1, 2, 3)


def project_means(means_c: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """(N,3) camera-space means (z > 0) -> (N,2) OpenCV pixel coordinates."""
    x, y, z = means_c.unbind(-1)
    return torch.stack([K[0, 0] * x / z + K[0, 2], K[1, 1] * y / z + K[1, 2]], -1)


def dilate(cov2d: torch.Tensor, eps2d: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(N,2,2) screen covariances -> dilated (a, b, c) (N,3), its determinant (N,), compensation (N,)."""
    a, b, c = cov2d[:, 0, 0] + eps2d, cov2d[:, 0, 1], cov2d[:, 1, 1] + eps2d
    det_orig = cov2d[:, 0, 0] * cov2d[:, 1, 1] - b * b
    det = a * c - b * b
    safe = torch.where(det > 0, det, torch.ones_like(det))
    compensation = torch.sqrt(torch.clamp(det_orig / safe, min=1e-30)) * (det_orig > 0)
    return torch.stack([a, b, c], -1), det, compensation


def conic_of(cov_abc: torch.Tensor, det: torch.Tensor) -> torch.Tensor:
    """(N,3) covariance (a, b, c) with determinant (N,) -> (N,3) inverse (c, -b, a) / det; 0 where det <= 0."""
    safe = torch.where(det > 0, det, torch.ones_like(det))
    a, b, c = cov_abc.unbind(-1)
    return torch.stack([c, -b, a], -1) / safe[:, None] * (det > 0)[:, None]


def support_extent(conics: torch.Tensor, opacities: torch.Tensor, alpha_min: float) -> torch.Tensor:
    """(N,3) conics, (N,) opacities -> (N,2) half width and height, pixels, of the set alpha >= alpha_min."""
    with torch.no_grad():
        a, b, c = conics.unbind(-1)
        det = a * c - b * b
        level = 2.0 * torch.log(torch.clamp(opacities, min=alpha_min) / alpha_min)
        inv = torch.where(det > 0, 1.0 / torch.where(det > 0, det, torch.ones_like(det)), torch.zeros_like(det))
        return torch.sqrt(level[:, None] * torch.stack([c, a], -1) * inv[:, None])


def screen_radii(cov_abc: torch.Tensor, opacities: torch.Tensor, extent_sigma: float,
                 alpha_min: float) -> torch.Tensor:
    """(N,3) dilated covariance, (N,) opacity -> (N,2) int32 opacity-aware box half sizes, pixels."""
    with torch.no_grad():
        level = torch.log(torch.clamp(opacities, min=alpha_min) / alpha_min)
        k = torch.clamp(torch.sqrt(2.0 * level), max=extent_sigma)
        sd = torch.sqrt(torch.clamp(cov_abc[:, [0, 2]], min=0.0))
        return torch.ceil(k[:, None] * sd).to(torch.int32)


def project(means: torch.Tensor, log_scales: torch.Tensor, quats: torch.Tensor, opacity_logits: torch.Tensor,
            K: torch.Tensor, world_2_cam: torch.Tensor, width: int, height: int,
            settings: SplatSettings) -> Projected:
    """World Gaussians -> screen-space Gaussians (see the module docstring for the maths)."""
    means_c, cov_c = to_camera(means, covariance(log_scales, quats), world_2_cam)
    z = means_c[:, 2]
    in_range = (z >= settings.near_plane) & (z <= settings.far_plane)
    # Culled Gaussians get a harmless depth so that no NaN reaches autograd through torch.where.
    safe_c = torch.where(in_range[:, None], means_c, torch.tensor([0.0, 0.0, 1.0], dtype=means.dtype,
                                                                  device=means.device))
    J = perspective_jacobian(safe_c, K, width, height)
    cov_abc, det, compensation = dilate(J @ cov_c @ J.transpose(-1, -2), settings.eps2d)
    opacities = torch.sigmoid(opacity_logits)
    if settings.antialiased:
        opacities = opacities * compensation
    means2d = project_means(safe_c, K)
    radii = screen_radii(cov_abc, opacities, settings.extent_sigma, settings.alpha_min)
    with torch.no_grad():
        u, v = means2d[:, 0] + 0.5, means2d[:, 1] + 0.5
        rx, ry = radii[:, 0], radii[:, 1]
        on_screen = (u + rx > 0) & (u - rx < width) & (v + ry > 0) & (v - ry < height)
        visible = in_range & (det > 0) & (opacities >= settings.alpha_min) & ((rx > 0) | (ry > 0)) & on_screen
    radii = radii * visible[:, None]
    return Projected(means2d=means2d, conics=conic_of(cov_abc, det), opacities=opacities, depths=z,
                     radii=radii, visible=visible)


def sh_to_rgb(sh: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """(N,K,3) SH coefficients, (N,3) view directions (any length) -> (N,3) colour, clamped at 0 after +0.5."""
    x, y, z = torch.nn.functional.normalize(dirs, dim=-1).unbind(-1)
    x, y, z = x[:, None], y[:, None], z[:, None]
    k = sh.shape[1]
    out = SH_C0 * sh[:, 0]
    if k > 1:
        out = out - SH_C1 * y * sh[:, 1] + SH_C1 * z * sh[:, 2] - SH_C1 * x * sh[:, 3]
    if k > 4:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        out = (out + SH_C2[0] * xy * sh[:, 4] + SH_C2[1] * yz * sh[:, 5] + SH_C2[2] * (2 * zz - xx - yy) * sh[:, 6]
               + SH_C2[3] * xz * sh[:, 7] + SH_C2[4] * (xx - yy) * sh[:, 8])
    if k > 9:
        out = (out + SH_C3[0] * y * (3 * xx - yy) * sh[:, 9] + SH_C3[1] * xy * z * sh[:, 10]
               + SH_C3[2] * y * (4 * zz - xx - yy) * sh[:, 11] + SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy) * sh[:, 12]
               + SH_C3[4] * x * (4 * zz - xx - yy) * sh[:, 13] + SH_C3[5] * z * (xx - yy) * sh[:, 14]
               + SH_C3[6] * x * (xx - 3 * yy) * sh[:, 15])
    return torch.clamp(out + 0.5, min=0.0)


def composite(pixels: torch.Tensor, means2d: torch.Tensor, conics: torch.Tensor, opacities: torch.Tensor,
              colors: torch.Tensor, depths: torch.Tensor,
              settings: SplatSettings) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Front-to-back alpha compositing of n depth-sorted Gaussians at P pixels.

    pixels (P,2) OpenCV coordinates; means2d (n,2), conics (n,3), opacities (n,), colors (n,3),
    depths (n,) sorted front to back. Returns (colour (P,3) without background, depth sum (P,),
    final transmittance (P,)).
    """
    d = pixels[:, None, :] - means2d[None, :, :]
    dx, dy = d[..., 0], d[..., 1]
    a, b, c = conics[:, 0], conics[:, 1], conics[:, 2]
    sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
    raw = opacities * torch.exp(-sigma)
    alpha = torch.clamp(raw, max=settings.alpha_max)
    alpha = torch.where((sigma >= 0) & (raw >= settings.alpha_min), alpha, torch.zeros_like(alpha))
    with torch.no_grad():
        keep = torch.cumprod(1 - alpha, dim=1) > settings.transmittance_min
    alpha = alpha * keep
    T = torch.cumprod(torch.cat([alpha.new_ones(alpha.shape[0], 1), 1 - alpha], dim=1), dim=1)
    weights = alpha * T[:, :-1]
    return weights @ colors, weights @ depths, T[:, -1]


def finish(color_sum: torch.Tensor, depth_sum: torch.Tensor, transmittance: torch.Tensor,
           background: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Colour sum (...,3), depth sum (...), final T (...), background (3,) -> rgb, alpha, expected depth."""
    alpha = 1 - transmittance
    rgb = color_sum + transmittance[..., None] * background
    depth = depth_sum / torch.clamp(alpha, min=1e-10)
    return rgb, alpha, depth


def composite_tiled(projected: Projected, colors: torch.Tensor, width: int, height: int,
                    settings: SplatSettings) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """`composite` over the whole image, one tile at a time (each tile sees only the Gaussians whose
    alpha >= alpha_min box touches it: the same result as one dense pass, in memory a tile's worth).

    Returns colour sum (H,W,3), depth sum (H,W), final transmittance (H,W).
    """
    order = torch.argsort(torch.where(projected.visible, projected.depths.detach(),
                                      torch.full_like(projected.depths, math.inf)), stable=True)
    order = order[projected.visible[order]]
    m2d = projected.means2d.detach()[order]
    rad = support_extent(projected.conics[order], projected.opacities[order], settings.alpha_min)
    tile = settings.tile_size
    dtype = projected.means2d.dtype
    color_rows, depth_rows, t_rows = [], [], []
    for y0 in range(0, height, tile):
        colour_tiles, depth_tiles, t_tiles = [], [], []
        for x0 in range(0, width, tile):
            x1, y1 = min(x0 + tile, width) - 1, min(y0 + tile, height) - 1
            device = m2d.device
            ys, xs = torch.meshgrid(torch.arange(y0, y1 + 1, dtype=dtype, device=device),
                                    torch.arange(x0, x1 + 1, dtype=dtype, device=device), indexing="ij")
            pixels = torch.stack([xs.reshape(-1), ys.reshape(-1)], -1)
            touch = ((m2d[:, 0] + rad[:, 0] >= x0) & (m2d[:, 0] - rad[:, 0] <= x1)
                     & (m2d[:, 1] + rad[:, 1] >= y0) & (m2d[:, 1] - rad[:, 1] <= y1))
            ids = order[touch]
            cs, ds, ts = composite(pixels, projected.means2d[ids], projected.conics[ids], projected.opacities[ids],
                                   colors[ids], projected.depths[ids], settings)
            shape = (y1 - y0 + 1, x1 - x0 + 1)
            colour_tiles.append(cs.reshape(shape + (3,)))
            depth_tiles.append(ds.reshape(shape))
            t_tiles.append(ts.reshape(shape))
        color_rows.append(torch.cat(colour_tiles, 1))
        depth_rows.append(torch.cat(depth_tiles, 1))
        t_rows.append(torch.cat(t_tiles, 1))
    return torch.cat(color_rows, 0), torch.cat(depth_rows, 0), torch.cat(t_rows, 0)
