"""One camera through one sequence: detect, fit and record every frame (the `landmarks` step).

The detector runs on every frame. A frame it misses borrows the box of the nearest frame it
found (within `max_track_gap` frames; the head moves little in a few frames and the predictor
tolerates an offset box), and the fit there is marked TRACKED with lower confidence. Frames with no box stay MISSED with
their reason; landmarks-3d may still fit them from the head seen by the other cameras.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

import numpy as np

from tracking.landmarks.config import DetectionConfig
from tracking.landmarks.detect import FaceBox, detect_face, fit_landmarks, to_gray
from tracking.landmarks.models import FaceModels
from tracking.landmarks.records import DETECTED, INVALID, MISSED, TRACKED, CameraLandmarks

log = logging.getLogger(__name__)

TRACKED_WEIGHT = 0.7
"""Confidence factor of fits inside a borrowed box."""


class FrameUnavailable(Exception):
    """An image loader's way of saying a frame has no image, and why."""


def box_weight(score: float) -> float:
    """Confidence factor from the detector score: weak detections (score near the threshold)
    count less. Scores of frontal faces run 0.5 to 2."""
    return float(np.clip(0.6 + 0.4 * score, 0.4, 1.0))


def camera_landmarks(serial: str, n_frames: int, load: Callable[[int], np.ndarray], valid: Sequence[bool],
                     models: FaceModels, config: DetectionConfig, scale: float = 1.0) -> CameraLandmarks:
    """Landmarks of every frame of one camera.

    load(k) -> (H, W, 3) RGB uint8 image of frame k, or raises FrameUnavailable.
    valid: (T,) frames meta.json marks valid. scale: full-resolution pixels per pixel of the
    loaded images (the pyramid level), applied to points and boxes.
    """
    out = CameraLandmarks.empty(serial, n_frames)
    grays: dict[int, np.ndarray] = {}
    for k in range(n_frames):
        if not valid[k]:
            out.status[k], out.reason[k] = INVALID, "frame invalid in meta.json (dropped or corrupt)"
            continue
        try:
            gray = to_gray(load(k))
        except FrameUnavailable as exc:
            out.status[k], out.reason[k] = INVALID, str(exc)
            continue
        box = detect_face(gray, models, config.upsample, config.detector_threshold)
        if box is None:
            out.status[k] = MISSED
            out.reason[k] = f"no face found by the dlib detector (upsample {list(config.upsample)}, " \
                            f"threshold {config.detector_threshold})"
            grays[k] = gray
            continue
        _store(out, k, gray, box, models, config, scale, box_weight(box.score), DETECTED)
    _track_missed(out, grays, models, config, scale)
    return out


def _store(out: CameraLandmarks, k: int, gray: np.ndarray, box: FaceBox, models: FaceModels,
           config: DetectionConfig, scale: float, weight: float, status: str) -> None:
    points, confidence = fit_landmarks(gray, box, models, config.spread_scale)
    out.points[k] = points * scale
    out.confidence[k] = confidence * weight
    out.box[k] = box.as_array() * scale
    out.box_score[k] = box.score
    out.status[k] = status
    if status != DETECTED:
        out.reason[k] = f"{out.reason[k]}; fitted in the box of a neighbouring frame"


def _track_missed(out: CameraLandmarks, grays: dict[int, np.ndarray], models: FaceModels,
                  config: DetectionConfig, scale: float) -> None:
    detected = np.flatnonzero(out.status == DETECTED)
    for k, gray in sorted(grays.items()):
        if not len(detected):
            return
        nearest = int(detected[np.argmin(np.abs(detected - k))])
        if abs(nearest - k) > config.max_track_gap:
            out.reason[k] += f"; no detected frame within {config.max_track_gap} frames to borrow a box from"
            continue
        left, top, right, bottom = (out.box[nearest] / scale).tolist()
        _store(out, k, gray, FaceBox(left, top, right, bottom), models, config, scale, TRACKED_WEIGHT, TRACKED)
        log.debug("camera %s frame %d: box borrowed from frame %d", out.serial, k, nearest)
