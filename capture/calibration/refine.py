"""Sub-pixel ChArUco corners from a model of the two edges that cross at each corner.

OpenCV's cornerSubPix looks at a window a few pixels wide, and a wider window takes in the markers that
sit in the white squares. Here every corner is fitted with a blurred chessboard saddle,

    I(x) = (A + B F(d1) F(d2)) (1 + g . x),   d_i = n_i . (x - c),

F being a Gaussian-blurred step averaged over the pixel (:func:`_edge`) and g a linear shading, over the
pixels of two bands along the board's grid lines through the corner, each band as wide as the white
margin between a square's edge and its marker and reaching most of the way to the next corners. That
uses several times more edge pixels than cornerSubPix's window. The fit is made in linear light: gamma
encoding bends a blurred edge's profile and moves where a saddle seems to be.

Measured on the synthetic rig (4 cameras, 40 board poses, views under 60 deg, distance to the projected
true corners): CharucoDetector's corners 0.117 px RMS, cornerSubPix (9x9) in linear light 0.112 px, this
fit 0.010 px; on an analytic saddle it is exact to 1e-4 px without noise.

Lines are taken as straight: across the bands (< one square, ~50 px here) the rig's lens distortion
bends a grid line by well under 0.01 px. A fit that does not converge, leaves its start by more than
``max_shift_px`` or finds no contrast keeps the detector's corner (Refined.refined says which).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import erf

from capture.calibration.board import Board
from gsdata.media.srgb import srgb_to_linear

ITERATIONS = 15
"""Most Levenberg-Marquardt iterations per view; they stop once no corner moves by 1e-4 px."""
_DAMPING = 1e-3
_CONVERGED_PX = 1e-4
_N_PARAMS = 9
_EYE = np.eye(_N_PARAMS)
_SQRT2 = math.sqrt(2.0)
_SQRT_PI = math.sqrt(math.pi)


@dataclass(frozen=True)
class RefineSettings:
    """The knobs of :func:`refine_corners`, with defaults measured on the synthetic rig (CalibrationConfig
    only switches the refinement on or off)."""

    reach: float = 0.75
    """How far the bands reach along the grid lines, as a fraction of the distance to the next corner."""
    band_margin_px: float = 1.0
    """The bands stop this far short of the markers (the white margin's width minus this is the half-width)."""
    max_shift_px: float = 1.0
    """A fitted corner farther than this from the detector's keeps the detector's."""
    min_band_px: float = 1.5
    """Corners whose white margin leaves a narrower band than this (small or very oblique squares) keep the
    detector's position."""


@dataclass(frozen=True)
class Refined:
    """Refined corners of one view."""

    corners_px: np.ndarray
    """(K,2) float64."""
    refined: np.ndarray
    """(K,) bool: True where the model fit was kept."""


def linear_gray(image: np.ndarray) -> np.ndarray:
    """(H,W) float32 linear luminance of 8-bit sRGB or linear float RGB / grey."""
    array = np.asarray(image)
    if array.dtype == np.uint8:
        array = srgb_to_linear(np.arange(256) / 255.0).astype(np.float32)[array]
    else:
        array = np.clip(np.nan_to_num(array.astype(np.float32)), 0.0, 1.0)
    if array.ndim == 3 and array.shape[2] == 3:
        return cv2.cvtColor(np.ascontiguousarray(array), cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(array.reshape(array.shape[:2]))


def _grid_frames(board: Board, ids: np.ndarray, corners_px: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Image directions (K,2) and (K,2) of the board's x and y axes, per metre, at each corner (the
    Jacobian of the board-to-image homography fitted to the detected corners)."""
    points = board.corners()[ids, :2]
    H, _ = cv2.findHomography(points, corners_px, 0)
    if H is None or not np.all(np.isfinite(H)):
        return None
    ph = np.hstack([points, np.ones((len(points), 1))])
    w = ph @ H[2]
    uv = (ph @ H[:2].T) / w[:, None]
    # d(uv)/d(xy) of the homography: (H[:2,:2] - uv h3[:2]) / w.
    jac = (H[None, :2, :2] - uv[:, :, None] * H[None, 2, :2][:, None, :]) / w[:, None, None]
    return jac[:, :, 0], jac[:, :, 1]


def refine_corners(gray: np.ndarray, board: Board, ids: np.ndarray, corners_px: np.ndarray,
                   settings: RefineSettings = RefineSettings()) -> Refined:
    """Fit the saddle model at every detected corner of one view.

    ``gray`` is (H,W) float linear luminance (:func:`linear_gray`); ``ids`` (K,) and ``corners_px`` (K,2)
    are the detector's output for the view. Needs >= 4 corners (a homography gives the grid directions).
    """
    corners_px = np.asarray(corners_px, dtype=np.float64)
    keep = Refined(corners_px=corners_px.copy(), refined=np.zeros(len(corners_px), bool))
    if len(ids) < 4:
        return keep
    frames = _grid_frames(board, np.asarray(ids), corners_px)
    if frames is None:
        return keep
    dx, dy = frames
    dirs = np.stack([dx, dy], axis=1) * board.square_length_m        # (K, 2 lines, 2): one square along each
    step = np.linalg.norm(dirs, axis=2)
    unit = dirs / step[..., None]
    sine = np.abs(unit[:, 0, 0] * unit[:, 1, 1] - unit[:, 0, 1] * unit[:, 1, 0])
    margin = 0.5 * (board.square_length_m - board.marker_length_m) / board.square_length_m
    # The markers of the white squares beside line i sit one margin along the other line's direction.
    band = margin * step[:, ::-1] * sine[:, None] - settings.band_margin_px
    reach = settings.reach * step
    usable = np.all(band >= settings.min_band_px, axis=1)
    if not usable.any():
        return keep
    idx = np.flatnonzero(usable)
    out = keep.corners_px.copy()
    fitted, ok = _fit(gray, corners_px[idx], unit[idx], band[idx], reach[idx], settings)
    out[idx[ok]] = fitted[ok]
    refined = np.zeros(len(corners_px), bool)
    refined[idx[ok]] = True
    return Refined(corners_px=out, refined=refined)


def _pixels(gray: np.ndarray, start: np.ndarray, unit: np.ndarray, band: np.ndarray,
            reach: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel centres (K,P,2), values (K,P) and mask (K,P) of the two bands around each corner.

    ``unit`` (K,2,2) are the grid lines' directions, ``band`` and ``reach`` (K,2) each band's half-width
    across and half-length along its line. P is the view's largest band pixel count; shorter lists are
    padded with mask False.
    """
    r = int(math.ceil(float(reach.max()))) + 1
    span = np.arange(-r, r + 1, dtype=np.float32)
    ox, oy = np.meshgrid(span, span, indexing="xy")
    base = np.round(start).astype(np.float32)
    px, py = base[:, 0, None] + ox.reshape(1, -1), base[:, 1, None] + oy.reshape(1, -1)
    rx, ry = px - start[:, 0, None].astype(np.float32), py - start[:, 1, None].astype(np.float32)
    h, w = gray.shape
    mask = (px >= 0) & (px < w) & (py >= 0) & (py < h)
    in_band = np.zeros_like(mask)
    for i in range(2):
        ux, uy = unit[:, i, 0, None].astype(np.float32), unit[:, i, 1, None].astype(np.float32)
        in_band |= ((np.abs(rx * ux + ry * uy) <= reach[:, i, None])
                    & (np.abs(ry * ux - rx * uy) <= band[:, i, None]))
    mask &= in_band
    count = mask.sum(axis=1)
    rows, cols = np.nonzero(mask)
    slot = np.arange(len(rows)) - np.repeat(np.cumsum(count) - count, count)
    size = max(int(count.max()), 1)
    xy = np.zeros((len(start), size, 2))
    xy[rows, slot, 0], xy[rows, slot, 1] = px[rows, cols], py[rows, cols]
    valid = np.zeros((len(start), size), bool)
    valid[rows, slot] = True
    values = gray[xy[..., 1].astype(int), xy[..., 0].astype(int)].astype(np.float64)
    return xy, values, valid


def _fit(gray: np.ndarray, start: np.ndarray, unit: np.ndarray, band: np.ndarray,
         reach: np.ndarray, settings: RefineSettings) -> tuple[np.ndarray, np.ndarray]:
    """Batched Levenberg-Marquardt over K corners: (K,2) fitted corners and (K,) bool accepted."""
    xy, values, mask = _pixels(gray, start, unit, band, reach)
    xy -= start[:, None, :]                                      # pixel offsets from the detector's corner
    weight = mask.astype(np.float64)
    k = len(start)
    params = np.zeros((k, _N_PARAMS))
    params[:, 2:4] = np.arctan2(unit[..., 1], unit[..., 0])
    params[:, 6] = 1.0
    params[:, 4:6] = _linear_part(xy, values, weight, params)
    lam = np.full(k, _DAMPING)
    converged = np.zeros(k, bool)
    cost = _cost(xy, values, weight, params)
    for _ in range(ITERATIONS):
        r, J = _residuals(xy, values, weight, params, jacobian=True)
        Jt = J.transpose(0, 2, 1)
        JtJ = Jt @ J
        Jtr = (Jt @ r[..., None])[..., 0]
        system = JtJ + lam[:, None, None] * (np.diagonal(JtJ, axis1=1, axis2=2)[:, :, None] + 1e-12) * _EYE
        try:
            step = np.linalg.solve(system, -Jtr[..., None])[..., 0]
        except np.linalg.LinAlgError:
            break
        trial = params + step
        trial[:, 6] = np.abs(trial[:, 6])
        new_cost = _cost(xy, values, weight, trial)
        better = np.isfinite(new_cost) & (new_cost < cost)
        params[better], cost[better] = trial[better], new_cost[better]
        lam = np.where(better, lam * 0.3, lam * 10.0)
        # A rejected step retries with more damping; a tiny one (taken or not) means the corner has settled.
        converged |= np.abs(step[:, :2]).max(axis=1) < _CONVERGED_PX
        if converged.all():
            break
    spread = np.where(mask, values, -np.inf).max(axis=1) - np.where(mask, values, np.inf).min(axis=1)
    ok = (np.all(np.isfinite(params), axis=1)
          & (np.linalg.norm(params[:, :2], axis=1) <= settings.max_shift_px)
          & (params[:, 6] > 0.02) & (params[:, 6] < 4.0)
          & (np.abs(params[:, 5]) > 0.2 * np.maximum(spread, 1e-6))
          & (mask.sum(axis=1) >= 20))
    return start + params[:, :2], ok


def _linear_part(xy, values, weight, params) -> np.ndarray:
    """Least-squares A, B (K,2) for the geometry in ``params`` and no shading."""
    trial = params.copy()
    trial[:, 4:6], trial[:, 7:9] = (0.0, 1.0), 0.0
    e = _residuals(xy, np.zeros_like(values), np.ones_like(weight), trial, jacobian=False)[0]
    w = weight
    s1, se, see = w.sum(1), (w * e).sum(1), (w * e * e).sum(1)
    sy, sey = (w * values).sum(1), (w * e * values).sum(1)
    det = s1 * see - se * se
    det = np.where(np.abs(det) < 1e-12, 1e-12, det)
    return np.column_stack([(see * sy - se * sey) / det, (s1 * sey - se * sy) / det])


def _cost(xy, values, weight, params) -> np.ndarray:
    r = _residuals(xy, values, weight, params, jacobian=False)[0]
    return np.sum(r * r, axis=1)


def _edge(d: np.ndarray, a: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A blurred step averaged over a pixel: value, d/d(distance), d/d(sigma), each shaped like ``d``.

    F(d) = integral over s in [-1/2, 1/2] of erf(a (d + s)), a = 1 / (sqrt(2) sigma): the Gaussian blur
    of the lens and the pixel's box, exact for an edge along a pixel row or column. With erf alone the
    fit would mistake the box for blur, which biases it by ~0.03 px when the edges are axis-aligned
    (every pixel then sees the edge at the same sub-pixel phase).
    """
    hi, lo = d + 0.5, d - 0.5
    erf_hi, erf_lo = erf(a * hi), erf(a * lo)
    exp_hi, exp_lo = np.exp(-((a * hi) ** 2)), np.exp(-((a * lo) ** 2))
    value = hi * erf_hi - lo * erf_lo + (exp_hi - exp_lo) / (a * _SQRT_PI)
    return value, erf_hi - erf_lo, (exp_hi - exp_lo) / (a * sigma * _SQRT_PI)


def _residuals(xy, values, weight, params, jacobian: bool):
    """Weighted residuals (K,P) and, if asked, their Jacobian (K,P,9).

    ``xy`` are pixel offsets from the detector's corner; ``params`` (K,9) are (cx, cy) the corner in those
    offsets, phi1, phi2 the lines' angles, A, B the levels, sigma the blur and gx, gy a linear shading
    across the board (light falloff, the lamp's gradient), which would otherwise pull every corner of a
    view the same way: model = (A + B e1 e2) (1 + gx x + gy y).
    """
    cx, cy = params[:, 0, None], params[:, 1, None]
    A, B, sigma = params[:, 4, None], params[:, 5, None], params[:, 6, None]
    gx, gy = params[:, 7, None], params[:, 8, None]
    x, y = xy[..., 0], xy[..., 1]
    rx, ry = x - cx, y - cy
    cos1, sin1 = np.cos(params[:, 2, None]), np.sin(params[:, 2, None])
    cos2, sin2 = np.cos(params[:, 3, None]), np.sin(params[:, 3, None])
    d1, d2 = ry * cos1 - rx * sin1, ry * cos2 - rx * sin2       # signed distances to the two lines
    a = 1.0 / (_SQRT2 * sigma)
    (e1, g1, s1), (e2, g2, s2) = _edge(d1, a, sigma), _edge(d2, a, sigma)
    shade = 1.0 + gx * x + gy * y
    level = A + B * e1 * e2
    r = weight * (level * shade - values)
    if not jacobian:
        return r, None
    de1, de2 = B * g1 * e2 * shade, B * e1 * g2 * shade
    J = np.empty(r.shape + (_N_PARAMS,))
    J[..., 0] = de1 * sin1 + de2 * sin2
    J[..., 1] = -(de1 * cos1 + de2 * cos2)
    J[..., 2] = -de1 * (rx * cos1 + ry * sin1)
    J[..., 3] = -de2 * (rx * cos2 + ry * sin2)
    J[..., 4] = shade
    J[..., 5] = e1 * e2 * shade
    J[..., 6] = B * shade * (s1 * e2 + e1 * s2)
    J[..., 7] = level * x
    J[..., 8] = level * y
    return r, J * weight[..., None]
