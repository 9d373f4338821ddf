"""The rasterizer's visibility search compiled with numba: nearest face per covered pixel centre.

It is rasterize.py's integer coverage search and z-buffer (face setup, row spans, 1/z key), written as
loops over faces, rows and columns instead of tensors of every (face, row) and (pixel, face) pair: the
same fixed-point snapping (round half to even), top-left fill rule, clipping and dropping rules, the
same float32 1/z at each pixel centre, and the same tie rule (the smaller face index wins), so both
give identical pixels and faces. The torch code stays as the reference (tests compare the two); this
one is what renders use when numba is installed, several times faster on a CPU, since the tensor form
spends most of its time allocating the pair tensors.
"""

from __future__ import annotations

import numpy as np

from tracking.render import jit
from tracking.render.snapping import GUARD_BAND_PX, SUBPIXEL
from tracking.render.snapping import HALF_SUBPIXEL as HALF


def available() -> bool:
    """Whether the compiled search can run here (numba importable)."""
    return jit.available()


def _nearest_face(xy: np.ndarray, verts: np.ndarray, faces: np.ndarray, height: int, width: int, near: float,
                  cull_backfaces: bool) -> tuple[np.ndarray, np.ndarray]:
    """xy: (V, 2) float64 raster coordinates; verts: (V, 3) float64 camera-space vertices; faces: (F, 3)
    int64. Returns pixel (M,) int64 flat indices of covered pixels, ascending, and face (M,) int64."""
    n_pixels = height * width
    best_inv = np.zeros(n_pixels, np.float32)
    best_face = np.full(n_pixels, -1, np.int64)
    tiny = np.float32(np.finfo(np.float32).tiny)
    x = np.zeros(3, np.int64)
    y = np.zeros(3, np.int64)
    z = np.zeros(3, np.float64)
    a = np.zeros(3, np.int64)
    b = np.zeros(3, np.int64)
    c = np.zeros(3, np.int64)
    for f in range(faces.shape[0]):
        keep = True
        for i in range(3):
            v = faces[f, i]
            z[i] = verts[v, 2]
            if not (z[i] > near and abs(xy[v, 0]) < GUARD_BAND_PX and abs(xy[v, 1]) < GUARD_BAND_PX):
                keep = False
        if not keep:
            continue
        for i in range(3):
            v = faces[f, i]
            x[i] = np.int64(np.round(xy[v, 0] * SUBPIXEL))
            y[i] = np.int64(np.round(xy[v, 1] * SUBPIXEL))
        area2 = (x[1] - x[0]) * (y[2] - y[0]) - (y[1] - y[0]) * (x[2] - x[0])
        if area2 == 0:
            continue
        if cull_backfaces:
            v0, v1, v2 = faces[f, 0], faces[f, 1], faces[f, 2]
            ax, ay, az = verts[v1, 0] - verts[v0, 0], verts[v1, 1] - verts[v0, 1], verts[v1, 2] - verts[v0, 2]
            bx, by, bz = verts[v2, 0] - verts[v0, 0], verts[v2, 1] - verts[v0, 1], verts[v2, 2] - verts[v0, 2]
            nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
            if not (nx * verts[v0, 0] + ny * verts[v0, 1] + nz * verts[v0, 2] < 0):
                continue
        row0 = max(-((HALF - min(y[0], y[1], y[2])) // SUBPIXEL), 0)
        row1 = min(((max(y[0], y[1], y[2]) - HALF) // SUBPIXEL), height - 1)
        col0 = max(-((HALF - min(x[0], x[1], x[2])) // SUBPIXEL), 0)
        col1 = min(((max(x[0], x[1], x[2]) - HALF) // SUBPIXEL), width - 1)
        if row0 > row1 or col0 > col1:
            continue
        if area2 < 0:  # wind the face so its snapped area is positive
            x[1], x[2] = x[2], x[1]
            y[1], y[2] = y[2], y[1]
            z[1], z[2] = z[2], z[1]
        for i in range(3):
            j = (i + 1) % 3
            dx, dy = x[j] - x[i], y[j] - y[i]
            top_left = dy < 0 or (dy == 0 and dx > 0)
            a[i] = -SUBPIXEL * dy
            b[i] = SUBPIXEL * dx
            c[i] = dx * (HALF - y[i]) - dy * (HALF - x[i]) - (0 if top_left else 1)
        w0, w1, w2 = 1.0 / z[0], 1.0 / z[1], 1.0 / z[2]
        x0, y0 = x[0] / SUBPIXEL, y[0] / SUBPIXEL
        e1x, e1y = x[1] / SUBPIXEL - x0, y[1] / SUBPIXEL - y0
        e2x, e2y = x[2] / SUBPIXEL - x0, y[2] / SUBPIXEL - y0
        det = e1x * e2y - e1y * e2x
        dw1, dw2 = w1 - w0, w2 - w0
        gx = (dw1 * e2y - dw2 * e1y) / det
        gy = (dw2 * e1x - dw1 * e2x) / det
        step = np.float32(gx)
        for row in range(row0, row1 + 1):
            lo, hi = col0, col1
            for i in range(3):
                rest = b[i] * row + c[i]
                if a[i] > 0:  # a*col + rest >= 0  <=>  col >= ceil(-rest/a)
                    lo = max(lo, -(rest // a[i]))  # // floors, as in Python
                elif a[i] < 0:  # col <= floor(rest/-a)
                    hi = min(hi, rest // -a[i])
                elif rest < 0:
                    hi = lo - 1
            if hi < lo:
                continue
            start = np.float32(w0 + gx * (lo + 0.5 - x0) + gy * (row + 0.5 - y0))
            base = row * width
            for k in range(hi - lo + 1):
                inv = max(np.float32(step * np.float32(k)) + start, tiny)
                p = base + lo + k
                if inv > best_inv[p] or (inv == best_inv[p] and best_face[p] > f):
                    best_inv[p] = inv
                    best_face[p] = f
    pixel = np.flatnonzero(best_face >= 0)
    return pixel, best_face[pixel]


if jit.numba is not None:
    _compiled = jit.numba.njit(cache=True, nogil=True)(_nearest_face)
else:  # pragma: no cover
    _compiled = None


def nearest_face(xy: np.ndarray, verts: np.ndarray, faces: np.ndarray, height: int, width: int, near: float,
                 cull_backfaces: bool) -> tuple[np.ndarray, np.ndarray]:
    """The compiled search (see the module docstring); arguments as in :func:`_nearest_face`."""
    if _compiled is None:
        raise RuntimeError("tracking.render.zbuffer needs numba")
    return _compiled(np.ascontiguousarray(xy, np.float64), np.ascontiguousarray(verts, np.float64),
                     np.ascontiguousarray(faces, np.int64), int(height), int(width), float(near),
                     bool(cull_backfaces))
