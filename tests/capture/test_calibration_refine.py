"""Edge-model corner refinement: analytic saddles, rendered ChArUco views, and its fallbacks."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from capture.calibration.board import Board
from capture.calibration.detect import detect_camera
from capture.calibration.refine import linear_gray, refine_corners
from capture.demosaic import demosaic, linear_to_srgb8
from gsdata.media.srgb import srgb_to_linear
from synth.boards import BoardSpec, render_board_views
from synth.cameras import rig_cameras
from synth.sensor import SensorModel, mosaic_rggb

SPEC = BoardSpec()
SUPERSAMPLE = 16


def _checker(size: int, centre: np.ndarray, angles_deg: tuple[float, float], blur_px: float) -> np.ndarray:
    """(size,size) float32 chessboard saddle through ``centre`` (pixel-centre convention), blurred by a
    Gaussian PSF of ``blur_px`` and area-sampled."""
    g = (np.arange(size * SUPERSAMPLE) + 0.5) / SUPERSAMPLE - 0.5
    x, y = np.meshgrid(g, g)
    sides = []
    for angle in np.radians(angles_deg):
        sides.append((y - centre[1]) * math.cos(angle) - (x - centre[0]) * math.sin(angle))
    fine = np.where(sides[0] * sides[1] > 0, 0.8, 0.03).astype(np.float32)
    # The lens blurs before the pixels integrate: blur the fine image, then box-average it.
    fine = cv2.GaussianBlur(fine, (0, 0), blur_px * SUPERSAMPLE)
    return cv2.resize(fine, (size, size), interpolation=cv2.INTER_AREA)


def _refine_one(image: np.ndarray, corner: np.ndarray, angles_deg: tuple[float, float], square_px: float):
    """Refine one analytic corner, giving the refiner its grid through four neighbours on the two lines."""
    board = Board(squares=(3, 3), square_length_m=0.04, marker_length_m=0.03)
    points = board.corners()[:, :2]                      # 2x2 interior corners, ids 0..3
    u = np.array([math.cos(math.radians(angles_deg[0])), math.sin(math.radians(angles_deg[0]))])
    v = np.array([math.cos(math.radians(angles_deg[1])), math.sin(math.radians(angles_deg[1]))])
    origin = corner - (points[0, 0] * u + points[0, 1] * v) * square_px / 0.04
    image_points = origin + (points[:, :1] * u + points[:, 1:] * v) * square_px / 0.04
    return refine_corners(image, board, np.arange(4), image_points)


@pytest.mark.parametrize("angles", [(0.0, 90.0), (17.0, 101.0), (-30.0, 35.0), (80.0, 200.0)])
def test_an_analytic_saddle_is_found_to_a_hundredth_of_a_pixel(angles):
    rng = np.random.default_rng(3)
    for _ in range(6):
        # Sub-pixel positions halfway between fine samples, where _checker's point-sampled step is exact.
        truth = 39.5 + rng.integers(0, SUPERSAMPLE, 2) / SUPERSAMPLE
        image = _checker(81, truth, angles, blur_px=0.7)
        image = image + rng.normal(0.0, 0.005, image.shape).astype(np.float32)
        start = truth + rng.uniform(-0.3, 0.3, 2)
        refined = _refine_one(image, start, angles, square_px=48.0)
        assert refined.refined[0]
        assert np.linalg.norm(refined.corners_px[0] - truth) < 0.012


@pytest.fixture(scope="module")
def views():
    """Rendered, mosaicked, noisy and demosaicked board views of two cameras, as 8-bit sRGB."""
    cameras = rig_cameras(4, seed=0)[:2]
    capture = render_board_views(SPEC, cameras, n_poses=8, seed=5)
    rng = np.random.default_rng(5)
    sensor = SensorModel()
    out = []
    for view in capture.views:
        if view.facing_deg >= 60.0:
            continue
        bayer = mosaic_rggb(np.clip(view.image, 0.0, 1.0), rng, sensor=sensor)
        linear = demosaic(bayer, "RGGB", sensor.black_level, sensor.white_level)
        out.append((linear_to_srgb8(linear), dict(zip(view.corner_ids.tolist(), view.corners_px))))
    return out


def test_refined_corners_beat_the_detectors_on_rendered_views(views):
    before, after, refined, total = [], [], 0, 0
    for image, truth in views:
        plain = detect_camera("cam", [image], SPEC, 8, refine=False).detections
        fitted = detect_camera("cam", [image], SPEC, 8, refine=True)
        if not plain:
            continue
        (d0,), (d1,) = plain, fitted.detections
        assert np.array_equal(d0.ids, d1.ids)
        t = np.array([truth[i] for i in d0.ids.tolist()])
        before.append(d0.corners_px - t)
        after.append(d1.corners_px - t)
        refined, total = refined + fitted.corners_refined, total + fitted.corners_found
    rms = [float(np.sqrt(np.mean(np.sum(np.concatenate(e) ** 2, axis=1)))) for e in (before, after)]
    assert len(before) >= 6
    assert refined >= 0.95 * total
    # Measured: ~0.12 px for CharucoDetector's corners, ~0.01-0.02 px refined.
    assert rms[1] < 0.04 and rms[1] < 0.35 * rms[0]


def test_fit_is_made_in_linear_light():
    srgb = np.arange(256, dtype=np.uint8).reshape(16, 16)
    assert np.allclose(linear_gray(srgb), srgb_to_linear(srgb / 255.0), atol=1e-6)
    rgb = np.dstack([srgb] * 3)
    assert np.allclose(linear_gray(rgb), linear_gray(srgb), atol=1e-5)
    assert linear_gray(np.full((4, 4, 3), 2.0, np.float32)).max() == pytest.approx(1.0)


def test_corners_without_an_edge_keep_the_detectors_position():
    flat = np.full((81, 81), 0.4, np.float32)
    start = np.array([40.3, 39.8])
    refined = _refine_one(flat, start, (0.0, 90.0), square_px=48.0)
    assert not refined.refined.any()
    assert np.allclose(refined.corners_px[0], start)


def test_squares_too_small_for_a_band_are_left_alone():
    image = _checker(41, np.array([20.0, 20.0]), (0.0, 90.0), blur_px=0.7)
    start = np.array([20.2, 19.9])
    # 12 px squares leave a 1.5 px white margin: less than the band the fit needs.
    refined = _refine_one(image, start, (0.0, 90.0), square_px=12.0)
    assert not refined.refined.any()
    assert np.allclose(refined.corners_px[0], start)


def test_a_start_far_from_any_saddle_is_not_moved_there():
    truth = np.array([40.0, 40.0])
    image = _checker(81, truth, (0.0, 90.0), blur_px=0.7)
    start = truth + np.array([3.0, -2.5])
    refined = _refine_one(image, start, (0.0, 90.0), square_px=48.0)
    # Either the fit is rejected (it would move more than max_shift_px) or it stays near its start.
    assert not refined.refined[0] or np.linalg.norm(refined.corners_px[0] - start) <= 1.0
