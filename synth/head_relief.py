"""The face's depth relief over the base surface: nose, brows, cheeks, lips, chin and lids.

Each feature is a smooth bump anchored on the portrait's landmarks (in geometric coordinates,
see :mod:`synth.head_layout`), added along +z so the frontal position of every point,
and hence its place in the photo, is kept. Around each eye the skin is replaced by a lid shell
on the eyeball: the lid contour sits LID_CLEARANCE over the eyeball sphere, thickening outward
and blending back into the face.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from synth.head_layout import EyeContour, FaceLayout, _smoothstep
from synth.head_surface import base_points, frontal_direction

EYEBALL_RADIUS = 0.0135
LID_CLEARANCE = 0.0008
"""Lid contour height over the eyeball surface."""
LID_THICKNESS = 0.0016
"""Extra lid height a little away from the contour."""
CORNEA_PROUD = 0.001
"""How far the eyeball's front pole stands in front of the base surface."""


def _gauss(x: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(-0.5 * (x / sigma) ** 2)


def _polyline_distance(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance from (N, 2) points to a polyline (n, 2) -> (N,)."""
    a, b = line[:-1][None], line[1:][None]
    p = points[:, None]
    t = np.clip(((p - a) * (b - a)).sum(-1) / ((b - a) ** 2).sum(-1), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * (b - a)), axis=-1).min(axis=1)


@dataclass(frozen=True, eq=False)
class Relief:
    """Skin depth of the head for one face layout."""

    layout: FaceLayout
    landmarks: np.ndarray
    """(68, 2) geometric landmarks in metres (FLAME x, y)."""
    eye_centres: np.ndarray
    """(2, 3) eyeball centres: the subject's right eye, then the left."""

    def bumps(self, xy: np.ndarray) -> np.ndarray:
        """Face relief at (N, 2) metres -> (N,) metres along +z, before the lids."""
        lm = self.landmarks
        x, y = xy[:, 0], xy[:, 1]
        nasion, tip, sub = lm[27], lm[30], lm[33]
        knots_y = np.array([sub[1] - 0.004, sub[1], (tip[1] + sub[1]) / 2, tip[1], tip[1] + 0.006,
                            (nasion[1] + tip[1]) / 2, nasion[1], nasion[1] + 0.02])
        knots_a = np.array([0.0, 0.004, 0.014, 0.022, 0.019, 0.010, 0.005, 0.0])
        knots_s = np.array([0.007, 0.007, 0.007, 0.0065, 0.006, 0.005, 0.0045, 0.0045])
        ridge_x = np.interp(y, [tip[1], nasion[1]], [tip[0], nasion[0]])
        nose = np.interp(y, knots_y, knots_a) * _gauss(x - ridge_x, np.interp(y, knots_y, knots_s))
        for wing, side in ((lm[31], -1.0), (lm[35], 1.0)):
            nose = nose + 0.009 * _gauss(np.hypot(x - wing[0] - side * 0.001, y - wing[1] - 0.001), 0.0045)
        brows = sum(0.003 * _gauss(_polyline_distance(xy, lm[idx] - np.array([0.0, 0.003])), 0.005)
                    for idx in (slice(17, 22), slice(22, 27)))
        eyes_x = (lm[36:42, 0].mean(), lm[42:48, 0].mean())
        cheeks = sum(0.004 * _gauss(np.hypot(x - cx * 1.15, y - tip[1] - 0.01), 0.013) for cx in eyes_x)
        layout, portrait = self.layout, self.layout.portrait
        mouth = portrait.to_head(np.array([[layout.mouth_x, float(layout.slit(np.array([layout.mouth_x]))[0])]]))[0]
        muzzle = 0.006 * _gauss(x - mouth[0], 0.022) * _gauss(y - mouth[1], 0.018)
        g = portrait.to_photo(xy)
        gx = np.clip(g[:, 0], layout.slit.x0, layout.slit.x1)
        half = (layout.slit.x1 - layout.slit.x0) / 2
        taper = _smoothstep(half, half - 3.0, np.abs(g[:, 0] - layout.mouth_x))
        upper_mid = (layout.slit(gx) + layout.upper_outer(gx)) / 2
        lower_mid = (layout.slit(gx) + layout.lower_outer(gx)) / 2
        px = 1.0 / portrait.scale
        lips = taper * (0.0025 * _gauss((g[:, 1] - upper_mid) * px, 0.0025)
                        + 0.003 * _gauss((g[:, 1] - lower_mid) * px, 0.003))
        chin = 0.012 * _gauss(x - lm[8, 0], 0.014) * _gauss(y - lm[8, 1] - 0.012, 0.011)
        return nose + brows + cheeks + muzzle + lips + chin

    def skin_z(self, geometric: np.ndarray, base: np.ndarray) -> np.ndarray:
        """Skin depth of points with geometric photo coordinates (N, 2) over base points (N, 3)."""
        xy = base[:, :2]
        facing = _smoothstep(0.02, 0.045, base[:, 2])
        z = base[:, 2] + facing * self.bumps(xy)
        for eye, centre in zip((self.layout.right_eye, self.layout.left_eye), self.eye_centres, strict=True):
            z = _lid_shell(z, xy, geometric, eye, centre, facing)
        return z


def _sphere_z(xy: np.ndarray, centre: np.ndarray, radius: float | np.ndarray) -> np.ndarray:
    rho2 = ((xy - centre[:2]) ** 2).sum(1)
    return centre[2] + np.sqrt(np.clip(radius ** 2 - rho2, 0.0, None))


def _lid_shell(z: np.ndarray, xy: np.ndarray, geometric: np.ndarray, eye: EyeContour, centre: np.ndarray,
               facing: np.ndarray) -> np.ndarray:
    q = eye.normalised_distance(geometric)
    thickness = LID_CLEARANCE + LID_THICKNESS * _smoothstep(1.0, 1.6, q)
    shell = _sphere_z(xy, centre, EYEBALL_RADIUS + thickness)
    blend = _smoothstep(1.6, 2.5, q)
    lid = (1 - blend) * shell + blend * z
    inside_ball = ((xy - centre[:2]) ** 2).sum(1) < EYEBALL_RADIUS ** 2
    lid = np.where(inside_ball, np.maximum(lid, _sphere_z(xy, centre, EYEBALL_RADIUS + LID_CLEARANCE)), lid)
    return np.where(facing > 0.5, lid, z)


def face_relief(layout: FaceLayout) -> Relief:
    """The relief of a layout, with the eyeballs set just behind the base surface."""
    portrait = layout.portrait
    landmarks = portrait.to_head(layout.geometric_landmarks)
    centres = []
    for eye in (layout.right_eye, layout.left_eye):
        xy = portrait.to_head(eye.centre[None])
        front = base_points(frontal_direction(xy))[0]
        centres.append(np.array([xy[0, 0], xy[0, 1], front[2] + CORNEA_PROUD - EYEBALL_RADIUS]))
    return Relief(layout=layout, landmarks=landmarks, eye_centres=np.array(centres))
