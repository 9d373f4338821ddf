"""What the fitter sees of a sequence: per-view 2D landmarks with weights, triangulated 3D landmarks, and
undistorted pyramid images and mattes, read lazily through the dataset layout."""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from gsdata.layout import Layout
from gsdata.media.image import read_alpha
from gsdata.media.srgb import srgb_to_linear
from tracking.fitting.views import FitView
from tracking.landmarks.records import CameraLandmarks, SequenceLandmarks

JAW_CONTOUR = 17
"""iBUG points 0-16: the jaw's outline, which each view sees at a different place on the face."""

CACHE_ITEMS = 512
"""Decoded images and mattes kept per sequence (a global refinement revisits every frame each epoch)."""


class ObservationError(ValueError):
    """An input the fitter needs is missing or malformed; the message names the file."""


Reader = Callable[[int, int], "np.ndarray | None"]
"""(view index, frame) -> an undistorted pyramid image (linear RGB) or matte, or None when unavailable."""


@dataclass(frozen=True, eq=False)
class SequenceObservations:
    """One sequence of one subject, seen by ``views`` (in that order)."""

    subject: str
    sequence: str
    views: tuple[FitView, ...]
    n_frames: int
    lmk2d: np.ndarray
    """(C, T, 68, 2) float32 full-resolution distorted pixels of each view's own landmark fit (NaN: none)."""
    lmk2d_weight: np.ndarray
    """(C, T, 68) float32: detector confidence where the triangulation kept the view as an inlier, else 0
    (the jaw contour's scaled by load_observations' contour_weight)."""
    lmk3d: np.ndarray
    """(T, 68, 3) float32 triangulated, smoothed world points (NaN: untriangulated)."""
    valid: np.ndarray
    """(C, T) bool: the frame exists and is valid for that camera (ingest's validity mask)."""
    read_image: Reader
    read_matte: Reader

    def image(self, view: int, frame: int) -> np.ndarray | None:
        """(h, w, 3) float32 linear RGB in [0, 1] of the undistorted pyramid image, or None if unavailable."""
        return self._cached("image", view, frame, self.read_image)

    def matte(self, view: int, frame: int) -> np.ndarray | None:
        """(h, w) float32 alpha in [0, 1] of the undistorted pyramid matte, or None if unavailable."""
        return self._cached("matte", view, frame, self.read_matte)

    def _cached(self, kind: str, view: int, frame: int, read: Reader) -> np.ndarray | None:
        if not self.valid[view, frame]:
            return None
        cache = self._cache
        key = (kind, view, frame)
        if key not in cache:
            if len(cache) >= CACHE_ITEMS:
                cache.pop(next(iter(cache)))
            cache[key] = read(view, frame)
        return cache[key]

    @functools.cached_property
    def _cache(self) -> dict:
        return {}


class _DatasetReaders:
    """Readers of a sequence's pyramid images and full-resolution mattes, undistorted for the views."""

    def __init__(self, layout: Layout, subject: str, sequence: str, views: Sequence[FitView]) -> None:
        self.layout, self.subject, self.sequence, self.views = layout, subject, sequence, tuple(views)
        self._maps: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _undistort(self, view: int, image: np.ndarray, border: int) -> np.ndarray:
        import cv2

        if view not in self._maps:
            self._maps[view] = self.views[view].undistort_maps()
        return cv2.remap(image, *self._maps[view], cv2.INTER_LINEAR, borderMode=border)

    def image(self, view: int, frame: int) -> np.ndarray | None:
        import cv2

        v = self.views[view]
        path = self.layout.image(self.subject, self.sequence, v.serial, frame, v.downscale)
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.is_file() else None
        if bgr is None:
            return None
        if bgr.shape[:2] != (v.height, v.width):
            raise ObservationError(f"{path}: {bgr.shape[1]}x{bgr.shape[0]} pixels, expected {v.width}x{v.height} "
                                   f"(camera {v.serial} at downscale {v.downscale})")
        rgb = srgb_to_linear(np.ascontiguousarray(bgr[..., ::-1]) / 255.0).astype(np.float32)
        return self._undistort(view, rgb, cv2.BORDER_REPLICATE)

    def matte(self, view: int, frame: int) -> np.ndarray | None:
        import cv2

        v = self.views[view]
        path = self.layout.matte(self.subject, self.sequence, v.serial, frame)
        alpha = read_alpha(path)
        if alpha is None:
            return None
        if alpha.shape != (v.camera.height, v.camera.width):
            raise ObservationError(f"{path}: {alpha.shape[1]}x{alpha.shape[0]} pixels, expected "
                                   f"{v.camera.width}x{v.camera.height} (camera {v.serial})")
        if v.downscale > 1:
            alpha = cv2.resize(alpha, (v.width, v.height), interpolation=cv2.INTER_AREA)
        return self._undistort(view, alpha, cv2.BORDER_CONSTANT)


def load_observations(layout: Layout, subject: str, sequence: str, views: Sequence[FitView],
                      valid: dict[str, Sequence[bool]], n_frames: int,
                      contour_weight: float = 1.0) -> SequenceObservations:
    """Read a sequence's landmark files for ``views``; images and mattes are read when asked for.

    A 2D point's weight is its detector confidence where the triangulation kept the view as an inlier
    (0 elsewhere), times ``contour_weight`` for the jaw-contour points (JAW_CONTOUR)."""
    path3d = layout.landmarks_3d(subject, sequence)
    if not path3d.is_file():
        raise ObservationError(f"{path3d}: missing; run `gsdata landmarks` first")
    seq = SequenceLandmarks.load(path3d)
    if seq.n_frames != n_frames:
        raise ObservationError(f"{path3d}: {seq.n_frames} frames, the sequence has {n_frames}")
    C = len(views)
    lmk2d = np.full((C, n_frames, 68, 2), np.nan, np.float32)
    weight = np.zeros((C, n_frames, 68), np.float32)
    mask = np.zeros((C, n_frames), bool)
    for i, view in enumerate(views):
        mask[i] = np.asarray(valid.get(view.serial, [False] * n_frames), dtype=bool)[:n_frames]
        if view.serial not in seq.serials:
            continue
        j = seq.serials.index(view.serial)
        record = CameraLandmarks.load(layout.landmarks_2d(subject, sequence, view.serial))
        fitted = np.isfinite(record.points).all(axis=2)
        lmk2d[i] = np.where(fitted[..., None], record.points, np.nan)
        weight[i] = np.where(fitted & seq.inliers[:, :, j], record.confidence, 0.0)
    weight[:, :, :JAW_CONTOUR] *= contour_weight
    readers = _DatasetReaders(layout, subject, sequence, views)
    return SequenceObservations(subject=subject, sequence=sequence, views=tuple(views), n_frames=n_frames,
                                lmk2d=lmk2d, lmk2d_weight=weight, lmk3d=seq.points.astype(np.float32), valid=mask,
                                read_image=readers.image, read_matte=readers.matte)
