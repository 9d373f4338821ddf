"""A calibrated camera and the projection model calibration fits (OpenCV's, in plain numpy)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gsdata.geometry.lens import DistortionModel, project_camera_points
from gsdata.geometry.pose import Convention, Direction, Pose


@dataclass(frozen=True, eq=False)
class CalibratedCamera:
    """One camera as calibration estimates it: image size, K (3,3), OpenCV distortion, world_2_cam pose."""

    width: int
    height: int
    K: np.ndarray
    """(3,3) intrinsics, OpenCV pixel convention (integer coordinates are pixel centres)."""
    dist: np.ndarray
    """OpenCV coefficients (5,) (k1, k2, p1, p2, k3) or (8,) for the rational model."""
    world_2_cam: Pose
    """OpenCV world_2_cam, metres."""
    model: DistortionModel = DistortionModel.OPENCV5
    """The lens model the coefficients belong to (what exports write)."""

    def __post_init__(self) -> None:
        K = np.array(self.K, dtype=np.float64)
        dist = np.array(self.dist, dtype=np.float64).reshape(-1)
        if K.shape != (3, 3) or dist.shape not in ((5,), (8,)):
            raise ValueError(f"CalibratedCamera: K must be (3,3) and dist (5,) or (8,), got {K.shape}, {dist.shape}")
        pose = self.world_2_cam.to(Convention.OPENCV).as_world_2_cam()
        for array in (K, dist):
            array.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "world_2_cam", pose)

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in world coordinates (3,), metres."""
        return self.world_2_cam.centre

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """World points (N,3) -> distorted pixels (N,2)."""
        return project_camera_points(self.world_2_cam.apply(points_world), self.K, self.dist)

    def written_coeffs(self) -> list[float]:
        """The coefficients cameras.json stores for this camera's model."""
        return [float(self.dist[i]) for i in self.model.written()]


def opencv_pose(matrix: np.ndarray) -> Pose:
    """A world_2_cam (4,4) in OpenCV convention as a Pose."""
    return Pose(matrix, Convention.OPENCV, Direction.WORLD_2_CAM)


def pyramid_intrinsics(K: np.ndarray, downscale: int) -> np.ndarray:
    """K of an image shrunk by ``downscale`` with area averaging (ingest's pyramid): pixel i of the small image
    averages full-resolution pixels [d i, d i + d), so its centre sits at d i + (d - 1) / 2."""
    small = np.array(K, dtype=np.float64)
    small[:2, :2] /= downscale
    small[:2, 2] = (small[:2, 2] - (downscale - 1) / 2.0) / downscale
    return small
