"""The synthetic rig's cameras: pinhole intrinsics, OpenCV distortion and world_2_cam poses.

Conventions
- World: metres, +y up, +z from the subject's face towards the cameras, +x the subject's left;
  the head centre is near the origin.
- Camera: OpenCV (x right, y down, z forward); ``world_2_cam`` maps world points to camera points.
- Image coordinates are OpenCV's: integer coordinates are pixel centres, pixel (row r, column c)
  is centred on (u, v) = (c, r). ``K`` is what cv2.calibrateCamera would estimate. A renderer whose
  pixel centres sit at +0.5 (tracking.render) must be called with ``pixel_center=0.0`` to use K as is.
- Distortion is OpenCV's 5-coefficient model (k1, k2, p1, p2, k3), applied to normalised
  coordinates, so the same coefficients serve any K (e.g. a supersampled copy of the camera).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

SERIAL_BASE = 222200000
AZIMUTH_SPAN_DEG = 90.0
ELEVATION_SPAN_DEG = 30.0
FOCAL_PER_WIDTH = 1.9
FOCAL_JITTER = 0.02
PRINCIPAL_JITTER = 0.01
AIM_JITTER_M = 0.01
MAX_K1 = 0.04
MAX_K2 = 0.02
MAX_TANGENTIAL = 5e-4
# Enough iterations that the inverse distortion converges far below 1e-3 px for |k1| < 0.05.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)


class CameraSpecError(ValueError):
    """A camera's parameters or a point array do not have the expected shape or values."""


@dataclass(frozen=True, eq=False)
class SimCamera:
    """One synthetic camera: image size, intrinsics K (3,3), distortion (5,), world_2_cam (4,4)."""

    serial: str
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    world_2_cam: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        for name, shape in (("K", (3, 3)), ("dist", (5,)), ("world_2_cam", (4, 4))):
            value = np.array(getattr(self, name), dtype=np.float64)
            if value.shape != shape or not np.all(np.isfinite(value)):
                raise CameraSpecError(f"camera {self.serial}: {name} must be finite with shape {shape}, "
                                      f"got {value.shape}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if self.width <= 0 or self.height <= 0:
            raise CameraSpecError(f"camera {self.serial}: size must be positive, "
                                  f"got {self.width}x{self.height}")

    @property
    def rotation(self) -> np.ndarray:
        """World-to-camera rotation (3,3)."""
        return self.world_2_cam[:3, :3]

    @property
    def translation(self) -> np.ndarray:
        """World-to-camera translation (3,)."""
        return self.world_2_cam[:3, 3]

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in world coordinates (3,)."""
        return -self.rotation.T @ self.translation

    def cam_from_world(self, points: np.ndarray) -> np.ndarray:
        """World points (N,3) -> camera-space points (N,3)."""
        pts = _points3(points, self.serial)
        return pts @ self.rotation.T + self.translation

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (N,3) -> distorted pixel coordinates (N,2), OpenCV convention.

        Points behind the camera project through the pinhole like any other (cv2 semantics);
        check ``cam_from_world(points)[:, 2] > 0`` where that matters.
        """
        pts = _points3(points, self.serial)
        if pts.shape[0] == 0:
            return np.zeros((0, 2))
        rvec, _ = cv2.Rodrigues(self.rotation)
        uv, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), rvec, self.translation.copy(), self.K, self.dist)
        return uv.reshape(-1, 2)

    def project_pinhole(self, points: np.ndarray) -> np.ndarray:
        """World points (N,3) -> undistorted pixel coordinates (N,2) with the same K."""
        cam = self.cam_from_world(points)
        uvw = cam @ self.K.T
        return uvw[:, :2] / uvw[:, 2:3]

    def undistort_pixels(self, uv: np.ndarray) -> np.ndarray:
        """Distorted pixel coordinates (N,2) -> undistorted pixel coordinates (N,2) with the same K."""
        pts = np.ascontiguousarray(np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2))
        if pts.shape[0] == 0:
            return np.zeros((0, 2))
        out = cv2.undistortPoints(pts, self.K, self.dist, R=None, P=self.K, criteria=_UNDISTORT_CRITERIA)
        return out.reshape(-1, 2)

    def distortion_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """cv2.remap maps (H,W) float32 x and y: pinhole render with this K -> distorted sensor image.

        For every pixel of the distorted image, the coordinate in the undistorted image it samples.
        ``cv2.remap(pinhole, map_x, map_y, cv2.INTER_LINEAR)`` is what the sensor sees.
        """
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        src = self.undistort_pixels(np.stack([u.ravel(), v.ravel()], axis=1))
        maps = src.reshape(self.height, self.width, 2).astype(np.float32)
        return np.ascontiguousarray(maps[..., 0]), np.ascontiguousarray(maps[..., 1])

    def scaled(self, factor: int) -> SimCamera:
        """The same camera sampled ``factor`` times finer (for supersampled renders).

        Pixel centres stay aligned: fine pixel centres tile each coarse pixel, so a box
        downsample by ``factor`` (cv2.INTER_AREA) returns to this camera's pixel grid.
        """
        if factor < 1:
            raise CameraSpecError(f"camera {self.serial}: supersampling factor must be >= 1, got {factor}")
        offset = (factor - 1) / 2.0
        S = np.array([[factor, 0.0, offset], [0.0, factor, offset], [0.0, 0.0, 1.0]])
        return replace(self, width=self.width * factor, height=self.height * factor, K=S @ self.K)

    def view_direction(self) -> np.ndarray:
        """Unit optical axis in world coordinates (3,)."""
        return self.rotation[2].copy()


def _points3(points: np.ndarray, serial: str) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise CameraSpecError(f"camera {serial}: points must have shape (N, 3), got {pts.shape}")
    return pts


def look_at(centre: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 1.0, 0.0])) -> np.ndarray:
    """world_2_cam (4,4) of an OpenCV camera at ``centre`` (3,) looking at ``target`` (3,).

    The camera's y axis points along -up as far as the viewing direction allows (images upright).
    """
    z = np.asarray(target, dtype=np.float64) - np.asarray(centre, dtype=np.float64)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    norm = np.linalg.norm(x)
    if norm < 1e-9:
        raise CameraSpecError("look_at: viewing direction is parallel to the up vector")
    x /= norm
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = -R @ centre
    return out


def _row_sizes(n: int) -> list[int]:
    """Cameras per row, top to bottom; the middle row is odd so it holds the frontal camera."""
    if n <= 5:
        return [n]
    middle = math.ceil(n / 3)
    if middle % 2 == 0:
        middle += 1
    top = math.ceil((n - middle) / 2)
    return [top, middle, n - middle - top]


def _row_azimuths(count: int, frontal: bool) -> np.ndarray:
    """Azimuths (deg) of one row across the span; a frontal row always has one at 0."""
    half = AZIMUTH_SPAN_DEG / 2
    if count == 1:
        return np.zeros(1)
    if frontal and count % 2 == 0:
        return np.linspace(-half, half, count + 1)[:-1]
    return np.linspace(-half, half, count)


def arc_angles(n: int) -> list[tuple[float, float]]:
    """(azimuth, elevation) in degrees of n cameras, top row first, each row from -x to +x.

    Azimuth +90 is the subject's left (+x); elevation +90 is above (+y). With 16 cameras the rows
    hold 5, 7 and 4 and the frontal camera (0, 0) is index 8, as in NeRSemble / GaussianAvatars.
    """
    if n < 1:
        raise CameraSpecError(f"rig_cameras: need at least one camera, got {n}")
    sizes = _row_sizes(n)
    elevations = [0.0] if len(sizes) == 1 else [ELEVATION_SPAN_DEG / 2, 0.0, -ELEVATION_SPAN_DEG / 2]
    angles = []
    for size, elevation in zip(sizes, elevations, strict=True):
        angles += [(float(a), elevation) for a in _row_azimuths(size, frontal=elevation == 0.0)]
    return angles


def rig_cameras(n: int, width: int = 640, height: int = 440, seed: int = 0,
                distance_m: float = 1.0) -> list[SimCamera]:
    """n cameras on an arc around the head (90 deg left-right, 30 deg up-down), seeded.

    Each looks at the head centre with a small aim jitter and has its own focal length
    (FOCAL_PER_WIDTH * width, +-2%), principal point (+-1% of the size) and mild distortion.
    Serials are str(222200000 + index): 9 digits.
    """
    if distance_m <= 0:
        raise CameraSpecError(f"rig_cameras: distance_m must be positive, got {distance_m}")
    rng = np.random.default_rng(seed)
    cameras = []
    for index, (azimuth, elevation) in enumerate(arc_angles(n)):
        az, el = math.radians(azimuth), math.radians(elevation)
        centre = distance_m * np.array([math.sin(az) * math.cos(el), math.sin(el), math.cos(az) * math.cos(el)])
        target = rng.uniform(-AIM_JITTER_M, AIM_JITTER_M, 3)
        focal = FOCAL_PER_WIDTH * width * (1.0 + rng.uniform(-FOCAL_JITTER, FOCAL_JITTER))
        cx = (width - 1) / 2 + rng.uniform(-PRINCIPAL_JITTER, PRINCIPAL_JITTER) * width
        cy = (height - 1) / 2 + rng.uniform(-PRINCIPAL_JITTER, PRINCIPAL_JITTER) * height
        K = np.array([[focal, 0.0, cx], [0.0, focal, cy], [0.0, 0.0, 1.0]])
        radial = rng.uniform(-MAX_K1, MAX_K1), rng.uniform(-MAX_K2, MAX_K2)
        tangential = rng.uniform(-MAX_TANGENTIAL, MAX_TANGENTIAL, 2)
        dist = np.array([*radial, *tangential, 0.0])
        cameras.append(SimCamera(serial=str(SERIAL_BASE + index), width=width, height=height, K=K, dist=dist,
                                 world_2_cam=look_at(centre, target)))
    return cameras


def frontal_index(cameras: Sequence[SimCamera]) -> int:
    """Index of the camera whose optical axis points most directly at the face (along -z)."""
    if not cameras:
        raise CameraSpecError("frontal_index: no cameras")
    return int(np.argmax([-c.view_direction()[2] for c in cameras]))
