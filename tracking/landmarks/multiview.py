"""All views of one sequence: triangulate, refit the views the detector missed, fill, smooth.

A view whose detector missed the face (MISSED) gets its box from the head triangulated in the
other views: the 3D landmarks are projected into it and turned into the box dlib's detector
would have drawn (`BoxRelation`, fitted on this sequence's detections), the predictor fits the
68 points there (PROJECTED) and everything is triangulated again. Points of views that are not
inliers (or have no fit) are filled by reprojecting the 3D points. Given the images, the points then
move in depth to where the views agree photometrically (photo_depth.py) before smoothing.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from gsdata.geometry.camera import CalibratedCamera
from tracking.landmarks.config import LandmarksConfig
from tracking.landmarks.detect import BoxRelation, FaceBox
from tracking.landmarks.facing import view_weights
from tracking.landmarks.models import N_LANDMARKS
from tracking.landmarks.photo_depth import GrayReader, MatteReader, photo_depth
from tracking.landmarks.records import (
    DETECTED,
    MISSED,
    PROJECTED,
    REPROJECTED,
    TRACKED,
    CameraLandmarks,
    SequenceLandmarks,
)
from tracking.landmarks.smooth import OneEuro, smooth_landmarks
from tracking.landmarks.triangulate import Triangulation, project, triangulate

log = logging.getLogger(__name__)

PROJECTED_WEIGHT = 0.6
"""Confidence factor of fits inside a box projected from the other views."""
MIN_POINTS_FOR_BOX = 20
"""3D points a frame needs before its projection makes a face box."""
FITTED = (DETECTED, TRACKED, PROJECTED)

Refit = Callable[[int, int, FaceBox], tuple[np.ndarray, np.ndarray] | None]
"""(view index, frame, box in full-resolution pixels) -> ((68, 2) points, (68,) confidence), or None when
the frame's image cannot be read."""


@dataclass(frozen=True)
class MultiviewResult:
    landmarks: SequenceLandmarks
    records: list[CameraLandmarks]
    """The 2D records with the PROJECTED refits added."""
    refitted: int
    """Views refitted in a box projected from the other views."""
    depth_refined: int
    """3D points moved to their photo-consistent depth."""


def _observations(records: Sequence[CameraLandmarks], min_confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """-> (T*68, C, 2) pixels and (T*68, C) confidence of the fitted views."""
    pixels = np.stack([r.points for r in records], axis=2).astype(np.float64)
    conf = np.stack([np.where(np.isin(r.status, FITTED)[:, None], r.confidence, 0.0) for r in records], axis=2)
    conf = np.where(conf >= min_confidence, conf, 0.0)
    n_frames = pixels.shape[0]
    return pixels.reshape(n_frames * N_LANDMARKS, len(records), 2), conf.reshape(n_frames * N_LANDMARKS, len(records))


def _triangulate(records: Sequence[CameraLandmarks], cameras: Sequence[CalibratedCamera],
                 config: LandmarksConfig) -> Triangulation:
    """RANSAC triangulation of every frame's points, then again with the views weighted by how squarely
    they see the face (config.oblique_power; see facing.py)."""
    pixels, conf = _observations(records, config.min_confidence)
    tri = triangulate(cameras, pixels, conf, config.ransac_threshold_px, config.min_views)
    if config.oblique_power <= 0:
        return tri
    weights = view_weights(tri.points.reshape(-1, N_LANDMARKS, 3), cameras, config.oblique_power)
    return triangulate(cameras, pixels, conf * np.repeat(weights, N_LANDMARKS, axis=0), config.ransac_threshold_px,
                       config.min_views)


def box_relation(records: Sequence[CameraLandmarks]) -> BoxRelation:
    """The detector's box around its points, fitted on every DETECTED frame (dlib's default shape
    when there is none)."""
    points = np.concatenate([r.points[r.status == DETECTED] for r in records])
    boxes = np.concatenate([r.box[r.status == DETECTED] for r in records])
    return BoxRelation.fit(points, boxes) or BoxRelation()


def _refit_missing(records: list[CameraLandmarks], cameras: Sequence[CalibratedCamera], points: np.ndarray,
                   refit: Refit) -> int:
    """Fit MISSED views inside the box of the projected head; returns how many were refitted."""
    relation = box_relation(records)
    done = 0
    for i, (record, camera) in enumerate(zip(records, cameras)):
        for k in np.flatnonzero(record.status == MISSED):
            good = np.isfinite(points[k]).all(axis=1)
            if good.sum() < MIN_POINTS_FOR_BOX:
                record.reason[k] += "; too few 3D points in the other views to project a face box"
                continue
            pix, depth = project(camera, points[k][good])
            if not (depth > 0).all():
                record.reason[k] += "; the head projected from the other views is behind this camera"
                continue
            box = relation.box_from_points(pix)
            fit = refit(i, int(k), box)
            if fit is None:
                continue
            record.points[k], record.confidence[k] = fit[0], fit[1] * PROJECTED_WEIGHT
            record.box[k], record.status[k] = box.as_array(), PROJECTED
            record.reason[k] += "; fitted in the box of the head projected from the other views"
            done += 1
    return done


def multiview_landmarks(records: Sequence[CameraLandmarks], cameras: Sequence[CalibratedCamera], fps: float,
                        config: LandmarksConfig, refit: Refit | None = None, read_gray: GrayReader | None = None,
                        downscale: int = 1, read_matte: MatteReader | None = None) -> MultiviewResult:
    """3D landmarks of a sequence from its per-view records (same serial order as `cameras`). `read_gray`
    gives the images at pyramid level `downscale` and `read_matte` the mattes for the photo-consistent
    depth (config.photo_depth); without images the points stay as triangulated."""
    records = [CameraLandmarks(r.serial, r.points.copy(), r.confidence.copy(), r.box.copy(), r.box_score.copy(),
                               r.status.copy(), r.reason.copy()) for r in records]
    n_frames = records[0].n_frames
    if any(r.n_frames != n_frames for r in records):
        raise ValueError(f"landmarks-3d: cameras disagree on the number of frames: "
                         f"{ {r.serial: r.n_frames for r in records} }")
    tri = _triangulate(records, cameras, config)
    refitted = 0
    if refit is not None and config.refit_missing_views and any((r.status == MISSED).any() for r in records):
        refitted = _refit_missing(records, cameras, tri.points.reshape(n_frames, N_LANDMARKS, 3), refit)
        if refitted:
            tri = _triangulate(records, cameras, config)
    c = len(records)
    triangulated = tri.points.reshape(n_frames, N_LANDMARKS, 3)
    inliers = tri.inliers.reshape(n_frames, N_LANDMARKS, c)
    errors = tri.errors_px.reshape(n_frames, N_LANDMARKS, c)
    raw, refined = triangulated, np.zeros((n_frames, N_LANDMARKS), bool)
    if config.photo_depth and read_gray is not None:
        pixels = np.stack([r.points for r in records]).astype(np.float64)
        fitted = np.stack([np.isin(r.status, FITTED) for r in records])
        depth = photo_depth(triangulated, pixels, fitted, inliers, cameras, read_gray, config, downscale, read_matte)
        raw, refined = depth.points, depth.refined
    views = np.full((c, n_frames, N_LANDMARKS, 2), np.nan, np.float32)
    status = np.empty((c, n_frames), dtype="<U12")
    for i, (record, camera) in enumerate(zip(records, cameras)):
        projected, _ = project(camera, raw.reshape(-1, 3))
        projected = projected.reshape(n_frames, N_LANDMARKS, 2)
        keep = inliers[:, :, i]
        views[i] = np.where(keep[..., None], record.points, projected)
        used = keep.sum(axis=1) >= N_LANDMARKS // 2
        has_3d = np.isfinite(raw).all(axis=2).any(axis=1)
        status[i] = np.where(used & np.isin(record.status, FITTED), record.status,
                             np.where(has_3d, REPROJECTED, record.status))
    face = OneEuro(config.min_cutoff_hz, config.beta, config.d_cutoff_hz)
    lips = OneEuro(config.lips_min_cutoff_hz, config.lips_beta, config.d_cutoff_hz)
    smoothed = smooth_landmarks(raw, fps, face, lips)
    landmarks = SequenceLandmarks(serials=tuple(r.serial for r in records), points=smoothed.astype(np.float32),
                                  points_raw=raw.astype(np.float32), inliers=inliers,
                                  reprojection_px=errors.astype(np.float32), views=views, view_status=status,
                                  points_triangulated=triangulated.astype(np.float32), depth_refined=refined)
    return MultiviewResult(landmarks=landmarks, records=records, refitted=refitted,
                           depth_refined=int(refined.sum()))
