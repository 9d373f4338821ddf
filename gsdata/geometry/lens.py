"""OpenCV's lens model (cv2.projectPoints' distortion), in numpy and, differentiable, in torch."""

from __future__ import annotations

from enum import Enum
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

COEFFICIENT_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
_CV_FIX = {name: f"CALIB_FIX_{name.upper()}" for name in ("k1", "k2", "k3", "k4", "k5", "k6")}
"""Radial coefficient -> the name of OpenCV's flag that holds it (OpenCV is imported on use)."""


class DistortionModel(Enum):
    """Lens models, named as schemas/cameras.v1.json names them.

    Internally a camera always carries OpenCV's coefficient vector (k1, k2, p1, p2, k3[, k4, k5, k6]);
    the model says which entries are free and which are written to cameras.json.
    """

    NONE = "none"
    """Pinhole: no coefficients."""
    RADIAL3 = "radial3"
    """k1, k2, k3; no tangential terms. Written as [k1, k2, k3]."""
    OPENCV5 = "opencv5"
    """k1, k2, p1, p2, k3 (OpenCV's default). Written as all five."""
    OPENCV8 = "opencv8"
    """OpenCV's rational model k1, k2, p1, p2, k3, k4, k5, k6. Written as all eight."""

    @property
    def n_coeffs(self) -> int:
        """Length of the internal OpenCV coefficient vector."""
        return 8 if self is DistortionModel.OPENCV8 else 5

    def free(self, fixed: tuple[str, ...]) -> tuple[int, ...]:
        """Indices of the internal coefficient vector that calibration estimates (``fixed`` names held at 0)."""
        return tuple(i for i in self.written() if COEFFICIENT_NAMES[i] not in fixed)

    def written(self) -> tuple[int, ...]:
        """Indices of the internal vector that cameras.json stores for this model, in order."""
        return {DistortionModel.NONE: (), DistortionModel.RADIAL3: (0, 1, 4),
                DistortionModel.OPENCV5: (0, 1, 2, 3, 4), DistortionModel.OPENCV8: tuple(range(8))}[self]

    def cv_flags(self, fixed: tuple[str, ...]) -> int:
        """cv2.calibrateCamera flags that free exactly :meth:`free`."""
        import cv2

        free = {COEFFICIENT_NAMES[i] for i in self.free(fixed)}
        flags = cv2.CALIB_RATIONAL_MODEL if self is DistortionModel.OPENCV8 else 0
        if not {"p1", "p2"} & free:
            flags |= cv2.CALIB_ZERO_TANGENT_DIST
        for name, flag_name in _CV_FIX.items():
            flag = getattr(cv2, flag_name)
            if name not in free:
                flags |= flag
        return flags


def distort(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Normalised pinhole coordinates (N,2) -> distorted normalised coordinates (N,2).

    ``dist`` is OpenCV's (k1, k2, p1, p2, k3[, k4, k5, k6]) for every point (5,) / (8,), or per point (N,5) / (N,8).
    """
    d = np.asarray(dist, dtype=np.float64)
    d = np.broadcast_to(d, (len(xy), d.shape[-1]))
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (d[:, 0] + r2 * (d[:, 1] + r2 * d[:, 4]))
    if d.shape[1] == 8:
        radial = radial / (1.0 + r2 * (d[:, 5] + r2 * (d[:, 6] + r2 * d[:, 7])))
    p1, p2 = d[:, 2], d[:, 3]
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=1)


def project_camera_points(points_cam: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Camera-space points (N,3) -> distorted pixels (N,2), OpenCV convention (cv2.projectPoints' model).

    ``K`` is (3,3) or per point (N,3,3); ``dist`` as in :func:`distort`.
    """
    xy = points_cam[:, :2] / points_cam[:, 2:3]
    xd = distort(xy, dist)
    K = np.broadcast_to(np.asarray(K, dtype=np.float64), (len(xy), 3, 3))
    u = K[:, 0, 0] * xd[:, 0] + K[:, 0, 1] * xd[:, 1] + K[:, 0, 2]
    v = K[:, 1, 1] * xd[:, 1] + K[:, 1, 2]
    return np.stack([u, v], axis=1)


def distort_torch(xn: torch.Tensor, dist: torch.Tensor) -> torch.Tensor:
    """:func:`distort` in torch (differentiable), for one camera. xn: (..., 2); dist: (5,) or (8,) -> (..., 2)."""
    import torch

    x, y = xn[..., 0], xn[..., 1]
    r2 = x * x + y * y
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    if dist.shape[0] == 8:
        radial = radial / (1 + r2 * (dist[5] + r2 * (dist[6] + r2 * dist[7])))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return torch.stack((xd, yd), dim=-1)
