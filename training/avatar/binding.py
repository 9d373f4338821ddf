"""GaussianAvatars' binding: Gaussians stored in the local frame of their parent FLAME triangle.

Per triangle (v0, v1, v2): a0 = n(v1 - v0), a1 = n(a0 x (v2 - v0)), a2 = -n(a1 x a0), R = [a0 a1 a2]
(columns), k = (|v1 - v0| + |a2 . (v2 - v0)|) / 2, T = the centroid. A Gaussian with local mean mu, log-scale
s and rotation q is drawn at mu' = k R mu + T with scale k exp(s) and rotation q_face * q.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from gsdata.geometry.binding import face_frames_torch


@dataclass(frozen=True, eq=False)
class FaceFrames:
    """The local frame of every triangle of a posed mesh."""

    rotation: torch.Tensor
    """(F,3,3) R = [a0 a1 a2]."""
    scale: torch.Tensor
    """(F,) k, metres."""
    centre: torch.Tensor
    """(F,3) T, metres."""


def face_frames(vertices: torch.Tensor, faces: torch.Tensor) -> FaceFrames:
    """vertices (V,3), faces (F,3) long -> each face's frame (gsdata.geometry.binding's maths)."""
    rotation, scale, centre = face_frames_torch(vertices, faces)
    return FaceFrames(rotation=rotation, scale=scale, centre=centre)


def quaternion_from_matrix(R: torch.Tensor) -> torch.Tensor:
    """(...,3,3) rotation matrices -> (...,4) unit quaternions (w, x, y, z), w >= 0 (Shepperd's method)."""
    m = R.reshape(-1, 3, 3)
    trace = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    candidates = torch.stack([
        torch.stack([1 + trace, m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], -1),
        torch.stack([m[:, 2, 1] - m[:, 1, 2], 1 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2], m[:, 0, 1] + m[:, 1, 0],
                     m[:, 0, 2] + m[:, 2, 0]], -1),
        torch.stack([m[:, 0, 2] - m[:, 2, 0], m[:, 0, 1] + m[:, 1, 0], 1 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2],
                     m[:, 1, 2] + m[:, 2, 1]], -1),
        torch.stack([m[:, 1, 0] - m[:, 0, 1], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1],
                     1 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2]], -1),
    ], dim=1)
    # The candidate with the largest leading term is the numerically safe one.
    diag = torch.stack([trace, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], -1)
    best = candidates[torch.arange(len(m)), diag.argmax(-1)]
    q = F.normalize(best, dim=-1)
    q = torch.where(q[:, :1] < 0, -q, q)
    return q.reshape(R.shape[:-2] + (4,))


def quaternion_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b of (...,4) quaternions (w, x, y, z)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def to_world(frames: FaceFrames, binding: torch.Tensor, means: torch.Tensor, log_scales: torch.Tensor,
             quats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Local (N,3) means, (N,3) log-scales, (N,4) quats bound to faces ``binding`` (N,) -> world ones."""
    R, k, T = frames.rotation[binding], frames.scale[binding], frames.centre[binding]
    world_means = k[:, None] * (R @ means[..., None]).squeeze(-1) + T
    world_log_scales = log_scales + torch.log(k)[:, None]
    world_quats = quaternion_multiply(quaternion_from_matrix(R), F.normalize(quats, dim=-1))
    return world_means, world_log_scales, world_quats
