"""What the landmark steps write: per-camera 2D records and the triangulated 3D sequence.

Arrays are stored in .npz files without pickles (strings as fixed-width unicode). A frame
without landmarks has NaN points, zero confidence and a status with its reason: never -1.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracking.landmarks.models import N_LANDMARKS

DETECTED = "detected"
"""The face detector found the face in this frame."""
TRACKED = "tracked"
"""The detector missed; the box came from the nearest frame of the same camera where it did not."""
PROJECTED = "projected"
"""The box came from the head triangulated in the other views (set by landmarks-3d)."""
REPROJECTED = "reprojected"
"""No 2D fit was usable; the points are the 3D landmarks projected into this view."""
MISSED = "missed"
"""No face: no box from the detector nor from neighbouring frames."""
INVALID = "invalid"
"""The frame is invalid in the sequence's meta.json (dropped or corrupt) or its image is missing."""
STATUSES = (DETECTED, TRACKED, PROJECTED, REPROJECTED, MISSED, INVALID)


class LandmarkFileError(ValueError):
    """A landmarks .npz is not what the landmark steps write."""


def _check(path: Path, data: dict[str, np.ndarray], shapes: dict[str, tuple[int | None, ...]]) -> None:
    for key, shape in shapes.items():
        if key not in data:
            raise LandmarkFileError(f"{path}: missing array {key!r}")
        got = data[key].shape
        if len(got) != len(shape) or any(s is not None and s != g for s, g in zip(shape, got)):
            raise LandmarkFileError(f"{path}: array {key!r} has shape {got}, expected {shape}")


@dataclass
class CameraLandmarks:
    """One camera through one sequence: 68 iBUG points per frame (OpenCV pixels, integer
    coordinates at pixel centres, distorted image), their confidence and how each frame went."""

    serial: str
    points: np.ndarray
    """(T, 68, 2) float32, NaN where the frame has no fit."""
    confidence: np.ndarray
    """(T, 68) float32 in [0, 1]; 0 where the frame has no fit."""
    box: np.ndarray
    """(T, 4) float32 left, top, right, bottom of the face box the predictor used; NaN if none."""
    box_score: np.ndarray
    """(T,) float32 detector score of the box (NaN for boxes not from the detector)."""
    status: np.ndarray
    """(T,) str, one of STATUSES."""
    reason: np.ndarray
    """(T,) str, why a frame has no detection ('' when detected)."""

    @classmethod
    def empty(cls, serial: str, n_frames: int) -> CameraLandmarks:
        return cls(serial=serial, points=np.full((n_frames, N_LANDMARKS, 2), np.nan, np.float32),
                   confidence=np.zeros((n_frames, N_LANDMARKS), np.float32),
                   box=np.full((n_frames, 4), np.nan, np.float32), box_score=np.full(n_frames, np.nan, np.float32),
                   status=np.full(n_frames, MISSED, dtype="<U12"), reason=np.full(n_frames, "", dtype="<U160"))

    @property
    def n_frames(self) -> int:
        return len(self.status)

    def failures(self) -> list[tuple[int, str, str]]:
        """(frame, status, reason) of every frame the detector did not find the face in."""
        return [(int(k), str(self.status[k]), str(self.reason[k])) for k in np.flatnonzero(self.status != DETECTED)]

    def detection_rate(self) -> float:
        """Detected frames over frames with an image (NaN when none has)."""
        usable = self.status != INVALID
        return float((self.status[usable] == DETECTED).mean()) if usable.any() else float("nan")

    def save(self, path: Path) -> None:
        with open(path, "wb") as fh:
            np.savez_compressed(fh, serial=np.array(self.serial), points=self.points.astype(np.float32),
                                confidence=self.confidence.astype(np.float32), box=self.box.astype(np.float32),
                                box_score=self.box_score.astype(np.float32), status=self.status.astype("<U12"),
                                reason=self.reason.astype("<U160"))

    @classmethod
    def load(cls, path: Path) -> CameraLandmarks:
        try:
            with np.load(path, allow_pickle=False) as npz:
                data = {k: npz[k] for k in npz.files}
        except (OSError, ValueError) as exc:
            raise LandmarkFileError(f"{path}: not a readable landmarks .npz: {exc}") from exc
        _check(path, data, {"points": (None, N_LANDMARKS, 2), "confidence": (None, N_LANDMARKS), "box": (None, 4),
                            "box_score": (None,), "status": (None,), "reason": (None,), "serial": ()})
        n = len(data["status"])
        if any(len(data[k]) != n for k in ("points", "confidence", "box", "box_score", "reason")):
            raise LandmarkFileError(f"{path}: arrays disagree on the number of frames ({n} statuses)")
        unknown = sorted(set(data["status"].tolist()) - set(STATUSES))
        if unknown:
            raise LandmarkFileError(f"{path}: unknown frame status {unknown}; expected one of {STATUSES}")
        return cls(serial=str(data["serial"]), points=data["points"], confidence=data["confidence"], box=data["box"],
                   box_score=data["box_score"], status=data["status"], reason=data["reason"])


@dataclass
class SequenceLandmarks:
    """The triangulated landmarks of one sequence, with every view's final 2D points."""

    serials: tuple[str, ...]
    points: np.ndarray
    """(T, 68, 3) float32 world metres (calibration frame), temporally smoothed; NaN where untriangulated."""
    points_raw: np.ndarray
    """(T, 68, 3) float32 before smoothing: triangulated, then moved in depth where `depth_refined`."""
    inliers: np.ndarray
    """(T, 68, C) bool: the views the RANSAC kept for each point."""
    reprojection_px: np.ndarray
    """(T, 68, C) float32 distance between each view's 2D fit and the reprojected triangulated point; NaN where
    the view has no fit."""
    views: np.ndarray
    """(C, T, 68, 2) float32 final 2D points per view: the fit where it is an inlier, else the reprojection."""
    view_status: np.ndarray
    """(C, T) str: the status of each view's 2D fit (STATUSES); REPROJECTED where the points are projections."""
    points_triangulated: np.ndarray | None = None
    """(T, 68, 3) float32 as the RANSAC triangulated them (points_raw where a file has none)."""
    depth_refined: np.ndarray | None = None
    """(T, 68) bool: the points photo_depth.py moved along a view's ray (all False where a file has none)."""

    def __post_init__(self) -> None:
        if self.points_triangulated is None:
            self.points_triangulated = self.points_raw
        if self.depth_refined is None:
            self.depth_refined = np.zeros(self.points_raw.shape[:2], bool)

    @property
    def n_frames(self) -> int:
        return self.points.shape[0]

    def save(self, path: Path) -> None:
        with open(path, "wb") as fh:
            np.savez_compressed(fh, serials=np.array(self.serials, dtype="<U128"),
                                points=self.points.astype(np.float32), points_raw=self.points_raw.astype(np.float32),
                                inliers=self.inliers.astype(bool),
                                reprojection_px=self.reprojection_px.astype(np.float32),
                                views=self.views.astype(np.float32), view_status=self.view_status.astype("<U12"),
                                points_triangulated=np.asarray(self.points_triangulated, np.float32),
                                depth_refined=np.asarray(self.depth_refined, bool))

    @classmethod
    def load(cls, path: Path) -> SequenceLandmarks:
        try:
            with np.load(path, allow_pickle=False) as npz:
                data = {k: npz[k] for k in npz.files}
        except (OSError, ValueError) as exc:
            raise LandmarkFileError(f"{path}: not a readable landmarks .npz: {exc}") from exc
        _check(path, data, {"serials": (None,), "points": (None, N_LANDMARKS, 3),
                            "points_raw": (None, N_LANDMARKS, 3), "inliers": (None, N_LANDMARKS, None),
                            "reprojection_px": (None, N_LANDMARKS, None), "views": (None, None, N_LANDMARKS, 2),
                            "view_status": (None, None)})
        optional = {"points_triangulated": (len(data["points_raw"]), N_LANDMARKS, 3),
                    "depth_refined": (len(data["points_raw"]), N_LANDMARKS)}
        _check(path, data, {k: shape for k, shape in optional.items() if k in data})
        return cls(serials=tuple(str(s) for s in data["serials"]), points=data["points"],
                   points_raw=data["points_raw"], inliers=data["inliers"], reprojection_px=data["reprojection_px"],
                   views=data["views"], view_status=data["view_status"],
                   points_triangulated=data.get("points_triangulated"), depth_refined=data.get("depth_refined"))
