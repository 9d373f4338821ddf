"""Where the face's features lie, from the portrait's 68 landmarks.

All curves are in photo pixels (v down). The photo shows the astronaut smiling with parted
lips; the head's neutral mouth is closed. So the head is laid out in *geometric* photo
coordinates g, in which the lower lip and chin are moved up to close the gap, and each skin
point takes its colour from the photo at t = g + warp(g): zero above the mouth slit, the local
lip gap on the lower lip, fading to zero at the chin. The slit itself is the upper inner lip
contour; its upper edge shows the photo's upper inner lip, its lower edge the lower one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator

from synth.head_photo import Portrait, PortraitError

LIP_EDGE_MARGIN = 1.5
"""Photo pixels of the lower lip's inner edge skipped by the closed mouth."""


def _smoothstep(e0: float | np.ndarray, e1: float | np.ndarray, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


@dataclass(frozen=True, eq=False)
class Arc:
    """A curve y(x) through landmarks with increasing x (photo pixels)."""

    x: np.ndarray
    y: np.ndarray

    @classmethod
    def through(cls, points: np.ndarray, where: str) -> Arc:
        if np.any(np.diff(points[:, 0]) <= 0):
            raise PortraitError(f"portrait landmarks: {where} x coordinates {points[:, 0].tolist()} must increase")
        return cls(points[:, 0].copy(), points[:, 1].copy())

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return PchipInterpolator(self.x, self.y, extrapolate=True)(x)

    @property
    def x0(self) -> float:
        return float(self.x[0])

    @property
    def x1(self) -> float:
        return float(self.x[-1])

    def sample(self, n: int, inset: float = 0.0) -> np.ndarray:
        """(n, 2) points at evenly spaced x, ``inset`` pixels inside the ends."""
        x = np.linspace(self.x0 + inset, self.x1 - inset, n)
        return np.column_stack([x, self(x)])


@dataclass(frozen=True, eq=False)
class EyeContour:
    """The lid opening of one eye: upper and lower arcs between the two corners."""

    upper: Arc
    lower: Arc

    @property
    def centre(self) -> np.ndarray:
        x = np.linspace(self.upper.x0, self.upper.x1, 9)
        return np.array([x.mean(), (self.upper(x) + self.lower(x)).mean() / 2])

    def loop(self, n_half: int) -> np.ndarray:
        """(2 n_half, 2) closed contour: corner, upper arc, other corner, lower arc back."""
        x = self.upper.x0 + (self.upper.x1 - self.upper.x0) * (1 - np.cos(np.linspace(0, np.pi, n_half + 1))) / 2
        top = np.column_stack([x, self.upper(x)])
        bottom = np.column_stack([x[::-1], self.lower(x[::-1])])
        return np.concatenate([top, bottom[1:-1]])

    def opening(self, x: np.ndarray) -> np.ndarray:
        """Lower minus upper lid height at x (pixels), zero outside the corners."""
        inside = (x > self.upper.x0) & (x < self.upper.x1)
        return np.where(inside, self.lower(x) - self.upper(x), 0.0)

    def inside(self, g: np.ndarray) -> np.ndarray:
        """(N, 2) points -> (N,) bool, strictly inside the opening."""
        x, y = g[:, 0], g[:, 1]
        within = (x > self.upper.x0) & (x < self.upper.x1)
        return within & (y > self.upper(x)) & (y < self.lower(x))

    def normalised_distance(self, g: np.ndarray) -> np.ndarray:
        """(N, 2) -> (N,) elliptic radius around the opening: 1 on the contour (roughly)."""
        c = self.centre
        half_w = (self.upper.x1 - self.upper.x0) / 2
        x = np.clip(g[:, 0], self.upper.x0 + 1e-3, self.upper.x1 - 1e-3)
        half_h = np.maximum(np.where(g[:, 1] < c[1], c[1] - self.upper(x), self.lower(x) - c[1]), 0.5)
        return np.hypot((g[:, 0] - c[0]) / half_w, (g[:, 1] - c[1]) / half_h)


@dataclass(frozen=True, eq=False)
class FaceLayout:
    """Feature curves in geometric photo coordinates and the colour warp (module docstring)."""

    portrait: Portrait
    slit: Arc
    """Upper inner lip contour, corner to corner: the closed mouth's slit."""
    lower_inner: Arc
    """The photo's lower inner lip contour (photo coordinates)."""
    upper_outer: Arc
    lower_outer: Arc
    """Outer lip contours; the lower one in geometric coordinates."""
    right_eye: EyeContour
    """The subject's right eye (landmarks 36-41, image left, -x)."""
    left_eye: EyeContour
    chin_v: float
    geometric_landmarks: np.ndarray
    """(68, 2) landmarks in geometric coordinates."""
    lower_landmark: np.ndarray
    """(68,) bool: the landmark lies on the lower side of the slit (jaw side)."""

    def gap(self, x: np.ndarray) -> np.ndarray:
        """Photo lip gap at x (pixels), zero outside the mouth corners, widened by
        LIP_EDGE_MARGIN so that teeth at the photo's lip edges stay out of the closed mouth."""
        inside = (x > self.slit.x0) & (x < self.slit.x1)
        raw = np.maximum(self.lower_inner(x) - self.slit(x), 0.0)
        margin = LIP_EDGE_MARGIN * np.clip(raw / 2.0, 0.0, 1.0)
        return np.where(inside, raw + margin, 0.0)

    def fall(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """How much of the gap a geometric point below the slit is shifted by, in [0, 1]."""
        below = y - self.slit(np.clip(x, self.slit.x0, self.slit.x1))
        return 1.0 - _smoothstep(5.0, self.chin_v - self.slit(np.array([self.mouth_x]))[0] - 2.0, below)

    @property
    def mouth_x(self) -> float:
        return (self.slit.x0 + self.slit.x1) / 2

    def is_lower(self, g: np.ndarray) -> np.ndarray:
        """(N, 2) geometric points -> (N,) bool below the slit line (extended sideways)."""
        return g[:, 1] > self.slit(np.clip(g[:, 0], self.slit.x0, self.slit.x1))

    def to_photo(self, g: np.ndarray, lower: np.ndarray) -> np.ndarray:
        """Geometric (N, 2) -> photo (N, 2); ``lower`` (N,) marks points on the jaw side."""
        shift = np.where(lower, self.gap(g[:, 0]) * self.fall(g[:, 0], g[:, 1]), 0.0)
        return g + np.column_stack([np.zeros(len(g)), shift])

    def to_geometric(self, t: np.ndarray, lower: np.ndarray, iterations: int = 40) -> np.ndarray:
        """Inverse of :meth:`to_photo` by fixed-point iteration (the shift varies slowly)."""
        g = t.copy()
        for _ in range(iterations):
            g[:, 1] = t[:, 1] - np.where(lower, self.gap(g[:, 0]) * self.fall(g[:, 0], g[:, 1]), 0.0)
        return g


def face_layout(portrait: Portrait) -> FaceLayout:
    """The feature curves of the portrait's face."""
    p = portrait.landmarks
    slit = Arc.through(p[[60, 61, 62, 63, 64]], "upper inner lip (60-64)")
    lower_inner = Arc.through(p[[60, 67, 66, 65, 64]], "lower inner lip (60, 67-64)")
    upper_outer = Arc.through(p[48:55], "upper outer lip (48-54)")
    right_eye = EyeContour(Arc.through(p[[36, 37, 38, 39]], "right eye upper lid"),
                           Arc.through(p[[36, 41, 40, 39]], "right eye lower lid"))
    left_eye = EyeContour(Arc.through(p[[42, 43, 44, 45]], "left eye upper lid"),
                          Arc.through(p[[42, 47, 46, 45]], "left eye lower lid"))
    chin_v = float(p[8, 1])
    half = FaceLayout(portrait, slit, lower_inner, upper_outer, upper_outer, right_eye, left_eye, chin_v,
                      p.copy(), np.zeros(68, dtype=bool))
    lower = half.is_lower(p) & (p[:, 1] > half.lower_inner(np.clip(p[:, 0], slit.x0, slit.x1)) - 1e-6)
    lower[[60, 64]] = False
    lower[[65, 66, 67]] = True
    geometric = half.to_geometric(p, lower)
    # the lower inner lip lies on the closed slit
    geometric[[65, 66, 67], 1] = slit(geometric[[65, 66, 67], 0])
    lower_outer_photo = p[[48, 59, 58, 57, 56, 55, 54]]
    lower_outer = half.to_geometric(lower_outer_photo, np.array([False, True, True, True, True, True, False]))
    return FaceLayout(portrait, slit, lower_inner, upper_outer, Arc.through(lower_outer, "lower outer lip"),
                      right_eye, left_eye, chin_v, geometric, lower)
