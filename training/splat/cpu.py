"""The fast CPU compositor: numba, tile-based, forward and analytic backward, parallel over tiles.

Projection and colour (per Gaussian, cheap) stay in torch (`reference.project`, autograd); this module
replaces `reference.composite_tiled`, the per-pixel part, with the same result (float32 inside).

Layout: visible Gaussians are depth-sorted once and packed as float32 rows
(mx, my, conic a, b, c, opacity, r, g, b, z, level) with level = log(opacity / alpha_min), the
Mahalanobis level of the alpha >= alpha_min ellipse. Binning walks them in depth order and lists a
Gaussian in a tile only where that ellipse meets the tile's pixel-centre box (exact test), so every
tile list is depth-sorted without a sort. Within a tile each Gaussian visits only the pixels of its
ellipse: per tile row, the span solved from the quadratic. The forward pass keeps per pixel the index
of the last Gaussian composited; the backward pass re-walks each tile's list back to front (as 3DGS
does), recovering T by division, and writes one gradient row per (tile, Gaussian) pair, summed per
Gaussian afterwards (no atomics, so the result does not depend on the thread count).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from tracking.render.jit import numba
from training.splat.reference import Projected
from training.splat.settings import SplatSettings

if numba is None:  # pragma: no cover - numba is a declared dependency
    raise ImportError("training.splat.cpu needs numba (a gsdata dependency); use backend='torch'")

njit, prange = numba.njit, numba.prange

MX, MY, CA, CB, CC, OP, CR, CG, CBL, DZ, LEVEL = range(11)
N_PARAMS = 11
N_GRADS = 10  # mx, my, conic a, b, c, opacity, r, g, b, z
SPAN_MARGIN = 1e-3  # widen the solved spans so rounding never drops a pixel the alpha test would keep


@njit(cache=True, fastmath=True)
def _hits_box(mx, my, a, b, c, level, x0, x1, y0, y1):
    """Whether the ellipse sigma(p) <= level meets the box [x0, x1] x [y0, y1] (pixel centres)."""
    if x0 <= mx <= x1 and y0 <= my <= y1:
        return True
    best = np.inf
    for xe in (x0, x1):  # a convex quadratic is smallest on the box's boundary when the centre is outside
        dx = xe - mx
        dy = min(max(-b * dx / c, y0 - my), y1 - my)
        best = min(best, 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy)
    for ye in (y0, y1):
        dy = ye - my
        dx = min(max(-b * dy / a, x0 - mx), x1 - mx)
        best = min(best, 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy)
    return best <= level


@njit(cache=True, fastmath=True)
def _tile_range(params, g, width, height, tile):
    """Tile index range (tx0, tx1, ty0, ty1), inclusive, of Gaussian g's ellipse bounding box."""
    a, b, c, level = params[g, CA], params[g, CB], params[g, CC], params[g, LEVEL] + SPAN_MARGIN
    det = a * c - b * b
    hx, hy = math.sqrt(2.0 * level * c / det), math.sqrt(2.0 * level * a / det)
    x0 = max(0.0, math.ceil(params[g, MX] - hx))
    x1 = min(width - 1.0, math.floor(params[g, MX] + hx))
    y0 = max(0.0, math.ceil(params[g, MY] - hy))
    y1 = min(height - 1.0, math.floor(params[g, MY] + hy))
    if x0 > x1 or y0 > y1:
        return 0, -1, 0, -1
    return int(x0) // tile, int(x1) // tile, int(y0) // tile, int(y1) // tile


@njit(cache=True, fastmath=True)
def _bin(params, width, height, tile):
    """Depth-ordered Gaussians -> per-tile offsets (n_tiles+1,) and Gaussian rows (pairs,)."""
    ntx, nty = (width + tile - 1) // tile, (height + tile - 1) // tile
    offsets = np.zeros(ntx * nty + 1, np.int64)
    for sweep in range(2):
        if sweep == 1:
            for t in range(ntx * nty):
                offsets[t + 1] += offsets[t]
            ids = np.empty(offsets[-1], np.int32)
            cursor = offsets[:-1].copy()
        for g in range(params.shape[0]):
            tx0, tx1, ty0, ty1 = _tile_range(params, g, width, height, tile)
            for ty in range(ty0, ty1 + 1):
                for tx in range(tx0, tx1 + 1):
                    x0, y0 = tx * tile, ty * tile
                    x1, y1 = min(x0 + tile, width) - 1, min(y0 + tile, height) - 1
                    if _hits_box(params[g, MX], params[g, MY], params[g, CA], params[g, CB], params[g, CC],
                                 params[g, LEVEL] + SPAN_MARGIN, x0, x1, y0, y1):
                        t = ty * ntx + tx
                        if sweep == 0:
                            offsets[t + 1] += 1
                        else:
                            ids[cursor[t]] = g
                            cursor[t] += 1
    return offsets, ids


@njit(cache=True, fastmath=True)
def _span(mx, a, b, c, level, dy, x0, x1):
    """Pixel columns [j0, j1] of row offset dy inside the ellipse, clipped to [x0, x1] (j0 > j1: none)."""
    disc = (b * dy) ** 2 - a * (c * dy * dy - 2.0 * level)
    if disc < 0.0:
        return 1, 0
    root = math.sqrt(disc)
    lo = max(mx + (-b * dy - root) / a, x0 - 1.0)
    hi = min(mx + (-b * dy + root) / a, x1 + 1.0)
    return max(x0, int(math.ceil(lo))), min(x1, int(math.floor(hi)))


@njit(cache=True, fastmath=True, parallel=True)
def _forward(params, offsets, ids, width, height, tile, alpha_min, alpha_max, t_min,
             color, depth, trans, last):
    """Composite every tile front to back; fills color (H,W,3), depth (H,W), trans (H,W), last (H,W)."""
    ntx, nty = (width + tile - 1) // tile, (height + tile - 1) // tile
    for t in prange(ntx * nty):
        x0, y0 = (t % ntx) * tile, (t // ntx) * tile
        x1, y1 = min(x0 + tile, width) - 1, min(y0 + tile, height) - 1
        w = x1 - x0 + 1
        n_pix = w * (y1 - y0 + 1)
        T = np.ones(n_pix, np.float32)
        acc = np.zeros((n_pix, 4), np.float32)
        lst = np.full(n_pix, -1, np.int32)
        done = np.zeros(n_pix, np.bool_)
        n_done = 0
        for k in range(offsets[t], offsets[t + 1]):
            g = ids[k]
            mx, my, a, b, c, o = params[g, MX], params[g, MY], params[g, CA], params[g, CB], params[g,
                                                                                                    CC], params[g, OP]
            level = params[g, LEVEL] + SPAN_MARGIN
            for y in range(y0, y1 + 1):
                dy = y - my
                j0, j1 = _span(mx, a, b, c, level, dy, x0, x1)
                for x in range(j0, j1 + 1):
                    p = (y - y0) * w + (x - x0)
                    if done[p]:
                        continue
                    dx = x - mx
                    sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
                    raw = o * math.exp(-sigma)
                    if sigma < 0.0 or raw < alpha_min:
                        continue
                    alpha = min(alpha_max, raw)
                    t_next = T[p] * (1.0 - alpha)
                    if t_next <= t_min:
                        done[p] = True
                        n_done += 1
                        continue
                    weight = alpha * T[p]
                    acc[p, 0] += weight * params[g, CR]
                    acc[p, 1] += weight * params[g, CG]
                    acc[p, 2] += weight * params[g, CBL]
                    acc[p, 3] += weight * params[g, DZ]
                    T[p] = t_next
                    lst[p] = k
            if n_done == n_pix:
                break
        for p in range(n_pix):
            y, x = y0 + p // w, x0 + p % w
            color[y, x, 0], color[y, x, 1], color[y, x, 2] = acc[p, 0], acc[p, 1], acc[p, 2]
            depth[y, x], trans[y, x], last[y, x] = acc[p, 3], T[p], lst[p]


@njit(cache=True, fastmath=True, parallel=True)
def _backward(params, offsets, ids, width, height, tile, alpha_min, alpha_max,
              g_color, g_depth, g_trans, trans, last, pair_grads):
    """Re-walk every tile back to front; writes d loss / d (mx, my, a, b, c, o, r, g, b, z) per pair."""
    ntx, nty = (width + tile - 1) // tile, (height + tile - 1) // tile
    for t in prange(ntx * nty):
        x0, y0 = (t % ntx) * tile, (t // ntx) * tile
        x1, y1 = min(x0 + tile, width) - 1, min(y0 + tile, height) - 1
        w = x1 - x0 + 1
        n_pix = w * (y1 - y0 + 1)
        T = np.empty(n_pix, np.float32)
        rest = np.empty(n_pix, np.float32)  # d loss / d (what lies behind): sum_{j>i} w_j G_j + gT T_final
        gpix = np.empty((n_pix, 4), np.float32)
        lst = np.empty(n_pix, np.int32)
        k_max = -1
        for p in range(n_pix):
            y, x = y0 + p // w, x0 + p % w
            T[p] = trans[y, x]
            rest[p] = g_trans[y, x] * trans[y, x]
            gpix[p, 0], gpix[p, 1], gpix[p, 2] = g_color[y, x, 0], g_color[y, x, 1], g_color[y, x, 2]
            gpix[p, 3] = g_depth[y, x]
            lst[p] = last[y, x]
            k_max = max(k_max, last[y, x])
        for k in range(k_max, offsets[t] - 1, -1):
            g = ids[k]
            mx, my, a, b, c, o = params[g, MX], params[g, MY], params[g, CA], params[g, CB], params[g,
                                                                                                    CC], params[g, OP]
            cr, cg, cb, z = params[g, CR], params[g, CG], params[g, CBL], params[g, DZ]
            level = params[g, LEVEL] + SPAN_MARGIN
            g_mx = g_my = g_a = g_b = g_c = g_o = g_r = g_g = g_bl = g_z = 0.0
            for y in range(y0, y1 + 1):
                dy = y - my
                j0, j1 = _span(mx, a, b, c, level, dy, x0, x1)
                for x in range(j0, j1 + 1):
                    p = (y - y0) * w + (x - x0)
                    if k > lst[p]:
                        continue
                    dx = x - mx
                    sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
                    raw = o * math.exp(-sigma)
                    if sigma < 0.0 or raw < alpha_min:
                        continue
                    alpha = min(alpha_max, raw)
                    t_before = T[p] / (1.0 - alpha)
                    weight = alpha * t_before
                    gain = gpix[p, 0] * cr + gpix[p, 1] * cg + gpix[p, 2] * cb + gpix[p, 3] * z
                    g_alpha = t_before * gain - rest[p] / (1.0 - alpha)
                    rest[p] += weight * gain
                    T[p] = t_before
                    g_r += weight * gpix[p, 0]
                    g_g += weight * gpix[p, 1]
                    g_bl += weight * gpix[p, 2]
                    g_z += weight * gpix[p, 3]
                    if raw < alpha_max:
                        g_o += raw / o * g_alpha
                        g_sigma = -raw * g_alpha
                        g_a += g_sigma * 0.5 * dx * dx
                        g_b += g_sigma * dx * dy
                        g_c += g_sigma * 0.5 * dy * dy
                        g_mx -= g_sigma * (a * dx + b * dy)
                        g_my -= g_sigma * (b * dx + c * dy)
            row = pair_grads[k]
            row[0], row[1], row[2], row[3], row[4] = g_mx, g_my, g_a, g_b, g_c
            row[5], row[6], row[7], row[8], row[9] = g_o, g_r, g_g, g_bl, g_z


@njit(cache=True)
def _sum_pairs(ids, pair_grads, n):
    grads = np.zeros((n, N_GRADS), np.float64)
    for k in range(ids.shape[0]):
        g = ids[k]
        for j in range(N_GRADS):
            grads[g, j] += pair_grads[k, j]
    return grads


def pack(projected: Projected, colors: torch.Tensor, settings: SplatSettings) -> tuple[np.ndarray, np.ndarray]:
    """Visible Gaussians in depth order -> (their indices (M,), packed float32 rows (M, 11))."""
    visible = np.flatnonzero(projected.visible.numpy())
    depths = projected.depths.detach().numpy()
    order = visible[np.argsort(depths[visible], kind="stable")]
    params = np.empty((len(order), N_PARAMS), np.float32)
    params[:, MX:MY + 1] = projected.means2d.detach().numpy()[order]
    params[:, CA:CC + 1] = projected.conics.detach().numpy()[order]
    params[:, OP] = projected.opacities.detach().numpy()[order]
    params[:, CR:CBL + 1] = colors.detach().numpy()[order]
    params[:, DZ] = depths[order]
    params[:, LEVEL] = np.log(params[:, OP] / np.float32(settings.alpha_min))
    return order, params


class _Composite(torch.autograd.Function):
    """(means2d, conics, opacities, colors, depths) -> (colour sum, depth sum, final T), numba kernels."""

    @staticmethod
    def forward(ctx, means2d, conics, opacities, colors, depths, projected, width, height, settings):
        order, params = pack(projected, colors, settings)
        tile = settings.tile_size
        offsets, ids = _bin(params, width, height, tile)
        color = np.zeros((height, width, 3), np.float32)
        depth = np.zeros((height, width), np.float32)
        trans = np.ones((height, width), np.float32)
        last = np.full((height, width), -1, np.int32)
        _forward(params, offsets, ids, width, height, tile, np.float32(settings.alpha_min),
                 np.float32(settings.alpha_max), np.float32(settings.transmittance_min), color, depth, trans, last)
        ctx.state = (order, params, offsets, ids, trans, last, width, height, settings, means2d.shape[0])
        dtype = means2d.dtype
        return tuple(torch.from_numpy(a).to(dtype) for a in (color, depth, trans))

    @staticmethod
    def backward(ctx, g_color, g_depth, g_trans):
        order, params, offsets, ids, trans, last, width, height, settings, n = ctx.state
        grads_in = [np.ascontiguousarray(g.detach().to(torch.float32).numpy()) for g in (g_color, g_depth, g_trans)]
        pair_grads = np.zeros((ids.shape[0], N_GRADS), np.float32)
        _backward(params, offsets, ids, width, height, settings.tile_size, np.float32(settings.alpha_min),
                  np.float32(settings.alpha_max), *grads_in, trans, last, pair_grads)
        per_row = torch.from_numpy(_sum_pairs(ids, pair_grads, params.shape[0])).to(g_color.dtype)
        full = torch.zeros((n, N_GRADS), dtype=g_color.dtype)
        full[torch.from_numpy(order).long()] = per_row
        return (full[:, 0:2], full[:, 2:5], full[:, 5], full[:, 6:9], full[:, 9], None, None, None, None)


def composite_cpu(projected: Projected, colors: torch.Tensor, width: int, height: int,
                  settings: SplatSettings) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Drop-in for `reference.composite_tiled`: colour sum (H,W,3), depth sum (H,W), final T (H,W)."""
    if projected.means2d.device.type != "cpu":
        raise ValueError("backend 'cpu' takes CPU tensors; move the Gaussians to the CPU or use backend='gsplat'")
    return _Composite.apply(projected.means2d, projected.conics, projected.opacities, colors, projected.depths,
                            projected, width, height, settings)
