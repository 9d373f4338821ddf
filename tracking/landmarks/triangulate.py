"""Multi-view triangulation with RANSAC over views, in the calibration's world.

Observations are undistorted to normalised camera coordinates first (the lens model is the
calibration's OpenCV one), so every view is a pinhole [R | t]. For each point, every pair of
observing views proposes a 3D point (linear DLT); the proposal whose inliers (views with a
reprojection error under the threshold, in distorted pixels) carry the most confidence wins.
It is then refined on all its inliers by iteratively reweighted DLT (weights 1 / depth make
the algebraic error approach the reprojection error) and the inliers are taken again.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations

import cv2
import numpy as np

from gsdata.geometry.camera import CalibratedCamera, project_camera_points


class TriangulationError(ValueError):
    """Observations and cameras do not match."""


@dataclass(frozen=True)
class Triangulation:
    points: np.ndarray
    """(N, 3) world points; NaN where fewer than `min_views` views agree."""
    inliers: np.ndarray
    """(N, C) bool."""
    errors_px: np.ndarray
    """(N, C) reprojection error of each observing view (NaN where a view has no observation or no point)."""


def undistort(camera: CalibratedCamera, pixels: np.ndarray) -> np.ndarray:
    """(N, 2) distorted pixels -> (N, 2) normalised pinhole coordinates (NaN rows stay NaN)."""
    out = np.full(pixels.shape, np.nan)
    good = np.isfinite(pixels).all(axis=1)
    if good.any():
        pts = np.ascontiguousarray(pixels[good].reshape(-1, 1, 2), dtype=np.float64)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
        out[good] = cv2.undistortPoints(pts, camera.K, camera.dist, R=None, P=None, criteria=criteria).reshape(-1, 2)
    return out


def project(camera: CalibratedCamera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) world points -> (N, 2) distorted pixels and (N,) depths (NaN points give NaN)."""
    cam = camera.world_2_cam.apply(np.nan_to_num(points))
    pix = project_camera_points(cam, camera.K, camera.dist)
    bad = ~np.isfinite(points).all(axis=1)
    pix[bad] = np.nan
    depth = np.where(bad, np.nan, cam[:, 2])
    return pix, depth


def dlt(rt: np.ndarray, xy: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted linear triangulation.

    rt: (C, 3, 4) world_2_cam rows; xy: (N, C, 2) normalised coordinates (NaN where absent);
    weights: (N, C), 0 for views to leave out. Returns (N, 3); NaN where fewer than 2 views.
    """
    x = np.nan_to_num(xy)
    rows_u = x[..., 0:1] * rt[None, :, 2] - rt[None, :, 0]
    rows_v = x[..., 1:2] * rt[None, :, 2] - rt[None, :, 1]
    w = weights[..., None]
    A = np.concatenate([rows_u * w, rows_v * w], axis=1)
    _, _, vt = np.linalg.svd(A)
    h = vt[:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        X = h[:, :3] / h[:, 3:4]
    X[(weights > 0).sum(axis=1) < 2] = np.nan
    return X


def triangulate(cameras: Sequence[CalibratedCamera], pixels: np.ndarray, confidence: np.ndarray,
                threshold_px: float, min_views: int = 2, refine_iterations: int = 3) -> Triangulation:
    """RANSAC triangulation of N points seen by C cameras.

    pixels: (N, C, 2) distorted pixels (NaN where a view has no observation);
    confidence: (N, C) weights in [0, 1] (0: not used).
    """
    n, c = confidence.shape
    if pixels.shape != (n, c, 2) or len(cameras) != c:
        raise TriangulationError(f"triangulate: pixels {pixels.shape}, confidence {confidence.shape} and "
                                 f"{len(cameras)} cameras disagree")
    conf = np.where(np.isfinite(pixels).all(axis=2), confidence, 0.0)
    xy = np.stack([undistort(cam, pixels[:, i]) for i, cam in enumerate(cameras)], axis=1)
    rt = np.stack([cam.world_2_cam.matrix[:3] for cam in cameras])

    best = np.full((n, 3), np.nan)
    best_score = np.full(n, -np.inf)
    for i, j in combinations(range(c), 2):
        pair = np.zeros((n, c))
        pair[:, [i, j]] = (conf[:, [i, j]] > 0).astype(float)
        X = dlt(rt, xy, pair)
        err = _errors(cameras, X, pixels)
        inl = (err < threshold_px) & (conf > 0)
        # confidence of the inliers, ties broken towards the smaller mean error
        score = (conf * inl).sum(axis=1) - 1e-3 * _mean_where(err, inl) / threshold_px
        better = np.isfinite(X).all(axis=1) & (inl.sum(axis=1) >= 2) & (score > best_score)
        best[better], best_score[better] = X[better], score[better]

    X = best
    inliers = np.zeros((n, c), bool)
    for _ in range(2):
        err = _errors(cameras, X, pixels)
        inliers = (err < threshold_px) & (conf > 0)
        X = _refine(cameras, rt, xy, conf * inliers, X, refine_iterations)
    err = _errors(cameras, X, pixels)
    inliers = (err < threshold_px) & (conf > 0)
    X[inliers.sum(axis=1) < max(min_views, 2)] = np.nan
    err = _errors(cameras, X, pixels)
    err = np.where((conf > 0) & np.isfinite(err), err, np.nan)
    return Triangulation(points=X, inliers=inliers & np.isfinite(X).all(axis=1, keepdims=True), errors_px=err)


def _mean_where(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    count = mask.sum(axis=1)
    total = np.where(mask, np.nan_to_num(values), 0.0).sum(axis=1)
    return np.where(count > 0, total / np.maximum(count, 1), 0.0)


def _errors(cameras: Sequence[CalibratedCamera], X: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """(N, C) reprojection distances in pixels; inf for points behind a camera or missing."""
    out = np.full(pixels.shape[:2], np.inf)
    for i, cam in enumerate(cameras):
        pix, depth = project(cam, X)
        d = np.linalg.norm(pix - pixels[:, i], axis=1)
        out[:, i] = np.where(np.isfinite(d) & (depth > 0), d, np.inf)
    return out


def _refine(cameras: Sequence[CalibratedCamera], rt: np.ndarray, xy: np.ndarray, weights: np.ndarray,
            X: np.ndarray, iterations: int) -> np.ndarray:
    """Iteratively reweighted DLT on the weighted views, starting from X (NaN rows are kept)."""
    enough = (weights > 0).sum(axis=1) >= 2
    out = X.copy()
    for _ in range(iterations):
        depth = np.stack([project(cam, out)[1] for cam in cameras], axis=1)
        scale = np.where(np.isfinite(depth) & (depth > 0), 1.0 / np.where(depth > 0, depth, 1.0), 0.0)
        new = dlt(rt, xy, weights * scale)
        ok = enough & np.isfinite(new).all(axis=1)
        out[ok] = new[ok]
    return out


