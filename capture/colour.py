"""Per-camera colour correction from a view of a 24-patch ColorChecker.

Pipeline per camera: find the chart with OpenCV's mcc detector on an 8-bit sRGB rendering of the
frame, refine each patch's centre from the image, resolve which of the chart's four grid
symmetries puts Macbeth patch i at index i (by which one the reference colours explain best),
average the LINEAR image over each patch's inner window, and fit a 3x3 (NeRSemble-style) or
3x3 + offset correction in linear light that maps the camera's patch values to the chart's
reference values. Every camera is mapped to the same reference, so corrected cameras agree with
each other; the report gives CIEDE2000 errors to the reference and between cameras, before and
after.

Conventions: images are linear RGB float (H,W,3) in [0, 1]; a correction maps a camera's linear RGB
``x`` (row vector) to ``clip(x @ matrix.T + offset, 0, 1)``; NeRSemble's color_calibration.json
stores ``matrix`` alone ({serial: 3x3}, applied to linear RGB column vectors), so only the
"linear3x3" model can be written in their format.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, get_args

import cv2
import numpy as np
from scipy.stats import trim_mean
from skimage.color import deltaE_ciede2000, rgb2lab

from capture.colour_chart import CHART_COLUMNS, CHART_ROWS, macbeth_linear
from capture.demosaic import linear_to_srgb8
from gsdata.media.srgb import linear_to_srgb

logger = logging.getLogger(__name__)

Model = Literal["linear3x3", "affine3x3"]
MODELS: tuple[str, ...] = get_args(Model)
N_PATCHES = CHART_ROWS * CHART_COLUMNS
SATURATED = 0.98
"""A patch with any channel at or above this (linear) is clipped by the sensor: left out of fits."""
NEAR_BLACK = 0.004
"""A patch with any channel below this may be clipped at the black level (a camera's mixing can
push a channel of a saturated colour below zero, which the sensor records as 0): left out."""
SAMPLE_FRACTION = 0.55
"""Sampling window: pixels within this fraction of the patch half-side from its centre."""
TRIM = 0.1
"""Fraction of pixels cut from each end, per channel, before averaging a patch (robust mean)."""
MAX_FIT_DELTA_E = 12.0
"""Mean CIEDE2000 of the best orientation's linear fit above which the 'chart' is not a Macbeth."""
# A patch's side is 60-95 % of the grid pitch on the charts in use (ColorChecker Classic ~ 85 %).
_REFINE_SIDE = (0.6, 0.95)
_REFINE_REACH = 0.8
_REFINE_MAX_SHIFT = 0.25
_REFINE_SPLITS = 3


class ColourCalibrationError(ValueError):
    """A chart cannot be found or measured, or a fit or export request is not usable."""


@dataclass(frozen=True)
class ChartDetection:
    """One 24-patch chart found in one image, patches in the standard Macbeth (row by row) order."""

    patches: np.ndarray
    """(24,3) float64 robust mean linear RGB inside each patch's inner window."""
    centres_px: np.ndarray
    """(24,2) float64 patch centres, pixels (OpenCV convention: integer = pixel centre)."""
    confidence: float
    """In [0, 1]: how clearly the chosen orientation beats the next best (1 - best / second residual)."""
    patch_half_px: float
    """Median half-side of a patch in the image, pixels."""


@dataclass(frozen=True)
class ColourCorrection:
    """corrected = clip(observed @ matrix.T + offset, 0, 1) in linear light."""

    matrix: np.ndarray
    """(3,3) float64."""
    offset: np.ndarray
    """(3,) float64, zero for the linear model."""
    rms: float
    """Root mean square linear-light residual over the patches used in the fit."""
    model: str
    """"linear3x3" or "affine3x3"."""

    def apply(self, image: np.ndarray) -> np.ndarray:
        """Linear RGB (...,3) -> corrected linear RGB (...,3) float32, clipped to [0, 1]."""
        rgb = np.asarray(image, dtype=np.float32)
        if rgb.shape[-1:] != (3,):
            raise ColourCalibrationError(f"ColourCorrection.apply: expected (...,3) linear RGB, got {rgb.shape}")
        corrected = rgb @ self.matrix.T.astype(np.float32) + self.offset.astype(np.float32)
        return np.clip(corrected, 0.0, 1.0)


@dataclass(frozen=True)
class CameraColour:
    """One camera's chart, its correction and how far its patches are from the reference."""

    serial: str
    detection: ChartDetection
    correction: ColourCorrection
    delta_e_before: np.ndarray
    """(24,) CIEDE2000 of the raw patches against the reference."""
    delta_e_after: np.ndarray
    """(24,) CIEDE2000 of the corrected patches against the reference."""

    @property
    def corrected_patches(self) -> np.ndarray:
        """(24,3) the patches after the correction."""
        return self.correction.apply(self.detection.patches).astype(np.float64)


@dataclass(frozen=True)
class ChartFailure:
    """A camera whose chart could not be used, and why."""

    serial: str
    reason: str


@dataclass(frozen=True)
class ColourCalibration:
    """Every camera's colour correction towards one reference chart, and the cameras that failed."""

    model: str
    reference: np.ndarray
    """(24,3) linear RGB the cameras were mapped to."""
    cameras: tuple[CameraColour, ...]
    failures: tuple[ChartFailure, ...]
    delta_e_between_before: float | None
    """Mean over patches and camera pairs of the CIEDE2000 between raw patches; None below 2 cameras."""
    delta_e_between_after: float | None
    """The same after correction."""

    def camera(self, serial: str) -> CameraColour:
        for entry in self.cameras:
            if entry.serial == serial:
                return entry
        raise ColourCalibrationError(f"colour calibration: no camera {serial!r} "
                                     f"(have {', '.join(c.serial for c in self.cameras) or 'none'})")

    def to_nersemble_json(self) -> dict[str, list[list[float]]]:
        """NeRSemble's color_calibration.json: {serial: 3x3 matrix} applied to linear RGB."""
        if self.model != "linear3x3":
            raise ColourCalibrationError(f"NeRSemble's color_calibration.json holds a 3x3 matrix only; this "
                                         f"calibration uses {self.model!r} (refit with model='linear3x3')")
        return {c.serial: c.correction.matrix.tolist() for c in self.cameras}

    def to_json(self) -> dict[str, Any]:
        """Our color_calibration.json: per camera matrix, offset, model, rms and delta E before/after."""
        return {
            "model": self.model,
            "convention": "corrected = clip(rgb_linear @ matrix.T + offset, 0, 1)",
            "reference_linear_rgb": self.reference.tolist(),
            "cameras": {c.serial: {
                "matrix": c.correction.matrix.tolist(),
                "offset": c.correction.offset.tolist(),
                "model": c.correction.model,
                "rms": c.correction.rms,
                "confidence": c.detection.confidence,
                "delta_e_before_mean": float(c.delta_e_before.mean()),
                "delta_e_after_mean": float(c.delta_e_after.mean()),
                "delta_e_before": c.delta_e_before.tolist(),
                "delta_e_after": c.delta_e_after.tolist(),
            } for c in self.cameras},
            "failures": {f.serial: f.reason for f in self.failures},
            "delta_e_between_cameras": {"before": self.delta_e_between_before,
                                        "after": self.delta_e_between_after},
        }


def delta_e(rgb_a: np.ndarray, rgb_b: np.ndarray) -> np.ndarray:
    """CIEDE2000 between linear sRGB colours (N,3) and (N,3) -> (N,), via CIELAB (D65)."""
    a, b = np.asarray(rgb_a, dtype=np.float64), np.asarray(rgb_b, dtype=np.float64)
    if a.shape != b.shape or a.shape[-1:] != (3,):
        raise ColourCalibrationError(f"delta_e: expected two (...,3) arrays of one shape, got {a.shape}, {b.shape}")
    return deltaE_ciede2000(rgb2lab(linear_to_srgb(a)), rgb2lab(linear_to_srgb(b)))


def fit_weights(observed: np.ndarray) -> np.ndarray:
    """(N,3) observed linear patches -> (N,) weights: 0 where a channel is clipped high or at black, else 1."""
    observed = np.asarray(observed, dtype=np.float64)
    usable = (observed.max(axis=1) < SATURATED) & (observed.min(axis=1) >= NEAR_BLACK)
    return usable.astype(np.float64)


def fit_correction(observed: np.ndarray, reference: np.ndarray, model: Model = "affine3x3") -> ColourCorrection:
    """Weighted least squares in linear light: reference ~ observed @ M.T (+ offset).

    observed, reference: (N,3) linear RGB of the same N patches. Clipped and near-black observed
    patches get zero weight; at least 3 (linear) or 4 (affine) usable patches are needed.
    """
    if model not in MODELS:
        raise ColourCalibrationError(f"fit_correction: unknown model {model!r}, expected one of {MODELS}")
    obs, ref = np.asarray(observed, dtype=np.float64), np.asarray(reference, dtype=np.float64)
    if obs.ndim != 2 or obs.shape[1] != 3 or obs.shape != ref.shape:
        raise ColourCalibrationError(f"fit_correction: expected observed and reference of one (N,3) shape, "
                                     f"got {obs.shape} and {ref.shape}")
    weights = fit_weights(obs)
    affine = model == "affine3x3"
    design = np.column_stack([obs, np.ones(len(obs))]) if affine else obs
    used = weights > 0
    if used.sum() < design.shape[1]:
        raise ColourCalibrationError(f"fit_correction: {int(used.sum())} usable patches (not clipped, not black), "
                                     f"the {model} model needs {design.shape[1]}")
    root = np.sqrt(weights)[:, None]
    solution, *_ = np.linalg.lstsq(design * root, ref * root, rcond=None)
    matrix = solution[:3].T
    offset = solution[3] if affine else np.zeros(3)
    residual = (obs @ matrix.T + offset - ref)[used]
    return ColourCorrection(matrix=matrix, offset=offset, rms=float(np.sqrt(np.mean(residual**2))), model=model)


def _mcc_quads(image_linear: np.ndarray, name: str) -> np.ndarray:
    """(H,W,3) linear RGB -> mcc's patch quads (24,4,2) in its row-by-row order."""
    detector = cv2.mcc.CCheckerDetector_create()
    detector.setColorChartType(cv2.mcc.MCC24)
    bgr8 = cv2.cvtColor(linear_to_srgb8(image_linear), cv2.COLOR_RGB2BGR)
    if not detector.process(bgr8, 1):
        raise ColourCalibrationError(f"{name}: no 24-patch colour chart found (cv2.mcc found none)")
    quads = np.asarray(detector.getBestColorChecker().getColorCharts(), dtype=np.float64)
    if quads.shape != (4 * N_PATCHES, 2):
        raise ColourCalibrationError(f"{name}: cv2.mcc returned {quads.shape} patch corners, expected "
                                     f"({4 * N_PATCHES}, 2)")
    return quads.reshape(N_PATCHES, 4, 2)


def _half_side(quad: np.ndarray) -> float:
    """Half the mean side of a quad (4,2), pixels."""
    return 0.5 * float(np.linalg.norm(quad - np.roll(quad, 1, axis=0), axis=1).mean())


def _grid_pitch(centres: np.ndarray) -> float:
    """Median distance between neighbouring patch centres (24,2) of the 6x4 grid, pixels."""
    grid = centres.reshape(CHART_ROWS, CHART_COLUMNS, 2)
    steps = np.concatenate([np.linalg.norm(np.diff(grid, axis=1), axis=2).ravel(),
                            np.linalg.norm(np.diff(grid, axis=0), axis=2).ravel()])
    return float(np.median(steps))


def _refine_centre(srgb: np.ndarray, centre: np.ndarray, pitch: float,
                   half: float) -> tuple[np.ndarray, float]:
    """The centroid and half-side of the uniform square around ``centre`` in sRGB (H,W,3) float.

    mcc places patches from its own model of the chart's geometry, off by a few pixels on charts
    whose gaps differ from it; the patch itself (a flat colour on a contrasting surround) says
    where it is. The pixels nearest the patch's core colour are split off by Otsu thresholds on
    the colour distance, each split taken inside the previous near class (the surround can be
    close to a dark patch, the neighbours far), until the segment connected to the centre has
    the size of a patch (a side of _REFINE_SIDE of the grid ``pitch``). An implausible segment
    leaves mcc's estimate and its patch half-side ``half`` in place.
    """
    height, width = srgb.shape[:2]
    reach = int(np.ceil(_REFINE_REACH * pitch))
    cx, cy = int(round(centre[0])), int(round(centre[1]))
    if not (0 <= cx < width and 0 <= cy < height):
        return centre, half
    x0, x1 = max(cx - reach, 0), min(cx + reach + 1, width)
    y0, y1 = max(cy - reach, 0), min(cy + reach + 1, height)
    window = srgb[y0:y1, x0:x1]
    core_r = max(int(0.5 * half), 1)
    core = window[max(cy - y0 - core_r, 0):cy - y0 + core_r + 1, max(cx - x0 - core_r, 0):cx - x0 + core_r + 1]
    distance = np.linalg.norm(window - np.median(core.reshape(-1, 3), axis=0), axis=2)
    smallest, largest = (_REFINE_SIDE[0] * pitch) ** 2, (_REFINE_SIDE[1] * pitch) ** 2
    near = np.ones(distance.shape, dtype=bool)
    for _ in range(_REFINE_SPLITS):
        values = distance[near]
        scale = max(float(values.max()), 1e-6)
        levels = np.round(255.0 * values / scale).astype(np.uint8).reshape(-1, 1)
        threshold, _ = cv2.threshold(levels, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
        near &= distance <= threshold * scale / 255.0
        _, labels, stats, centroids = cv2.connectedComponentsWithStats(near.astype(np.uint8), connectivity=4)
        label = labels[cy - y0, cx - x0]
        if label == 0:
            return centre, half
        area = float(stats[label, cv2.CC_STAT_AREA])
        if area <= largest:
            break
    refined = centroids[label] + [x0, y0]
    plausible = smallest <= area <= largest and np.linalg.norm(refined - centre) <= _REFINE_MAX_SHIFT * pitch
    return (refined, 0.5 * float(np.sqrt(area))) if plausible else (centre, half)


def _sample_patch(image_linear: np.ndarray, centre: np.ndarray, half: float) -> np.ndarray:
    """Robust mean (3,) of linear (H,W,3) pixels within SAMPLE_FRACTION * half of ``centre``.

    A disc, so the window stays inside the square patch at any rotation of the chart.
    """
    radius = SAMPLE_FRACTION * half
    height, width = image_linear.shape[:2]
    x0, x1 = max(int(np.floor(centre[0] - radius)), 0), min(int(np.ceil(centre[0] + radius)) + 1, width)
    y0, y1 = max(int(np.floor(centre[1] - radius)), 0), min(int(np.ceil(centre[1] + radius)) + 1, height)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    inside = (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 <= radius**2
    pixels = image_linear[y0:y1, x0:x1][inside].astype(np.float64)
    if len(pixels) == 0:
        return np.full(3, np.nan)
    return trim_mean(pixels, TRIM, axis=0)


def grid_symmetries() -> tuple[np.ndarray, ...]:
    """The four index permutations (24,) of a 6x4 grid that keep it a 6x4 grid.

    Identity, 180-degree turn, left-right and top-bottom mirror: ``patches[p]`` re-reads a chart
    found in one of those orientations in the standard order.
    """
    grid = np.arange(N_PATCHES).reshape(CHART_ROWS, CHART_COLUMNS)
    return tuple(g.ravel() for g in (grid, grid[::-1, ::-1], grid[:, ::-1], grid[::-1, :]))


def orient_patches(patches: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Which grid symmetry makes patch i of ``patches`` (24,3) the reference's patch i (24,3).

    Each candidate order is scored by the mean CIEDE2000 left after the best linear 3x3 map onto
    the reference (a camera's response is close to such a map; a wrong order is not). Returns the
    permutation (24,), its residual and a confidence in [0, 1] (1 - best / second-best residual).
    """
    residuals = []
    for permutation in grid_symmetries():
        try:
            correction = fit_correction(patches[permutation], reference, model="linear3x3")
        except ColourCalibrationError:
            residuals.append(np.inf)
            continue
        residuals.append(float(delta_e(correction.apply(patches[permutation]), reference).mean()))
    order = np.argsort(residuals)
    best, second = residuals[order[0]], residuals[order[1]]
    confidence = float(np.clip(1.0 - best / second, 0.0, 1.0)) if np.isfinite(second) else 1.0
    return grid_symmetries()[order[0]], best, confidence


def detect_chart(image_linear: np.ndarray, name: str = "image",
                 reference: np.ndarray | None = None) -> ChartDetection:
    """Find the 24-patch chart in linear RGB (H,W,3) and measure its patches in Macbeth order.

    ``reference`` (24,3), the chart's linear colours (default: the ColorChecker Classic), decides
    the orientation. Raises ColourCalibrationError naming ``name`` when there is no usable chart.
    """
    image = np.asarray(image_linear, dtype=np.float32)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ColourCalibrationError(f"{name}: expected linear RGB of shape (H, W, 3), got {image.shape}")
    reference = macbeth_linear() if reference is None else np.asarray(reference, dtype=np.float64)
    quads = _mcc_quads(image, name)
    srgb = cv2.GaussianBlur(linear_to_srgb(image).astype(np.float32), (3, 3), 0)
    pitch = _grid_pitch(quads.mean(axis=1))
    refined = [_refine_centre(srgb, quad.mean(axis=0), pitch, _half_side(quad)) for quad in quads]
    centres = np.array([c for c, _ in refined])
    halves = np.array([h for _, h in refined])
    patches = np.array([_sample_patch(image, c, h) for c, h in refined])
    if not np.all(np.isfinite(patches)):
        raise ColourCalibrationError(f"{name}: chart found but some patches lie outside the image")
    permutation, residual, confidence = orient_patches(patches, reference)
    if not residual <= MAX_FIT_DELTA_E:
        raise ColourCalibrationError(f"{name}: the chart cv2.mcc found does not match the reference colours "
                                     f"(mean CIEDE2000 {residual:.1f} after the best 3x3 fit, expected "
                                     f"<= {MAX_FIT_DELTA_E})")
    return ChartDetection(patches=patches[permutation], centres_px=centres[permutation], confidence=confidence,
                          patch_half_px=float(np.median(halves)))


def _mean_pairwise_delta_e(patch_sets: list[np.ndarray]) -> float | None:
    """Mean over camera pairs and patches of CIEDE2000 between (24,3) patch sets; None below two."""
    pairs = list(itertools.combinations(patch_sets, 2))
    if not pairs:
        return None
    return float(np.mean([delta_e(a, b).mean() for a, b in pairs]))


def calibrate_camera(serial: str, image_linear: np.ndarray, reference: np.ndarray,
                     model: Model = "affine3x3") -> CameraColour:
    """Detect, fit and score one camera's chart view (H,W,3) against ``reference`` (24,3)."""
    detection = detect_chart(image_linear, name=f"camera {serial}", reference=reference)
    correction = fit_correction(detection.patches, reference, model=model)
    return CameraColour(serial=serial, detection=detection, correction=correction,
                        delta_e_before=delta_e(detection.patches, reference),
                        delta_e_after=delta_e(correction.apply(detection.patches), reference))


def calibrate_colours(images: Mapping[str, np.ndarray], model: Model = "affine3x3",
                      reference: np.ndarray | None = None) -> ColourCalibration:
    """Colour-correct every camera towards the chart's reference: {serial: linear (H,W,3)} -> calibration.

    A camera whose chart cannot be found or fitted is listed in ``failures`` with the reason; the
    others go on. ``reference`` (24,3) defaults to the ColorChecker Classic in linear sRGB (D65).
    """
    if model not in MODELS:
        raise ColourCalibrationError(f"calibrate_colours: unknown model {model!r}, expected one of {MODELS}")
    reference = macbeth_linear() if reference is None else np.asarray(reference, dtype=np.float64)
    if reference.shape != (N_PATCHES, 3):
        raise ColourCalibrationError(f"calibrate_colours: reference must be ({N_PATCHES}, 3), got {reference.shape}")
    cameras, failures = [], []
    for serial, image in images.items():
        try:
            cameras.append(calibrate_camera(serial, image, reference, model))
        except ColourCalibrationError as error:
            logger.warning("colour calibration: %s", error)
            failures.append(ChartFailure(serial=serial, reason=str(error)))
    return ColourCalibration(
        model=model, reference=reference, cameras=tuple(cameras), failures=tuple(failures),
        delta_e_between_before=_mean_pairwise_delta_e([c.detection.patches for c in cameras]),
        delta_e_between_after=_mean_pairwise_delta_e([c.corrected_patches for c in cameras]))
