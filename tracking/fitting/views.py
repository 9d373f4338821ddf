"""Calibrated views as the fitter uses them: torch projection with lens distortion for landmarks, and a
pinhole camera at an image pyramid level for rendering against undistorted images and mattes."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from gsdata.geometry.camera import CalibratedCamera, pyramid_intrinsics
from gsdata.geometry.lens import distort_torch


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
        xd = distort_torch(xn, self.dist)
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
