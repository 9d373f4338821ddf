"""Photo-consistent depth for triangulated landmarks: each point moved along one view's ray to where
the neighbouring views see the same surface.

A triangulated landmark is only as good in depth as dlib's points agree across views, and they do
not: in an oblique view dlib's points shift, consistently over time, by several pixels (facing.py),
and a few pixels of disagreement between views some 20 degrees apart is several millimetres in
depth. The image itself knows better: the skin, lips and eyes around a landmark are the same surface
in every view. So each landmark keeps dlib's point in the *reference* view (the one that
sees the face most squarely, where dlib is most accurate) and its depth along that view's ray is
searched, over a range around the triangulated depth, for the depth at which a small square patch
around the point (a plane square to the ray, grey values) correlates best with the neighbouring
views (normalised cross-correlation, averaged over the views and two patch scales; the peak refined
by a parabola). Neighbours are the views within `photo_max_angle_deg` of the reference as seen from
the face: further round, the patch's perspective changes too much for a plane to match. The
photo_* fields of LandmarksConfig set the search.

The jaw contour's points (0-16) lie on the face's outline in the reference view, where a patch
straddles the background: there the reference view's matte weights the patch, so only the head's side
of it is matched (without a matte they are left as triangulated). A point keeps its triangulated
position when no neighbour sees it, the reference view is not one of its RANSAC inliers, the
correlation peak is weaker than `photo_min_ncc` (an occluded or featureless patch) or lies on the
edge of the search range, or the reference patch is flat (grey-value spread under MIN_CONTRAST).

On the CI rig (config.py's photo_* docstrings) this halves the triangulated error (4.78 -> 2.19 mm median
over all 68 points); what is left is mostly dlib's own error across the reference ray (its 2 px in the
frontal view are some 1.5 mm on the face) and the jaw contour's far side, which no neighbour sees.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from capture.calibration.camera import CalibratedCamera
from tracking.landmarks.config import LandmarksConfig
from tracking.landmarks.facing import directions_to_cameras, facing_cosines
from tracking.landmarks.models import N_LANDMARKS
from tracking.landmarks.triangulate import undistort

CONTOUR = 17
"""iBUG points 0-16: the jaw contour, searched only where the reference view has a matte."""
PATCH_SCALES = (1.0, 2.0)
"""Patch sample spacings, in reference-view pixels at the point's depth: the fine scale locates, the
coarse one keeps the peak from locking onto a neighbouring look-alike."""
MIN_CONTRAST = 2.0
"""Grey-value standard deviation (0-255) a reference patch needs; flatter patches cannot be matched."""

GrayReader = Callable[[int, int], "np.ndarray | None"]
"""(view, frame) -> (H, W) float32 grey image at the detector's pyramid level, or None when unreadable."""
MatteReader = Callable[[int, int], "np.ndarray | None"]
"""(view, frame) -> (H, W) float32 alpha in [0, 1] at full resolution, or None when there is none."""


@dataclass(frozen=True)
class PhotoDepth:
    points: np.ndarray
    """(T, 68, 3) world points: refined where `refined`, else as given."""
    refined: np.ndarray
    """(T, 68) bool: the points moved to their photo-consistent depth."""
    score: np.ndarray
    """(T, 68) float32 correlation peak (NaN where not searched)."""
    reference: np.ndarray
    """(T,) int view index whose ray each frame's points moved along (-1: no search that frame)."""


def _rays(camera: CalibratedCamera, pixels: np.ndarray) -> np.ndarray:
    """(N, 2) distorted pixels -> (N, 3) unit world directions of their rays."""
    normalised = undistort(camera, pixels)
    d_cam = np.column_stack([normalised, np.ones(len(normalised))])
    d_world = d_cam @ camera.world_2_cam.matrix[:3, :3]  # R^T applied to row vectors
    return d_world / np.linalg.norm(d_world, axis=1, keepdims=True)


def _sample(image: np.ndarray, pixels: np.ndarray, downscale: int) -> np.ndarray:
    """Bilinear grey values at (..., 2) full-resolution pixels of an image at pyramid level `downscale`
    (NaN outside it)."""
    import cv2

    flat = (pixels.reshape(-1, 2) + 0.5) / downscale - 0.5
    width = 1024
    n = len(flat)
    padded = np.full((-(-n // width) * width, 2), -1e4, np.float32)
    padded[:n] = np.nan_to_num(flat, nan=-1e4)
    grid = padded.reshape(-1, width, 2)
    out = cv2.remap(image, grid[..., 0], grid[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                    borderValue=np.nan)
    return out.reshape(-1)[:n].reshape(pixels.shape[:-1])


def _ncc(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted normalised cross-correlation along the last axis (NaN where either side has a NaN or no
    contrast)."""
    total = w.sum(axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = a - (w * a).sum(axis=-1, keepdims=True) / total
        b = b - (w * b).sum(axis=-1, keepdims=True) / total
        return (w * a * b).sum(-1) / np.sqrt((w * a * a).sum(-1) * (w * b * b).sum(-1))


def _neighbours(to_camera: np.ndarray, reference: int, max_angle_deg: float) -> list[int]:
    """(C, 3) directions from the face to the cameras -> the views within max_angle_deg of the reference,
    closest first."""
    cosine = to_camera @ to_camera[reference]
    close = [v for v in range(len(to_camera)) if v != reference and cosine[v] >= np.cos(np.radians(max_angle_deg))]
    return sorted(close, key=lambda v: -cosine[v])


def _search_frame(points: np.ndarray, pixels: np.ndarray, wanted: np.ndarray, cameras: Sequence[CalibratedCamera],
                  images: dict[int, np.ndarray], matte: np.ndarray | None, reference: int, neighbours: list[int],
                  search: LandmarksConfig, downscale: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One frame: -> (68, 3) points, (68,) refined, (68,) scores."""
    out, refined = points.copy(), np.zeros(N_LANDMARKS, bool)
    score_out = np.full(N_LANDMARKS, np.nan, np.float32)
    index = np.flatnonzero(wanted)
    if not len(index):
        return out, refined, score_out
    ref = cameras[reference]
    centre = ref.centre
    ray = _rays(ref, pixels[index])
    depth0 = ((points[index] - centre) * ray).sum(axis=1)
    offsets = np.arange(-search.photo_range_mm, search.photo_range_mm + 1e-9, search.photo_step_mm) / 1000.0
    depths = depth0[:, None] + offsets[None, :]  # (L, D)
    up = ref.world_2_cam.matrix[1, :3]  # the reference camera's y axis in the world
    across = np.cross(ray, up)
    across /= np.linalg.norm(across, axis=1, keepdims=True)
    down = np.cross(ray, across)
    grid = np.arange(-search.photo_patch_radius_px, search.photo_patch_radius_px + 1, dtype=np.float64)
    gx, gy = (g.ravel() for g in np.meshgrid(grid, grid))
    in_plane = gx[:, None] * across[:, None, :] + gy[:, None] * down[:, None, :]  # (L, N, 3), in pixels
    unseen = -2.0  # below any correlation: a depth no neighbour sees never wins
    total = np.zeros((len(index), len(offsets)))
    counts = np.zeros_like(total)
    flat = np.zeros(len(index), bool)
    for spacing in PATCH_SCALES:
        # the patch: a square of the plane square to the ray at each searched depth, `spacing` reference
        # pixels between samples, so it covers the same reference pixels at every depth
        scale = spacing * depths / ref.K[0, 0]  # (L, D) metres per sample
        on_ray = centre + depths[..., None] * ray[:, None, :]  # (L, D, 3)
        patch = on_ray[:, :, None, :] + scale[..., None, None] * in_plane[:, None]  # (L, D, N, 3)
        ref_pixels = ref.project(patch[:, len(offsets) // 2].reshape(-1, 3)).reshape(len(index), 1, -1, 2)
        ref_values = _sample(images[reference], ref_pixels, downscale)  # (L, 1, N)
        weight = np.ones_like(ref_values) if matte is None else np.nan_to_num(_sample(matte, ref_pixels, 1)) ** 2
        weight = np.where(np.isfinite(ref_values), weight, 0.0)
        foreground = np.where(weight > 0.25, ref_values, np.nan)
        with np.errstate(invalid="ignore"):
            flat |= ~(np.nanstd(foreground[:, 0], axis=-1) >= MIN_CONTRAST)
        for v in neighbours:
            pixels_v = cameras[v].project(patch.reshape(-1, 3)).reshape(*patch.shape[:-1], 2)
            ncc = _ncc(ref_values, _sample(images[v], pixels_v, downscale), weight)  # (L, D)
            seen = np.isfinite(ncc)
            total += np.where(seen, ncc, 0.0)
            counts += seen
    score = np.where(counts > 0, total / np.maximum(counts, 1), unseen)
    best = np.argmax(score, axis=1)
    rows = np.arange(len(index))
    peak = score[rows, best]
    inside = (best > 0) & (best < len(offsets) - 1)
    b = np.clip(best, 1, len(offsets) - 2)
    y0, y1, y2 = score[rows, b - 1], score[rows, b], score[rows, b + 1]
    curvature = y0 - 2.0 * y1 + y2
    with np.errstate(invalid="ignore", divide="ignore"):
        shift = np.where(curvature < 0, 0.5 * (y0 - y2) / curvature, 0.0)
    shift = np.clip(np.nan_to_num(shift), -0.5, 0.5)
    depth = depth0 + offsets[b] + shift * (search.photo_step_mm / 1000.0)
    seen = peak > unseen
    ok = inside & seen & (peak >= search.photo_min_ncc) & ~flat
    out[index[ok]] = centre + depth[ok, None] * ray[ok]
    refined[index[ok]] = True
    score_out[index] = np.where(seen, peak, np.nan)
    return out, refined, score_out


def photo_depth(points: np.ndarray, pixels: np.ndarray, fitted: np.ndarray, inliers: np.ndarray,
                cameras: Sequence[CalibratedCamera], read_gray: GrayReader, search: LandmarksConfig,
                downscale: int = 1, read_matte: MatteReader | None = None) -> PhotoDepth:
    """Photo-consistent depth of a sequence's triangulated points.

    points: (T, 68, 3) triangulated world points (NaN where none); pixels: (C, T, 68, 2) each view's 2D
    fit (full-resolution pixels); fitted: (C, T) whether a view has a fit in a frame; inliers: (T, 68, C)
    the RANSAC inliers; read_gray: the images (see GrayReader) at pyramid level `downscale`; read_matte:
    the reference views' mattes, which weight the reference patch (so a contour point's patch matches on the
    head, not on the background behind it; without a matte the contour is left as triangulated).
    """
    n_frames = points.shape[0]
    out = points.astype(np.float64).copy()
    refined = np.zeros((n_frames, N_LANDMARKS), bool)
    scores = np.full((n_frames, N_LANDMARKS), np.nan, np.float32)
    references = np.full(n_frames, -1, np.int64)
    facing = facing_cosines(points, cameras)
    to_camera = directions_to_cameras(points, cameras)
    for k in range(n_frames):
        candidates = [v for v in range(len(cameras)) if fitted[v, k] and np.isfinite(facing[k, v])]
        if not candidates:
            continue
        reference = max(candidates, key=lambda v: facing[k, v])
        reference_image = read_gray(reference, k)
        if reference_image is None:
            continue
        images = {reference: reference_image}
        for v in _neighbours(to_camera[k], reference, search.photo_max_angle_deg):
            if len(images) > search.photo_max_neighbours:
                break
            image = read_gray(v, k)
            if image is not None:
                images[v] = image
        neighbours = [v for v in images if v != reference]
        if not neighbours:
            continue
        wanted = (np.isfinite(points[k]).all(axis=1) & np.isfinite(pixels[reference, k]).all(axis=1)
                  & inliers[k, :, reference])
        matte = read_matte(reference, k) if read_matte is not None else None
        if matte is None:
            wanted[:CONTOUR] = False
        out[k], refined[k], scores[k] = _search_frame(points[k].astype(np.float64), pixels[reference, k], wanted,
                                                      cameras, images, matte, reference, neighbours, search,
                                                      downscale)
        references[k] = reference
    return PhotoDepth(points=out, refined=refined, score=scores, reference=references)
