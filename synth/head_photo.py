"""The portrait behind the synthetic head: scikit-image's astronaut and its 68 dlib landmarks.

The photo is mapped onto the head by a frontal orthographic projection: photo pixel (u, v)
(x right, v down, pixel centres at +0.5) sits over the head point with FLAME coordinates
x = (u - u0) / s, y = (v0 - v) / s. The scale s comes from the detected eye centres, set 63 mm
apart; the origin puts the eyes at EYE_HEIGHT above the ear line.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass

import numpy as np

from gsdata.media.srgb import srgb_to_linear
from tracking.landmarks.models import face_models

log = logging.getLogger(__name__)

INTERPUPILLARY_M = 0.063
EYE_HEIGHT_M = 0.022
"""Height of the eye centres above the head origin (between the ears)."""


class PortraitError(ValueError):
    """The portrait, its landmark models or its face detection are not as expected."""


def detect_landmarks(image: np.ndarray, upsample: int = 1) -> tuple[np.ndarray, int]:
    """68 dlib landmarks of the best-scoring face in an RGB uint8 image.

    image: (H, W, 3) uint8. Returns (68, 2) float64 pixel coordinates (pixel centres at +0.5,
    dlib's integer part coordinates shifted by half a pixel) and the number of faces found.
    """
    import dlib

    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise PortraitError(f"detect_landmarks: image {image.shape} {image.dtype}, expected (H, W, 3) uint8")
    models = face_models()
    detector, predictor = models.detector, models.predictor
    rects, scores, _ = detector.run(np.ascontiguousarray(image), upsample, 0.0)
    if not rects:
        raise PortraitError("detect_landmarks: dlib found no face")
    best = rects[int(np.argmax(scores))]
    shape = predictor(np.ascontiguousarray(image), dlib.rectangle(best.left(), best.top(), best.right(), best.bottom()))
    points = np.array([[p.x, p.y] for p in shape.parts()], dtype=np.float64) + 0.5
    return points, len(rects)


@dataclass(frozen=True, eq=False)
class Portrait:
    """The photo, its landmarks and its placement on the head (see the module docstring)."""

    image: np.ndarray
    """(H, W, 3) uint8 sRGB photo."""
    landmarks: np.ndarray
    """(68, 2) float64 iBUG landmarks in photo pixels."""
    scale: float
    """s: photo pixels per metre."""
    u0: float
    v0: float

    def to_head(self, uv: np.ndarray) -> np.ndarray:
        """(..., 2) photo pixels -> (..., 2) FLAME (x, y) metres."""
        return np.stack([(uv[..., 0] - self.u0) / self.scale, (self.v0 - uv[..., 1]) / self.scale], axis=-1)

    def to_photo(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) FLAME (x, y) metres -> (..., 2) photo pixels."""
        return np.stack([self.u0 + xy[..., 0] * self.scale, self.v0 - xy[..., 1] * self.scale], axis=-1)

    def sample_linear(self, uv: np.ndarray) -> np.ndarray:
        """Bilinear photo colour at (..., 2) photo pixels -> (..., 3) float32 linear RGB."""
        colour = sample_image(self.image, uv.reshape(-1, 2))
        return srgb_to_linear(colour.reshape(*uv.shape[:-1], 3) / 255.0).astype(np.float32)


def sample_image(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Bilinear lookup of an (H, W) or (H, W, C) image at (N, 2) pixel coordinates (centres at
    +0.5, border replicated) -> (N,) or (N, C) float32."""
    import cv2

    width = 1024
    n = len(points)
    padded = np.zeros((-(-n // width) * width, 2), dtype=np.float32)
    padded[:n] = points - 0.5
    grid = padded.reshape(-1, width, 2)
    out = cv2.remap(image.astype(np.float32), grid[..., 0], grid[..., 1], cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, *image.shape[2:])[:n]


@functools.lru_cache(maxsize=1)
def astronaut_portrait() -> Portrait:
    """The astronaut photo with its landmarks, placed on the head."""
    from skimage import data

    image = np.ascontiguousarray(data.astronaut())
    points, n_faces = detect_landmarks(image)
    log.debug("astronaut: %d faces, landmarks span %s", n_faces, np.ptp(points, axis=0))
    right_eye, left_eye = points[36:42].mean(axis=0), points[42:48].mean(axis=0)
    scale = float(np.linalg.norm(left_eye - right_eye)) / INTERPUPILLARY_M
    centre = (right_eye + left_eye) / 2
    return Portrait(
        image=image, landmarks=points, scale=scale, u0=float(centre[0]), v0=float(centre[1] + EYE_HEIGHT_M * scale)
    )
