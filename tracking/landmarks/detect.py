"""One view, one frame: dlib's face box and 68-point fit, with a confidence per point.

dlib's shape predictor gives no confidence. A point's confidence here is how little it moves
when the face box is nudged (shifted and scaled by a few percent): a well-anchored point (an
eye corner) stays put, a point the image does not pin down (a jaw point against the neck)
wanders. The returned points are the per-point median over the nudged fits, which is also
steadier from frame to frame than a single fit.

Pixel convention: dlib's part coordinates are integer pixel indices, which is OpenCV's
convention (integer coordinates are pixel centres); they are returned unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracking.landmarks.models import N_LANDMARKS, FaceModels

NUDGES = ((0.0, 0.0, 1.0), (-0.05, 0.0, 1.0), (0.05, 0.0, 1.0), (0.0, -0.05, 1.0), (0.0, 0.05, 1.0),
          (0.0, 0.0, 0.93), (0.0, 0.0, 1.07))
"""(dx, dy, scale) of the box nudges, as fractions of the box size."""


class LandmarkInputError(ValueError):
    """An image or box handed to the detector is not what it expects."""


@dataclass(frozen=True)
class FaceBox:
    """A face box in pixels (OpenCV convention) and the detector's score (NaN when not detected)."""

    left: float
    top: float
    right: float
    bottom: float
    score: float = float("nan")

    @property
    def size(self) -> float:
        return float(np.sqrt(max(self.right - self.left, 1.0) * max(self.bottom - self.top, 1.0)))

    @property
    def centre(self) -> tuple[float, float]:
        return (self.left + self.right) / 2.0, (self.top + self.bottom) / 2.0

    def as_array(self) -> np.ndarray:
        return np.array([self.left, self.top, self.right, self.bottom], np.float32)

    def nudged(self, dx: float, dy: float, scale: float) -> FaceBox:
        cx, cy = self.centre
        w, h = (self.right - self.left) * scale, (self.bottom - self.top) * scale
        cx, cy = cx + dx * (self.right - self.left), cy + dy * (self.bottom - self.top)
        return FaceBox(cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2, self.score)


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB or (H, W) uint8 -> contiguous (H, W) uint8."""
    import cv2

    if image.dtype != np.uint8 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise LandmarkInputError(f"landmarks: image {image.shape} {image.dtype}, expected (H, W) or (H, W, 3) uint8")
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    return np.ascontiguousarray(gray)


def detect_face(gray: np.ndarray, models: FaceModels, upsample: tuple[int, ...] = (0, 1),
                threshold: float = 0.0) -> FaceBox | None:
    """The best-scoring face box, trying each upsampling in turn until one finds a face."""
    for times in upsample:
        rects, scores, _ = models.detector.run(gray, times, threshold)
        if rects:
            best = int(np.argmax(scores))
            r = rects[best]
            return FaceBox(float(r.left()), float(r.top()), float(r.right()), float(r.bottom()), float(scores[best]))
    return None


def fit_shape(gray: np.ndarray, box: FaceBox, models: FaceModels) -> np.ndarray:
    """The predictor's 68 points inside one box -> (68, 2) float64 pixels."""
    import dlib

    rect = dlib.rectangle(int(round(box.left)), int(round(box.top)), int(round(box.right)), int(round(box.bottom)))
    shape = models.predictor(gray, rect)
    return np.array([[p.x, p.y] for p in shape.parts()], dtype=np.float64)


def fit_landmarks(gray: np.ndarray, box: FaceBox, models: FaceModels,
                  spread_scale: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Points and per-point stability confidence from the nudged fits.

    Returns (68, 2) float64 pixels and (68,) float64 in (0, 1]: exp(-(s / (spread_scale * box
    size))^2 / 2) with s the RMS distance of a point's nudged fits from their median.
    """
    fits = np.stack([fit_shape(gray, box.nudged(*n), models) for n in NUDGES])
    points = np.median(fits, axis=0)
    spread = np.sqrt(((fits - points) ** 2).sum(-1).mean(0))
    confidence = np.exp(-0.5 * (spread / (spread_scale * box.size)) ** 2)
    if points.shape != (N_LANDMARKS, 2):
        raise LandmarkInputError(f"landmarks: the shape predictor gave {points.shape[0]} points, "
                                 f"expected {N_LANDMARKS}")
    return points, confidence


@dataclass(frozen=True)
class BoxRelation:
    """Where dlib's detector puts its box relative to the 68 points it leads to: box centre =
    points centroid + offset * spread, box side = side * spread (spread: RMS distance of the
    points from their centroid). Lets a box be made from points projected from 3D."""

    offset: tuple[float, float] = (0.0, -0.35)
    side: float = 2.2

    @classmethod
    def fit(cls, points: np.ndarray, boxes: np.ndarray) -> BoxRelation | None:
        """From (N, 68, 2) fits and their (N, 4) detector boxes; None when N is 0."""
        good = np.isfinite(points).all(axis=(1, 2)) & np.isfinite(boxes).all(axis=1)
        if not good.any():
            return None
        points, boxes = points[good].astype(np.float64), boxes[good].astype(np.float64)
        centroid = points.mean(axis=1)
        spread = np.sqrt(((points - centroid[:, None]) ** 2).sum(-1).mean(-1))
        centre = np.stack([(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2], axis=1)
        side = np.sqrt((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]))
        offset = np.median((centre - centroid) / spread[:, None], axis=0)
        return cls(offset=(float(offset[0]), float(offset[1])), side=float(np.median(side / spread)))

    def box_from_points(self, points: np.ndarray) -> FaceBox:
        """(68, 2) pixels (NaN rows ignored) -> the box the detector would likely have given."""
        pts = points[np.isfinite(points).all(axis=1)]
        centroid = pts.mean(axis=0)
        spread = float(np.sqrt(((pts - centroid) ** 2).sum(-1).mean()))
        cx, cy = centroid + np.array(self.offset) * spread
        half = self.side * spread / 2
        return FaceBox(cx - half, cy - half, cx + half, cy + half)
