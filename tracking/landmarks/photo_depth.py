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
of it is matched (without a matte they are left as triangulated). Likewise the inside of the mouth
opening (the inner lips' outline in the reference view) is masked out of every patch, and the inner lips
may not move further than `photo_lip_depth_mm` in depth from the outer lips across from them: dlib often
puts them on the teeth's edges, some 10 mm behind the lips, and their patches match there. A point
keeps its triangulated position when no neighbour sees it, the reference view is not one of its RANSAC
inliers, the correlation peak is weaker than `photo_min_ncc` (an occluded or featureless patch) or lies
on the edge of the depths searched, or the reference patch is flat (grey-value spread under
MIN_CONTRAST).

Where more than one view faces the face nearly as squarely (within `photo_reference_angle_deg` of the most
frontal), each is a reference in turn, with its own dlib points, and the refined points are averaged: dlib's
error across the ray is partly independent between views. The jaw contour comes from the first reference
alone (each view outlines another line on the face).

This halves the triangulated error (config.py's photo_depth: 4.78 -> 2.17 mm median over all 68 points on
the CI rig, 3.84 -> 1.94 mm on a 16-camera rig); what is left is mostly dlib's own error across the
reference ray (its 2 px in the frontal view are some 1.5 mm on the face) and the jaw contour's far side,
which no neighbour sees.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from gsdata.geometry.camera import CalibratedCamera
from tracking.landmarks.config import LandmarksConfig
from tracking.landmarks.facing import directions_to_cameras, facing_cosines
from tracking.landmarks.models import N_LANDMARKS
from tracking.landmarks.triangulate import undistort

CONTOUR = 17
"""iBUG points 0-16: the jaw contour, searched only where the reference view has a matte."""
PATCH_SCALES = (1.0, 2.0)
"""Patch sample spacings, in reference-view pixels at the point's depth: the fine scale locates, the
coarse one keeps the peak from locking onto a neighbouring look-alike."""
INNER_LIPS = slice(60, 68)
"""iBUG points 60-67: the mouth opening's outline, whose inside is masked out of every patch."""
LIP_PARTNERS = ((60, 48), (61, 50), (62, 51), (63, 52), (64, 54), (65, 58), (66, 57), (67, 56))
"""Each inner-lip point and the outer-lip point across the lip from it."""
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
    """(T,) int: each frame's first reference view, whose ray the contour moved along and whose correlation
    peaks `score` holds (-1: no search that frame)."""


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


def _references(candidates: list[int], facing: np.ndarray, to_camera: np.ndarray, search: LandmarksConfig
                ) -> list[int]:
    """The views whose rays the points move along: the one facing the face most squarely, then up to
    photo_references - 1 more (most facing first) within photo_reference_angle_deg of it."""
    order = sorted(candidates, key=lambda v: -facing[v])
    best = order[0]
    close = np.cos(np.radians(search.photo_reference_angle_deg))
    others = [v for v in order[1:] if to_camera[v] @ to_camera[best] >= close]
    return [best, *others[:max(search.photo_references - 1, 0)]]


def _spread(values: np.ndarray, use: np.ndarray) -> np.ndarray:
    """(L, N) values, (L, N) which to use -> (L,) their standard deviation (NaN where none is used)."""
    n = use.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(use, values, 0.0).sum(axis=1) / n
        return np.sqrt(np.where(use, (values - mean[:, None]) ** 2, 0.0).sum(axis=1) / n)


def _neighbours(to_camera: np.ndarray, reference: int, max_angle_deg: float) -> list[int]:
    """(C, 3) directions from the face to the cameras -> the views within max_angle_deg of the reference,
    closest first."""
    cosine = to_camera @ to_camera[reference]
    close = [v for v in range(len(to_camera)) if v != reference and cosine[v] >= np.cos(np.radians(max_angle_deg))]
    return sorted(close, key=lambda v: -cosine[v])


def _peaks(score: np.ndarray, depth0: np.ndarray, offsets: np.ndarray, step: float, unseen: float
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(L, D) scores over depths depth0 + offsets -> the best depths (L,) (a parabola through the peak refines
    within one step), their scores (L,), and whether each peak lies inside the searched depths (both its
    neighbours searched and seen)."""
    rows = np.arange(len(score))
    best = np.argmax(score, axis=1)
    peak = score[rows, best]
    b = np.clip(best, 1, score.shape[1] - 2)
    y0, y1, y2 = score[rows, b - 1], score[rows, b], score[rows, b + 1]
    inside = (best == b) & (y0 > unseen) & (y2 > unseen) & (peak > unseen)
    curvature = y0 - 2.0 * y1 + y2
    with np.errstate(invalid="ignore", divide="ignore"):
        shift = np.where(curvature < 0, 0.5 * (y0 - y2) / curvature, 0.0)
    shift = np.clip(np.nan_to_num(shift), -0.5, 0.5)
    return depth0 + offsets[b] + shift * step, peak, inside


def _search_frame(points: np.ndarray, pixels: np.ndarray, wanted: np.ndarray, cameras: Sequence[CalibratedCamera],
                  images: dict[int, np.ndarray], mask: np.ndarray, reference: int, neighbours: list[int],
                  search: LandmarksConfig, downscale: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One frame: -> (68, 3) points, (68,) refined, (68,) scores. `mask`: (H, W) full-resolution weights in
    [0, 1] of the reference view's pixels (see _patch_mask)."""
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
        weight = np.nan_to_num(_sample(mask, ref_pixels, 1)) ** 2
        weight = np.where(np.isfinite(ref_values), weight, 0.0)
        flat |= ~(_spread(ref_values[:, 0], weight[:, 0] > 0.25) >= MIN_CONTRAST)
        for v in neighbours:
            pixels_v = cameras[v].project(patch.reshape(-1, 3)).reshape(*patch.shape[:-1], 2)
            ncc = _ncc(ref_values, _sample(images[v], pixels_v, downscale), weight)  # (L, D)
            seen = np.isfinite(ncc)
            total += np.where(seen, ncc, 0.0)
            counts += seen
    score = np.where(counts > 0, total / np.maximum(counts, 1), unseen)
    step = search.photo_step_mm / 1000.0
    depth, peak, inside = _peaks(score, depth0, offsets, step, unseen)
    ok = inside & (peak >= search.photo_min_ncc) & ~flat
    # the inner lips within photo_lip_depth_mm of their outer partners' depth (as just found, or as given)
    axis = ref.world_2_cam.matrix[2, :3]
    row_of = {int(landmark): row for row, landmark in enumerate(index)}
    lips = [(row_of[i], o) for i, o in LIP_PARTNERS if i in row_of]
    if lips:
        partner = np.array([centre + depth[row_of[o]] * ray[row_of[o]] if o in row_of and ok[row_of[o]]
                            else points[o] for _, o in lips])
        rows = np.array([r for r, _ in lips])
        z = depths[rows] * (ray[rows] @ axis)[:, None]  # (P, D) along the reference camera's axis
        z_partner = ((partner - centre) @ axis)[:, None]
        apart = ~(np.abs(z - z_partner) <= search.photo_lip_depth_mm / 1000.0)  # NaN partner: no depth allowed
        if apart.any():
            score[rows] = np.where(apart, unseen, score[rows])
            depth[rows], peak[rows], inside[rows] = _peaks(score[rows], depth0[rows], offsets, step, unseen)
            ok[rows] = inside[rows] & (peak[rows] >= search.photo_min_ncc) & ~flat[rows]
    seen = peak > unseen
    out[index[ok]] = centre + depth[ok, None] * ray[ok]
    refined[index[ok]] = True
    score_out[index] = np.where(seen, peak, np.nan)
    return out, refined, score_out


def mouth_opening(pixels: np.ndarray, width: int, height: int) -> np.ndarray:
    """(68, 2) one view's landmarks -> (H, W) float32, 1 inside the inner-lip outline (anti-aliased)."""
    import cv2

    opening = np.zeros((height, width), np.uint8)
    outline = pixels[INNER_LIPS]
    if np.isfinite(outline).all():
        cv2.fillPoly(opening, [np.round(outline * 16).astype(np.int32)], 255, cv2.LINE_AA, shift=4)
    return opening.astype(np.float32) / 255.0


def _patch_mask(matte: np.ndarray | None, pixels: np.ndarray, camera: CalibratedCamera) -> np.ndarray:
    """The reference view's sample weights: its matte (the head, not the background) times the outside of
    the mouth opening. The opening shows another surface than the lips around it (teeth, the mouth's inside)
    and its edge is an occluding one that moves with the view, so a patch across it correlates best at depths
    inside the mouth: on the 16-camera rig (one reference view) the inner lips' median error went from 4.75 mm
    triangulated to 7.75 mm unmasked, 5.07 mm masked (4.10 with photo_lip_depth_mm as well)."""
    outside = 1.0 - mouth_opening(pixels, camera.width, camera.height)
    return outside if matte is None else outside * matte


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
        cache: dict[int, np.ndarray | None] = {}

        def image(v: int) -> np.ndarray | None:
            if v not in cache:
                cache[v] = read_gray(v, k)
            return cache[v]

        found = []
        for reference in _references(candidates, facing[k], to_camera[k], search):
            if image(reference) is None:
                continue
            images = {reference: image(reference)}
            for v in _neighbours(to_camera[k], reference, search.photo_max_angle_deg):
                if len(images) > search.photo_max_neighbours:
                    break
                if image(v) is not None:
                    images[v] = image(v)
            neighbours = [v for v in images if v != reference]
            if not neighbours:
                continue
            wanted = (np.isfinite(points[k]).all(axis=1) & np.isfinite(pixels[reference, k]).all(axis=1)
                      & inliers[k, :, reference])
            matte = read_matte(reference, k) if read_matte is not None else None
            if matte is None:
                wanted[:CONTOUR] = False
            mask = _patch_mask(matte, pixels[reference, k], cameras[reference])
            found.append((reference, *_search_frame(points[k].astype(np.float64), pixels[reference, k], wanted,
                                                    cameras, images, mask, reference, neighbours, search, downscale)))
        if not found:
            continue
        moved = np.stack([f[2] for f in found])  # (R, 68)
        moved[1:, :CONTOUR] = False  # the outline each view sees is another line on the face
        stack = np.stack([f[1] for f in found])
        refined[k] = moved.any(axis=0)
        total = (stack * moved[..., None]).sum(axis=0)
        out[k] = np.where(refined[k][:, None], total / np.maximum(moved.sum(axis=0), 1)[:, None], out[k])
        scores[k] = found[0][3]
        references[k] = found[0][0]
    return PhotoDepth(points=out, refined=refined, score=scores, reference=references)
