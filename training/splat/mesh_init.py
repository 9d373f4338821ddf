"""Gaussians initialised on a triangle mesh, bound to its faces (as GaussianAvatars starts an avatar)."""

from __future__ import annotations

import numpy as np
import torch

from gsdata.geometry.pose import quaternion_from_rotation
from training.splat.gaussians import Gaussians


def gaussians_on_mesh(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0,
                      opacity: float = 0.8, thickness: float = 0.1) -> Gaussians:
    """`count` flat Gaussians at random points of the surface (area-weighted), lying in their face.

    vertices (V,3) metres, faces (F,3) int. Each Gaussian's two in-plane standard deviations are about
    the spacing of `count` points on the surface, its normal one `thickness` times that; its colour is
    random; ``binding`` holds its face index. Returns float32 Gaussians in the mesh's frame.
    """
    if count < 1 or len(faces) == 0:
        raise ValueError(f"gaussians_on_mesh: need count >= 1 and a non-empty mesh, got {count}, {len(faces)} faces")
    rng = np.random.default_rng(seed)
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    if not np.all(np.isfinite(area)) or area.sum() <= 0:
        raise ValueError("gaussians_on_mesh: the mesh has no area")
    face = rng.choice(len(faces), size=count, p=area / area.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[face]
    means = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    spacing = np.sqrt(area.sum() / count)
    quats = np.stack([quaternion_from_rotation(_face_frame(t[i])) for i in range(count)])
    log_scales = np.log(spacing * np.array([1.0, 1.0, thickness])) + rng.normal(scale=0.2, size=(count, 3))
    as_t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    return Gaussians(means=as_t(means), log_scales=as_t(log_scales), quats=as_t(quats),
                     opacity_logits=as_t(np.full(count, np.log(opacity / (1 - opacity)))),
                     rgb=as_t(rng.random((count, 3))), binding=torch.as_tensor(face, dtype=torch.int32))


def _face_frame(tri: np.ndarray) -> np.ndarray:
    """(3,3) triangle -> rotation whose columns are an edge, the in-plane normal to it, the face normal."""
    e0 = tri[1] - tri[0]
    n = np.cross(e0, tri[2] - tri[0])
    e0, n = e0 / np.linalg.norm(e0), n / np.linalg.norm(n)
    return np.stack([e0, np.cross(n, e0), n], axis=1)
