"""GaussianAvatars' binding frame of a mesh triangle, in numpy (viewer, exports) and torch (training).

For triangle (v0, v1, v2): a0 = n(v1 - v0), a1 = n(a0 x (v2 - v0)), a2 = -n(a1 x a0), R = [a0 a1 a2]
(columns), k = (|v1 - v0| + |a2 . (v2 - v0)|) / 2 (the triangle's size) and T = the centroid. A Gaussian
bound to the face with local mean mu, log-scale s and rotation q sits in the world at mu' = k R mu + T,
with scale k exp(s) and rotation R q.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

EPS = 1e-12


def face_frames(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(V, 3) vertices, (F, 3) faces -> (F, 3, 3) rotations [a0 a1 a2], (F,) scales k, (F, 3) centroids."""
    v0, v1, v2 = (vertices[faces[:, i]] for i in range(3))
    unit = lambda x: x / np.linalg.norm(x, axis=-1, keepdims=True).clip(EPS)  # noqa: E731
    a0 = unit(v1 - v0)
    a1 = unit(np.cross(a0, v2 - v0))
    a2 = -unit(np.cross(a1, a0))
    k = (np.linalg.norm(v1 - v0, axis=-1) + np.abs(np.sum(a2 * (v2 - v0), axis=-1))) / 2
    return np.stack([a0, a1, a2], axis=-1), k, (v0 + v1 + v2) / 3


def face_frames_torch(vertices: torch.Tensor, faces: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """`face_frames` for (..., V, 3) vertices (batched, differentiable): (..., F, 3, 3), (..., F), (..., F, 3)."""
    import torch

    v0, v1, v2 = (vertices[..., faces[:, i], :] for i in range(3))
    unit = lambda x: x / torch.linalg.norm(x, dim=-1, keepdim=True).clamp_min(EPS)  # noqa: E731
    a0 = unit(v1 - v0)
    a1 = unit(torch.linalg.cross(a0, v2 - v0))
    a2 = -unit(torch.linalg.cross(a1, a0))
    k = (torch.linalg.norm(v1 - v0, dim=-1) + (a2 * (v2 - v0)).sum(-1).abs()) / 2
    return torch.stack([a0, a1, a2], dim=-1), k, (v0 + v1 + v2) / 3
