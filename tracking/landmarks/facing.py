"""How squarely each camera sees the face: a weight per view and frame for the triangulation.

dlib's predictor was trained on mostly frontal faces. In a camera that sees the face obliquely its
points move, consistently over time, towards where that view's outline and shading suggest, by more
than their noise; where every oblique camera is on one side of the face (a camera missing, or a
one-sided rig) those shifts do not cancel and the triangulated points move in depth. The weight of a
view is the cosine between the face's forward direction and the direction to the camera, raised to a
power: frontal views pin the points, oblique ones still add depth.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gsdata.geometry.camera import CalibratedCamera

RIGHT_EYE = slice(36, 42)
"""iBUG points of the subject's right eye (image left in a frontal view)."""
LEFT_EYE = slice(42, 48)
MOUTH_CORNERS = (48, 54)
MIN_WEIGHT = 0.02
"""Floor of a view's weight, so that a frame seen only obliquely still triangulates."""


def face_forward(points: np.ndarray) -> np.ndarray:
    """(T, 68, 3) world landmarks -> (T, 3) unit forward directions of the face (out of it, up to sign),
    NaN where the eyes or the mouth corners are missing: the normal of the plane through the two eye
    centres and the mouth corners' midpoint."""
    right = points[:, RIGHT_EYE].mean(axis=1)
    left = points[:, LEFT_EYE].mean(axis=1)
    mouth = points[:, list(MOUTH_CORNERS)].mean(axis=1)
    across = left - right
    down = mouth - 0.5 * (left + right)
    normal = np.cross(across, down)
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return normal / length


def facing_cosines(points: np.ndarray, cameras: Sequence[CalibratedCamera]) -> np.ndarray:
    """(T, 68, 3) world landmarks -> (T, C) cosine between the face's forward direction and the direction
    from the face's centre (its inner points) to each camera; NaN where a frame has no direction. The
    forward direction's sign is the one that faces the cameras on average."""
    forward = face_forward(points)
    to_camera = directions_to_cameras(points, cameras)
    cosine = np.einsum("tcx,tx->tc", to_camera, forward)
    return cosine * np.sign(np.nansum(cosine, axis=1, keepdims=True))


def directions_to_cameras(points: np.ndarray, cameras: Sequence[CalibratedCamera]) -> np.ndarray:
    """(T, 68, 3) world landmarks -> (T, C, 3) unit directions from the centre of each frame's inner points
    to each camera (the origin where a frame has none)."""
    inner = points[:, 17:]
    finite = np.isfinite(inner).all(axis=2, keepdims=True)
    centre = np.where(finite, inner, 0.0).sum(axis=1) / np.maximum(finite.sum(axis=1), 1)
    to_camera = np.stack([camera.centre[None, :] - centre for camera in cameras], axis=1)
    return to_camera / np.linalg.norm(to_camera, axis=2, keepdims=True)


def view_weights(points: np.ndarray, cameras: Sequence[CalibratedCamera], power: float) -> np.ndarray:
    """(T, 68, 3) world landmarks (a first triangulation) -> (T, C) weights in [MIN_WEIGHT, 1]: the
    facing cosine of each view (facing_cosines) to `power` (1 where a frame has no direction, and for
    power 0)."""
    n_frames = points.shape[0]
    weights = np.ones((n_frames, len(cameras)))
    if power <= 0 or not len(cameras):
        return weights
    cosine = facing_cosines(points, cameras)
    known = np.isfinite(cosine).all(axis=1)
    weights[known] = np.clip(cosine[known], 0.0, 1.0) ** power
    return np.maximum(weights, MIN_WEIGHT)
