"""The synthetic head's base surface and its texture chart, both functions of a direction.

Every skin point of the head is ``CENTRE + r(d) d`` for a unit direction d: the soft union of a
cranium ellipsoid, a jaw ellipsoid and a capped neck cylinder, all containing CENTRE, so the
union is star-shaped from it and r is single valued. The face relief (nose, lips, lids) is
added along +z afterwards, which keeps the frontal (x, y) of each point and so its place in the
portrait.

The texture chart maps directions to the atlas disc: stereographic projection from the bottom
of the neck S = -y (the chart's one singular point, hidden under the neck), recentred on the
face direction and radially compressed, u = 0.5 + 0.5 h(rho) cos(phi), v likewise, with v down
(image rows) and the face upright.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CENTRE = np.array([0.0, -0.01, 0.0])
"""Point inside every primitive, origin of the directions."""
CHART_RHO0 = 0.7
"""Radial compression of the chart: h(rho) = rho / (rho + CHART_RHO0)."""
UNION_SHARPNESS = 16.0
"""Exponent of the p-norm soft union of the primitives' radii."""


@dataclass(frozen=True)
class Ellipsoid:
    centre: tuple[float, float, float]
    axes: tuple[float, float, float]

    def exit_distance(self, origin: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Distance along unit directions d (N, 3) from ``origin`` (inside) to the surface -> (N,)."""
        o = (origin - np.asarray(self.centre)) / np.asarray(self.axes)
        k = d / np.asarray(self.axes)
        a = (k * k).sum(-1)
        b = 2 * (k @ o)
        c = o @ o - 1.0
        return (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)


@dataclass(frozen=True)
class NeckCylinder:
    """Elliptic cylinder along y, capped at ``bottom`` and ``top``."""

    centre_z: float
    radius_x: float
    radius_z: float
    bottom: float
    top: float

    def exit_distance(self, origin: np.ndarray, d: np.ndarray) -> np.ndarray:
        """As :meth:`Ellipsoid.exit_distance`, (N, 3) -> (N,)."""
        ox, oz = origin[0] / self.radius_x, (origin[2] - self.centre_z) / self.radius_z
        kx, kz = d[:, 0] / self.radius_x, d[:, 2] / self.radius_z
        a = np.maximum(kx * kx + kz * kz, 1e-12)
        b = 2 * (kx * ox + kz * oz)
        c = ox * ox + oz * oz - 1.0
        side = (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)
        dy = d[:, 1]
        cap = np.where(dy < 0, (self.bottom - origin[1]) / np.minimum(dy, -1e-12),
                       (self.top - origin[1]) / np.maximum(dy, 1e-12))
        return np.minimum(side, cap)


CRANIUM = Ellipsoid(centre=(0.0, 0.02, -0.01), axes=(0.08, 0.11, 0.105))
JAW = Ellipsoid(centre=(0.0, -0.04, 0.015), axes=(0.062, 0.075, 0.08))
NECK = NeckCylinder(centre_z=-0.015, radius_x=0.052, radius_z=0.048, bottom=-0.21, top=0.0)
NECK_BOTTOM = NECK.bottom


def base_radius(d: np.ndarray) -> np.ndarray:
    """Unit directions (N, 3) -> (N,) distance from CENTRE to the base surface."""
    radii = np.stack([p.exit_distance(CENTRE, d) for p in (CRANIUM, JAW, NECK)])
    return (radii ** UNION_SHARPNESS).sum(0) ** (1.0 / UNION_SHARPNESS)


def base_points(d: np.ndarray) -> np.ndarray:
    """Unit directions (N, 3) -> (N, 3) base surface points."""
    return CENTRE + base_radius(d)[:, None] * d


def base_normals(d: np.ndarray, step: float = 1e-4) -> np.ndarray:
    """Outward unit normals of the base surface at directions (N, 3) -> (N, 3), by differences."""
    helper = np.where(np.abs(d[:, 1:2]) < 0.9, np.array([[0.0, 1.0, 0.0]]), np.array([[1.0, 0.0, 0.0]]))
    t1 = np.cross(d, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(d, t1)

    def moved(t: np.ndarray, sign: float) -> np.ndarray:
        e = d + sign * step * t
        return base_points(e / np.linalg.norm(e, axis=1, keepdims=True))

    n = np.cross(moved(t1, 1) - moved(t1, -1), moved(t2, 1) - moved(t2, -1))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return np.where((n * d).sum(1, keepdims=True) < 0, -n, n)


def direction_of(points: np.ndarray) -> np.ndarray:
    """(N, 3) points -> (N, 3) unit directions from CENTRE."""
    d = points - CENTRE
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def frontal_direction(xy: np.ndarray, iterations: int = 30) -> np.ndarray:
    """Directions (N, 3) of the front base surface points whose (x, y) is ``xy`` (N, 2).

    Fixed-point iteration on the base radius, which varies slowly over the face.
    """
    d = np.column_stack([xy - CENTRE[:2], np.full(len(xy), 0.09)])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for _ in range(iterations):
        r = base_radius(d)
        planar = (xy - CENTRE[:2]) / r[:, None]
        dz = np.sqrt(np.clip(1.0 - (planar ** 2).sum(1), 1e-6, None))
        d = np.column_stack([planar, dz])
        d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d


_FACE_AXIS = np.array([0.0, 0.01, 0.09]) / np.linalg.norm([0.0, 0.01, 0.09])


def _stereo(d: np.ndarray) -> np.ndarray:
    """Stereographic projection from S = -y onto the plane y = 0: (N, 3) -> (N, 2) = (x, z) / (1 + y)."""
    return d[:, [0, 2]] / (1.0 + d[:, 1:2])


_FACE_W = _stereo(_FACE_AXIS[None])[0]


def chart_uv(d: np.ndarray) -> np.ndarray:
    """Unit directions (N, 3) -> (N, 2) atlas uv in [0, 1], v down. S itself maps to the rim."""
    w = _stereo(np.where(d[:, 1:2] < -1 + 1e-12, np.array([[0.0, -1 + 1e-12, 1e-6]]), d)) - _FACE_W
    rho = np.linalg.norm(w, axis=1)
    unit = w / np.maximum(rho, 1e-12)[:, None]
    h = rho / (rho + CHART_RHO0)
    return 0.5 + 0.5 * h[:, None] * unit


def chart_direction(uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`chart_uv`: uv (N, 2) -> unit directions (N, 3) and an (N,) bool
    telling which uv lie inside the chart disc."""
    q = (uv - 0.5) * 2.0
    h = np.linalg.norm(q, axis=1)
    inside = h < 1.0 - 1e-6
    h = np.minimum(h, 1.0 - 1e-6)
    rho = CHART_RHO0 * h / (1.0 - h)
    w = _FACE_W + q / np.maximum(np.linalg.norm(q, axis=1), 1e-12)[:, None] * rho[:, None]
    n2 = (w * w).sum(1)
    # inverse stereographic projection from S onto the unit sphere
    y = (1.0 - n2) / (1.0 + n2)
    xz = 2.0 * w / (1.0 + n2)[:, None]
    return np.column_stack([xz[:, 0], y, xz[:, 1]]), inside
