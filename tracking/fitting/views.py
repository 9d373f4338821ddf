"""Calibrated views as the fitter uses them: torch projection with lens distortion for landmarks, and a
pinhole camera at an image pyramid level for rendering against undistorted images and mattes."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from capture.calibration.camera import CalibratedCamera


def pyramid_intrinsics(K: np.ndarray, downscale: int) -> np.ndarray:
    """K of an image shrunk by ``downscale`` with area averaging (ingest's pyramid): pixel i of the small image
    averages full-resolution pixels [d i, d i + d), so its centre sits at d i + (d - 1) / 2."""
    small = np.array(K, dtype=np.float64)
    small[:2, :2] /= downscale
    small[:2, 2] = (small[:2, 2] - (downscale - 1) / 2.0) / downscale
    return small


def distort(xn: torch.Tensor, dist: torch.Tensor) -> torch.Tensor:
    """OpenCV's lens model on normalised image points. xn: (..., 2); dist: (5,) or (8,) -> (..., 2)."""
    x, y = xn[..., 0], xn[..., 1]
    r2 = x * x + y * y
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    if dist.shape[0] == 8:
        radial = radial / (1 + r2 * (dist[5] + r2 * (dist[6] + r2 * dist[7])))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return torch.stack((xd, yd), dim=-1)


@dataclass(frozen=True, eq=False)
class FitView:
    """One calibrated camera at one pyramid level."""

    serial: str
    camera: CalibratedCamera
    downscale: int
    R: torch.Tensor
    """(3, 3) world_2_cam rotation (OpenCV)."""
    t: torch.Tensor
    """(3,) world_2_cam translation, metres."""
    K: torch.Tensor
    """(3, 3) full-resolution intrinsics (distorted image, landmarks' pixels)."""
    dist: torch.Tensor
    """(5,) or (8,) OpenCV distortion coefficients."""
    K_image: torch.Tensor
    """(3, 3) pinhole intrinsics of the undistorted pyramid image the renderer compares against."""
    height: int
    """Rows of the pyramid image."""
    width: int
    """Columns of the pyramid image."""

    def to_camera(self, points: torch.Tensor) -> torch.Tensor:
        """World points (..., 3) -> OpenCV camera space (..., 3)."""
        return points @ self.R.T + self.t

    def project(self, points: torch.Tensor) -> torch.Tensor:
        """World points (..., 3) -> full-resolution distorted pixels (..., 2), as the landmark detector saw."""
        cam = self.to_camera(points)
        xn = cam[..., :2] / cam[..., 2:3].clamp(min=1e-6)
        xd = distort(xn, self.dist)
        return xd * torch.stack((self.K[0, 0], self.K[1, 1])) + torch.stack((self.K[0, 2], self.K[1, 2]))

    def undistort_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """cv2.remap maps from the distorted pyramid image to the pinhole one (same K, no distortion)."""
        import cv2

        K = self.K_image.double().numpy()
        return cv2.initUndistortRectifyMap(K, self.camera.dist, None, K, (self.width, self.height), cv2.CV_32FC1)


def make_views(cameras: Sequence[tuple[str, CalibratedCamera]], downscale: int,
               dtype: torch.dtype = torch.float32) -> list[FitView]:
    """FitViews of (serial, camera) pairs at a pyramid level (the image size ingest wrote: floor division)."""
    views = []
    for serial, camera in cameras:
        w2c = camera.world_2_cam.matrix
        views.append(FitView(
            serial=serial, camera=camera, downscale=downscale,
            R=torch.tensor(w2c[:3, :3], dtype=dtype), t=torch.tensor(w2c[:3, 3], dtype=dtype),
            K=torch.tensor(camera.K, dtype=dtype), dist=torch.tensor(camera.dist, dtype=dtype),
            K_image=torch.tensor(pyramid_intrinsics(camera.K, downscale), dtype=dtype),
            height=camera.height // downscale, width=camera.width // downscale))
    return views
