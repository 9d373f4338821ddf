"""The pinhole camera the splat renderer takes: OpenCV K, world_2_cam, image size, no distortion."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from gsdata.geometry.camera import CalibratedCamera


@dataclass(frozen=True, eq=False)
class SplatCamera:
    """An undistorted OpenCV pinhole camera (integer pixel coordinates are pixel centres)."""

    K: torch.Tensor
    """(3,3) intrinsics, pixels, zero skew."""
    world_2_cam: torch.Tensor
    """(4,4) OpenCV world_2_cam (x right, y down, z forward), metres."""
    width: int
    """Image width, pixels (>= 1)."""
    height: int
    """Image height, pixels (>= 1)."""

    def __post_init__(self) -> None:
        if tuple(self.K.shape) != (3, 3) or tuple(self.world_2_cam.shape) != (4, 4):
            raise ValueError(f"SplatCamera: K must be (3,3) and world_2_cam (4,4), "
                             f"got {tuple(self.K.shape)}, {tuple(self.world_2_cam.shape)}")
        if self.width < 1 or self.height < 1:
            raise ValueError(f"SplatCamera: image size must be positive, got {self.width}x{self.height}")
        if abs(float(self.K[0, 1])) > 1e-9 or float(self.K[0, 0]) <= 0 or float(self.K[1, 1]) <= 0:
            raise ValueError(f"SplatCamera: K must have positive focal lengths and no skew, got {self.K.tolist()}")

    @classmethod
    def from_calibrated(cls, camera: CalibratedCamera, name: str = "camera") -> SplatCamera:
        """Our calibration's camera; refuses one with lens distortion (undistort the images first)."""
        if np.any(np.abs(camera.dist) > 0.0):
            raise ValueError(f"{name}: the splat renderer takes undistorted pinhole cameras, but this one has "
                             f"distortion {camera.dist.tolist()}; render the undistorted export's cameras")
        return cls(K=torch.as_tensor(camera.K, dtype=torch.float64),
                   world_2_cam=torch.as_tensor(camera.world_2_cam.matrix, dtype=torch.float64),
                   width=int(camera.width), height=int(camera.height))

    def to(self, dtype: torch.dtype, device: torch.device | str = "cpu") -> SplatCamera:
        return SplatCamera(K=self.K.to(device=device, dtype=dtype),
                           world_2_cam=self.world_2_cam.to(device=device, dtype=dtype),
                           width=self.width, height=self.height)

    @property
    def centre(self) -> torch.Tensor:
        """(3,) camera centre in world coordinates."""
        R, t = self.world_2_cam[:3, :3], self.world_2_cam[:3, 3]
        return -R.T @ t
