"""Rotations as axis-angle vectors and matrices, in numpy and (differentiable) torch."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

_SMALL_ANGLE_SQ = 1e-6


def rodrigues(rvecs: np.ndarray) -> np.ndarray:
    """Axis-angle vectors (N,3) -> rotations (N,3,3)."""
    rvecs = np.asarray(rvecs, dtype=np.float64).reshape(-1, 3)
    theta = np.linalg.norm(rvecs, axis=1)
    small = theta < 1e-12
    axis = rvecs / np.where(small, 1.0, theta)[:, None]
    x, y, z = axis.T
    zero = np.zeros_like(x)
    skew = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=1).reshape(-1, 3, 3)
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    R = np.eye(3) + s * skew + (1.0 - c) * skew @ skew
    # Near zero the first-order form keeps the map smooth for finite differences.
    R[small] = np.eye(3) + np.stack([zero, -rvecs[:, 2], rvecs[:, 1], rvecs[:, 2], zero, -rvecs[:, 0],
                                     -rvecs[:, 1], rvecs[:, 0], zero], axis=1).reshape(-1, 3, 3)[small]
    return R


def rotation_to_rvec(R: np.ndarray) -> np.ndarray:
    """Rotation (3,3) -> axis-angle (3,)."""
    R = np.asarray(R, dtype=np.float64)
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    if theta < 1e-9:
        return np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    if np.pi - theta < 1e-6:
        # Near 180 deg the antisymmetric part vanishes: take the axis from the symmetric part.
        axis = np.sqrt(np.clip((np.diag(R) + 1.0) / 2.0, 0.0, None))
        k = int(np.argmax(axis))
        signs = np.sign(R[k] + R[:, k])
        signs[k] = 1.0
        return theta * axis * np.where(signs == 0, 1.0, signs)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return theta * w / (2.0 * np.sin(theta))


def skew(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) cross-product matrices [v]_x."""
    import torch
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    rows = (
        torch.stack((zero, -z, y), dim=-1),
        torch.stack((z, zero, -x), dim=-1),
        torch.stack((-y, x, zero), dim=-1),
    )
    return torch.stack(rows, dim=-2)


def rodrigues_torch(axis_angle: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle -> (..., 3, 3) rotation matrices.

    R = I + a(t) K + b(t) K^2 with K = [r]_x unnormalised, a = sin t / t, b = (1 - cos t) / t^2;
    near t = 0 both come from their Taylor series, which keeps the gradient exact at zero pose.
    The twin of :func:`rodrigues` (differentiable, batched).
    """
    import torch

    theta_sq = (axis_angle * axis_angle).sum(-1, keepdim=True)[..., None]
    small = theta_sq < _SMALL_ANGLE_SQ
    safe_sq = torch.where(small, torch.ones_like(theta_sq), theta_sq)
    theta = safe_sq.sqrt()
    a = torch.where(small, 1.0 - theta_sq / 6.0 + theta_sq * theta_sq / 120.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta_sq / 24.0 + theta_sq * theta_sq / 720.0, (1.0 - torch.cos(theta)) / safe_sq)
    k = skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye + a * k + b * (k @ k)
