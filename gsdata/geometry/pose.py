"""A camera pose that knows its axis convention and its direction, so conversions cannot be mixed up.

A :class:`Pose` is a rigid 4x4 transform tagged with
- ``convention``: the camera's axes. OPENCV x right, y down, z forward (COLMAP, NeRSemble, our
  cameras.json); OPENGL x right, y up, z backward (Blender, NeRF / GaussianAvatars transforms);
  DIRECTX x right, y up, z forward (left-handed camera axes, so its 3x3 block is a reflection).
- ``direction``: WORLD_2_CAM maps world points to camera points, CAM_2_WORLD the reverse.

Changing the convention changes only the camera's axes, never the world frame: the camera centre and
the world points stay where they are. Composition (``a @ b``) is allowed only between poses of the same
convention and direction and raises :class:`PoseError` otherwise, because multiplying a world_2_cam by
an OpenGL cam_2_world is the classic silent bug. Quaternions follow COLMAP: (w, x, y, z), unit norm,
w >= 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

_ORTHONORMAL_TOLERANCE = 1e-6


class PoseError(ValueError):
    """A matrix is not a rigid transform, or two poses of different kinds were combined."""


class Convention(Enum):
    """Camera axis conventions (right, up/down, forward/backward)."""

    OPENCV = "opencv"
    OPENGL = "opengl"
    DIRECTX = "directx"
    BLENDER = "opengl"


class Direction(Enum):
    """Which way a pose maps points."""

    WORLD_2_CAM = "world_2_cam"
    CAM_2_WORLD = "cam_2_world"


# Each convention's camera axes written in OpenCV camera coordinates (columns x, y, z).
_AXES_IN_OPENCV = {
    Convention.OPENCV: np.diag([1.0, 1.0, 1.0]),
    Convention.OPENGL: np.diag([1.0, -1.0, -1.0]),
    Convention.DIRECTX: np.diag([1.0, -1.0, 1.0]),
}


def _rigid(matrix: np.ndarray, what: str, handedness: float = 1.0) -> np.ndarray:
    m = np.array(matrix, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise PoseError(f"{what}: expected a finite (4, 4) matrix, got shape {m.shape}")
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=_ORTHONORMAL_TOLERANCE):
        raise PoseError(f"{what}: last row must be [0, 0, 0, 1], got {m[3].tolist()}")
    R = m[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=_ORTHONORMAL_TOLERANCE) or np.linalg.det(R) * handedness < 0:
        raise PoseError(f"{what}: the upper-left 3x3 block is not orthonormal with det {handedness:+.0f}")
    m[3] = [0.0, 0.0, 0.0, 1.0]
    m.setflags(write=False)
    return m


def _inverse_rigid(m: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return out


def quaternion_from_rotation(R: np.ndarray) -> np.ndarray:
    """Rotation (3,3) -> unit quaternion (4,) as (w, x, y, z) with w >= 0 (COLMAP's qvec)."""
    R = np.asarray(R, dtype=np.float64)
    # Shepperd's method: pick the largest diagonal term so the square root is well conditioned.
    trace = np.trace(R)
    candidates = np.array([trace, R[0, 0], R[1, 1], R[2, 2]])
    k = int(np.argmax(candidates))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array([s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 - R[0, 0] + R[1, 1] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 - R[0, 0] - R[1, 1] + R[2, 2])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def rotation_from_quaternion(qvec: np.ndarray) -> np.ndarray:
    """Quaternion (4,) as (w, x, y, z), any non-zero norm -> rotation (3,3)."""
    q = np.asarray(qvec, dtype=np.float64)
    norm = np.linalg.norm(q) if q.shape == (4,) else 0.0
    if not np.isfinite(norm) or norm < 1e-12:
        raise PoseError(f"quaternion: expected a non-zero (4,) (w, x, y, z), got {q.tolist()}")
    w, x, y, z = q / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


@dataclass(frozen=True, eq=False)
class Pose:
    """A rigid camera pose (4,4) with its axis convention and direction."""

    matrix: np.ndarray
    """(4,4) rigid transform, read-only; maps points the way ``direction`` says."""
    convention: Convention = Convention.OPENCV
    """The camera's axis convention."""
    direction: Direction = Direction.WORLD_2_CAM
    """WORLD_2_CAM (world points -> camera points) or CAM_2_WORLD."""

    def __post_init__(self) -> None:
        if not isinstance(self.convention, Convention) or not isinstance(self.direction, Direction):
            raise PoseError(f"pose: convention and direction must be Convention and Direction members, "
                            f"got {self.convention!r}, {self.direction!r}")
        # DirectX camera axes are left-handed in a right-handed world: the block is a reflection (det -1).
        handedness = -1.0 if self.convention is Convention.DIRECTX else 1.0
        object.__setattr__(self, "matrix", _rigid(self.matrix, f"pose ({self._kind()})", handedness))

    def _kind(self) -> str:
        return f"{self.convention.value} {self.direction.value}"

    @classmethod
    def from_rt(cls, R: np.ndarray, t: np.ndarray, convention: Convention = Convention.OPENCV,
                direction: Direction = Direction.WORLD_2_CAM) -> Pose:
        """From a rotation (3,3) and a translation (3,)."""
        m = np.eye(4)
        m[:3, :3] = R
        m[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
        return cls(m, convention, direction)

    @classmethod
    def from_qvec_tvec(cls, qvec: np.ndarray, tvec: np.ndarray, convention: Convention = Convention.OPENCV,
                       direction: Direction = Direction.WORLD_2_CAM) -> Pose:
        """From a COLMAP quaternion (w, x, y, z) and translation (3,); COLMAP images are OpenCV world_2_cam."""
        return cls.from_rt(rotation_from_quaternion(qvec), tvec, convention, direction)

    @property
    def rotation(self) -> np.ndarray:
        """The rotation block (3,3) of ``matrix``."""
        return self.matrix[:3, :3]

    @property
    def translation(self) -> np.ndarray:
        """The translation column (3,) of ``matrix``."""
        return self.matrix[:3, 3]

    @property
    def qvec(self) -> np.ndarray:
        """The rotation as a COLMAP quaternion (4,) (w, x, y, z), w >= 0 (not for DIRECTX's reflection)."""
        if self.convention is Convention.DIRECTX:
            raise PoseError("pose (directx): its axes are left-handed, no quaternion; convert with .to() first")
        return quaternion_from_rotation(self.rotation)

    @property
    def centre(self) -> np.ndarray:
        """The camera centre in world coordinates (3,), whatever the convention or direction."""
        return self.as_cam_2_world().translation.copy()

    def inverse(self) -> Pose:
        """The same camera with the opposite direction."""
        flipped = (Direction.CAM_2_WORLD if self.direction is Direction.WORLD_2_CAM else Direction.WORLD_2_CAM)
        return Pose(_inverse_rigid(self.matrix), self.convention, flipped)

    def as_world_2_cam(self) -> Pose:
        return self if self.direction is Direction.WORLD_2_CAM else self.inverse()

    def as_cam_2_world(self) -> Pose:
        return self if self.direction is Direction.CAM_2_WORLD else self.inverse()

    def to(self, convention: Convention) -> Pose:
        """The same camera with its axes in ``convention``; the direction is kept."""
        cam_2_world = self.as_cam_2_world().matrix.copy()
        # Axes of the target convention expressed in this pose's current camera axes.
        change = _AXES_IN_OPENCV[self.convention].T @ _AXES_IN_OPENCV[convention]
        cam_2_world[:3, :3] = cam_2_world[:3, :3] @ change
        out = Pose(cam_2_world, convention, Direction.CAM_2_WORLD)
        return out if self.direction is Direction.CAM_2_WORLD else out.inverse()

    def rebased(self, new_from_old: np.ndarray) -> Pose:
        """The same camera in another world frame, where a point x_old sits at new_from_old @ x_old (4,4 rigid)."""
        change = _rigid(new_from_old, "rebased: new_from_old")
        if self.convention is Convention.DIRECTX:
            return self.to(Convention.OPENCV).rebased(change).to(Convention.DIRECTX)
        world_2_cam = self.as_world_2_cam().matrix @ _inverse_rigid(change)
        out = Pose(world_2_cam, self.convention, Direction.WORLD_2_CAM)
        return out if self.direction is Direction.WORLD_2_CAM else out.inverse()

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map points (N,3) the way ``direction`` says: (N,3)."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise PoseError(f"pose ({self._kind()}).apply: points must have shape (N, 3), got {pts.shape}")
        return pts @ self.rotation.T + self.translation

    def __matmul__(self, other: Pose) -> Pose:
        if not isinstance(other, Pose):
            return NotImplemented
        if other.convention is not self.convention or other.direction is not self.direction:
            raise PoseError(f"cannot compose a {self._kind()} pose with a {other._kind()} pose: convert one "
                            f"with .to(...) / .as_world_2_cam() / .as_cam_2_world() first")
        return Pose(self.matrix @ other.matrix, self.convention, self.direction)

    def allclose(self, other: Pose, atol: float = 1e-9) -> bool:
        """Same convention, direction and matrix within ``atol``."""
        return (self.convention is other.convention and self.direction is other.direction
                and bool(np.allclose(self.matrix, other.matrix, atol=atol)))

    def __repr__(self) -> str:
        return f"Pose({self._kind()}, centre={np.round(self.centre, 6).tolist()})"


def rigid_fit(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kabsch: R (3, 3), t (3,) minimising |R source + t - target| over (N, 3) point pairs."""
    cs, ct = source.mean(0), target.mean(0)
    u, _, vt = np.linalg.svd((source - cs).T @ (target - ct))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    R = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return R, ct - R @ cs
