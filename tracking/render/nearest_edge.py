"""The soft silhouette's nearest-edge search compiled with numba.

It is differentiable.py's `_nearest_edges` (the pixels near each silhouette edge, their nearest point on
it, the two passes for uncovered and covered pixels) as loops over edges, crop rows and columns instead
of tensors of every candidate (pixel, edge) pair: the same candidate runs, the same float64 arithmetic,
the same float32 squared distance and the same tie rule (the smaller edge index wins), so both give the
same edge per pixel. The tensor code stays as the reference (tests compare the two). Nothing here needs
gradients: the distance that carries them is measured afterwards, to the edge found here.
"""

from __future__ import annotations

import math

import numpy as np

from tracking.render import jit


def available() -> bool:
    """Whether the compiled search can run here (numba importable)."""
    return jit.available()


def _search(a: np.ndarray, b: np.ndarray, normal: np.ndarray, mask: np.ndarray, row0: int, col0: int, rows: int,
            cols: int, covered: np.ndarray, reach: float, tiny: float, open_side: float, bounding: np.ndarray,
            inside_pass: bool, best_d2: np.ndarray, best_edge: np.ndarray) -> None:
    """One pass: for every crop pixel the nearest accepted edge into best_d2 / best_edge (-1: none).
    The uncovered pass accepts uncovered pixels; the inside pass covered pixels whose edge is `bounding`
    and has an uncovered pixel just past its nearest point on the open side."""
    height, width = mask.shape
    for e in range(a.shape[0]):
        if inside_pass and not bounding[e]:
            continue
        ax, ay = a[e, 0] - col0, a[e, 1] - row0  # crop-relative, for the candidate runs only
        bx, by = b[e, 0] - col0, b[e, 1] - row0
        r0 = max(np.int64(math.ceil(min(ay, by) - reach - 0.5)), 0)
        r1 = min(np.int64(math.floor(max(ay, by) + reach - 0.5)), rows - 1)
        dx, dy = bx - ax, by - ay
        flat = abs(dy) < 1e-9
        safe_dy = 1.0 if flat else dy
        ex, ey = b[e, 0] - a[e, 0], b[e, 1] - a[e, 1]
        length2 = max(ex * ex + ey * ey, tiny)
        for row in range(r0, r1 + 1):
            centre = row + 0.5
            t0 = 0.0 if flat else (centre - reach - ay) / safe_dy
            t1 = 1.0 if flat else (centre + reach - ay) / safe_dy
            t_lo = min(max(min(t0, t1), 0.0), 1.0)
            t_hi = min(max(max(t0, t1), 0.0), 1.0)
            x_lo, x_hi = ax + t_lo * dx, ax + t_hi * dx
            c0 = max(np.int64(math.ceil(min(x_lo, x_hi) - reach - 0.5)), 0)
            c1 = min(np.int64(math.floor(max(x_lo, x_hi) + reach - 0.5)), cols - 1)
            py = np.float64(row + row0) + 0.5
            for col in range(c0, c1 + 1):
                p = row * cols + col
                if covered[p] != inside_pass:
                    continue
                px = np.float64(col + col0) + 0.5
                t = min(max(((px - a[e, 0]) * ex + (py - a[e, 1]) * ey) / length2, 0.0), 1.0)
                fx, fy = a[e, 0] + t * ex, a[e, 1] + t * ey
                if inside_pass:
                    qx, qy = math.floor(fx + open_side * normal[e, 0]), math.floor(fy + open_side * normal[e, 1])
                    if 0 <= qx < width and 0 <= qy < height and mask[np.int64(qy), np.int64(qx)]:
                        continue
                ox, oy = px - fx, py - fy
                d2 = np.float32(ox * ox + oy * oy)
                if best_edge[p] < 0 or d2 < best_d2[p] or (d2 == best_d2[p] and e < best_edge[p]):
                    best_d2[p] = d2
                    best_edge[p] = e


def _nearest_edges(a: np.ndarray, b: np.ndarray, normal: np.ndarray, mask: np.ndarray, row0: int, col0: int,
                   rows: int, cols: int, covered: np.ndarray, reach: float, tiny: float, open_side: float
                   ) -> np.ndarray:
    """a, b, normal: (S, 2) float64 edge endpoints and open normals (raster coordinates); mask: (H, W) bool;
    the crop's origin, size and (rows * cols,) coverage; reach, and differentiable.py's floor of an edge's
    squared length and OPEN_SIDE_PX. Returns (rows * cols,) int64 edge per crop pixel."""
    n = rows * cols
    outside_d2 = np.zeros(n, np.float32)
    outside = np.full(n, -1, np.int64)
    none = np.zeros(a.shape[0], np.bool_)
    _search(a, b, normal, mask, row0, col0, rows, cols, covered, reach, tiny, open_side, none, False,
            outside_d2, outside)
    bounding = np.zeros(a.shape[0], np.bool_)
    for p in range(n):
        if outside[p] >= 0:
            bounding[outside[p]] = True
    inside_d2 = np.zeros(n, np.float32)
    inside = np.full(n, -1, np.int64)
    _search(a, b, normal, mask, row0, col0, rows, cols, covered, reach, tiny, open_side, bounding, True,
            inside_d2, inside)
    for p in range(n):
        if covered[p]:
            outside[p] = inside[p]
    return outside


if jit.numba is not None:
    _search = jit.numba.njit(cache=True, nogil=True)(_search)
    _compiled = jit.numba.njit(cache=True, nogil=True)(_nearest_edges)
else:  # pragma: no cover
    _compiled = None


def nearest_edges(a: np.ndarray, b: np.ndarray, normal: np.ndarray, mask: np.ndarray, row0: int, col0: int,
                  rows: int, cols: int, covered: np.ndarray, reach: float, tiny: float, open_side: float
                  ) -> np.ndarray:
    """The compiled search; arguments as in :func:`_nearest_edges`."""
    if _compiled is None:
        raise RuntimeError("tracking.render.nearest_edge needs numba")
    f64 = np.float64
    return _compiled(np.ascontiguousarray(a, f64), np.ascontiguousarray(b, f64), np.ascontiguousarray(normal, f64),
                     np.ascontiguousarray(mask, np.bool_), int(row0), int(col0), int(rows), int(cols),
                     np.ascontiguousarray(covered, np.bool_), float(reach), float(tiny), float(open_side))
