"""The calibration's board corners as 3D points with the detections that see them (COLMAP's points3D).

Each (board frame, corner id) that the bundle adjustment kept in two or more cameras becomes one point:
its position is the fitted board pose applied to the corner's board coordinates (so it is the fit's own
triangulation, consistent with every camera), its track the kept detections. These are the points the
calibration measured; a head point cloud would need tracking, which runs after calibration.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from gsdata.geometry.camera import CalibratedCamera

MIN_TRACK = 2
"""Cameras a corner must be kept in to become a point (one view fixes no depth)."""


@dataclass(frozen=True)
class ImagePoints:
    """One camera's 2D points: its kept detections and the 3D point each one sees."""

    pixels: np.ndarray
    """(N, 2) detected positions, OpenCV pixel convention (integer coordinates at pixel centres)."""
    point_index: np.ndarray
    """(N,) row of the point in :attr:`TrackedPoints.xyz`, -1 where the corner became no point."""


@dataclass(frozen=True)
class TrackedPoints:
    """3D points and, per camera serial, the 2D points that observe them."""

    xyz: np.ndarray
    """(P, 3) world positions, metres."""
    error_px: np.ndarray
    """(P,) mean reprojection error of each point over its track, pixels."""
    images: Mapping[str, ImagePoints]


def board_points(cameras: Mapping[str, CalibratedCamera], world_from_board: Mapping[int, np.ndarray],
                 board_corners: np.ndarray, corners: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
                 min_track: int = MIN_TRACK) -> TrackedPoints:
    """Points from kept corners: ``corners[serial]`` = (frames (N,), corner ids (N,), detected pixels (N, 2)),
    ``board_corners`` (M, 3) in the board frame, ``world_from_board[frame]`` (4, 4)."""
    seen: dict[tuple[int, int], int] = {}
    for frames, ids, _ in corners.values():
        for key in set(zip(frames.tolist(), ids.tolist(), strict=True)):
            seen[key] = seen.get(key, 0) + 1
    keys = sorted(k for k, n in seen.items() if n >= min_track)
    index = {k: i for i, k in enumerate(keys)}
    xyz = np.array([world_from_board[f][:3, :3] @ board_corners[c] + world_from_board[f][:3, 3] for f, c in keys])
    xyz = xyz.reshape(-1, 3)
    errors = np.zeros(len(keys))
    counts = np.zeros(len(keys))
    images = {}
    for serial, (frames, ids, pixels) in corners.items():
        point_index = np.array([index.get(k, -1) for k in zip(frames.tolist(), ids.tolist(), strict=True)], dtype=int)
        has = point_index >= 0
        if has.any():
            residual = np.linalg.norm(cameras[serial].project(xyz[point_index[has]]) - pixels[has], axis=1)
            np.add.at(errors, point_index[has], residual)
            np.add.at(counts, point_index[has], 1)
        images[serial] = ImagePoints(pixels=np.asarray(pixels, dtype=np.float64), point_index=point_index)
    return TrackedPoints(xyz=xyz, error_px=errors / np.maximum(counts, 1), images=images)
