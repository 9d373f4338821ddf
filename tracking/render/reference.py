"""Slow, obviously-right rasterizer that the fast one in rasterize.py is tested against.

It tests every pixel of every face's bounding box with the edge-function inequalities written out
directly (no row-span algebra, no packed z-buffer key) and keeps the nearest face in a plain
per-face loop. Same conventions, fill rule and dropping rules as :func:`rasterize`.
"""

from __future__ import annotations

import torch

from tracking.render.rasterize import (
    Fragments,
    barycentrics,
    check_intrinsics,
    to_raster,
)
from tracking.render.snapping import GUARD_BAND_PX, SUBPIXEL


def _owns(dx: int, dy: int) -> bool:
    """Top-left rule for an edge of a triangle whose snapped signed area is positive."""
    return dy < 0 or (dy == 0 and dx > 0)


def rasterize_reference(
    verts_cam: torch.Tensor,
    faces: torch.Tensor,
    K: torch.Tensor,
    height: int,
    width: int,
    near: float = 0.01,
    *,
    cull_backfaces: bool = False,
    pixel_center: float = 0.5,
) -> Fragments:
    """Same contract as tracking.render.rasterize.rasterize; O(F * bbox) Python loop."""
    check_intrinsics("rasterize_reference", K)
    verts = verts_cam.detach().to(torch.float64)
    xy = to_raster(verts, K.detach().to(torch.float64), pixel_center)
    best_inv = torch.zeros(height, width, dtype=torch.float64)
    face_id = torch.full((height, width), -1, dtype=torch.int64)
    for f, tri in enumerate(faces.tolist()):
        p = verts[tri]
        if bool((p[:, 2] <= near).any()) or bool((xy[tri].abs() >= GUARD_BAND_PX).any()):
            continue
        if cull_backfaces and float(torch.dot(torch.linalg.cross(p[1] - p[0], p[2] - p[0]), p[0])) >= 0:
            continue
        pts = [(round(float(x) * SUBPIXEL), round(float(y) * SUBPIXEL)) for x, y in xy[tri].tolist()]
        w = [1.0 / float(z) for z in p[:, 2]]
        (x0, y0), (x1, y1), (x2, y2) = pts
        area2 = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
        if area2 == 0:
            continue
        if area2 < 0:
            pts, w, area2 = [pts[0], pts[2], pts[1]], [w[0], w[2], w[1]], -area2
        xs, ys = [q[0] for q in pts], [q[1] for q in pts]
        c0 = max(0, -((SUBPIXEL // 2 - min(xs)) // SUBPIXEL))
        c1 = min(width - 1, (max(xs) - SUBPIXEL // 2) // SUBPIXEL)
        r0 = max(0, -((SUBPIXEL // 2 - min(ys)) // SUBPIXEL))
        r1 = min(height - 1, (max(ys) - SUBPIXEL // 2) // SUBPIXEL)
        if c0 > c1 or r0 > r1:
            continue
        rows, cols = torch.meshgrid(torch.arange(r0, r1 + 1), torch.arange(c0, c1 + 1), indexing="ij")
        cx, cy = cols * SUBPIXEL + SUBPIXEL // 2, rows * SUBPIXEL + SUBPIXEL // 2
        inside = torch.ones_like(cx, dtype=torch.bool)
        edge_values = []
        for i in range(3):
            (ax, ay), (bx, by) = pts[i], pts[(i + 1) % 3]
            e = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
            edge_values.append(e)
            inside &= (e > 0) | ((e == 0) & _owns(bx - ax, by - ay))
        # edge i is opposite vertex i+2, so its value over area2 is that vertex's screen weight
        inv = (edge_values[1] * w[0] + edge_values[2] * w[1] + edge_values[0] * w[2]).to(
            torch.float64
        ) / area2
        region = (slice(r0, r1 + 1), slice(c0, c1 + 1))
        nearer = inside & (inv > best_inv[region])
        best_inv[region] = torch.where(nearer, inv, best_inv[region])
        face_id[region] = torch.where(nearer, f, face_id[region])
    flat = face_id.reshape(-1)
    pixel = (flat >= 0).nonzero().squeeze(1)
    face = flat[pixel]
    bary, depth = barycentrics(verts_cam, faces, K, pixel, face, width, pixel_center)
    return Fragments(height, width, pixel, face, bary, depth)
