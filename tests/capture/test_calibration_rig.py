"""Calibrate the synthetic rig (4 and 8 cameras) from mosaicked, noisy, demosaicked board views."""

from __future__ import annotations

import json
import logging
import math

import cv2
import numpy as np
import pytest

from capture.calibration import CalibrationConfig, write_pictures
from capture.calibration.calibrate import calibrate
from capture.calibration.extrinsics import average_poses
from capture.demosaic import demosaic
from synth.boards import BoardSpec, render_board_views
from synth.cameras import rig_cameras
from synth.sensor import SensorModel, mosaic_rggb

log = logging.getLogger(__name__)
SPEC = BoardSpec()


def _capture(n_cameras: int, n_poses: int, seed: int):
    cameras = rig_cameras(n_cameras, seed=0)
    capture = render_board_views(SPEC, cameras, n_poses=n_poses, seed=seed)
    rng = np.random.default_rng(seed)
    sensor = SensorModel()
    images = {c.serial: [None] * n_poses for c in cameras}
    for view in capture.views:
        bayer = mosaic_rggb(np.clip(view.image, 0.0, 1.0), rng, sensor=sensor)
        images[view.serial][view.pose_index] = demosaic(bayer, "RGGB", sensor.black_level, sensor.white_level)
    return cameras, capture, images


def _errors(calibration, cameras, capture) -> dict[str, float]:
    """Errors against the truth after the rigid world alignment that best matches the camera rotations."""
    truth = {c.serial: c for c in cameras}
    aligns = []
    for serial, camera in truth.items():
        M = np.eye(4)
        M[:3, :3] = camera.rotation.T @ calibration.cameras[serial].world_2_cam.rotation
        aligns.append(M)
    R = average_poses(aligns, [1.0] * len(aligns))[:3, :3]
    t = np.mean([truth[s].centre - R @ calibration.cameras[s].centre for s in truth], axis=0)
    rotation, centre, focal, principal = [], [], [], []
    for serial, true in truth.items():
        est = calibration.cameras[serial]
        dR = est.world_2_cam.rotation @ R.T @ true.rotation.T
        rotation.append(math.degrees(math.acos(np.clip((np.trace(dR) - 1) / 2, -1, 1))))
        centre.append(1000 * np.linalg.norm(R @ est.centre + t - true.centre))
        focal.append(100 * max(abs(est.K[0, 0] / true.K[0, 0] - 1), abs(est.K[1, 1] / true.K[1, 1] - 1)))
        principal.append(float(np.linalg.norm(est.K[:2, 2] - true.K[:2, 2])))
    # Detector error against the true corners, over the corners the bundle adjustment kept.
    true_px = {(v.serial, v.pose_index, int(i)): p for v in capture.views for i, p in zip(v.corner_ids, v.corners_px)}
    noise = []
    for serial, used in calibration.corners.items():
        for frame, i, detected in zip(used.frames, used.ids, used.detected_px, strict=True):
            noise.append(np.linalg.norm(detected - true_px[(serial, int(frame), int(i))]))
    noise = np.array(noise)
    return {"rms_px": calibration.report.rms_px, "held_out_rms_px": calibration.held_out.rms_px,
            "corner_noise_rms_px": float(np.sqrt(np.mean(noise**2))), "corner_noise_median_px": float(np.median(noise)),
            "rotation_max_deg": max(rotation), "centre_max_mm": max(centre), "focal_max_pct": max(focal),
            "principal_max_px": max(principal)}


@pytest.fixture(scope="module", params=[(4, 16, 3), (8, 20, 3)], ids=["4cams", "8cams"])
def calibrated(request):
    n_cameras, n_poses, seed = request.param
    cameras, capture, images = _capture(n_cameras, n_poses, seed)
    calibration = calibrate(images, SPEC, CalibrationConfig())
    errors = _errors(calibration, cameras, capture)
    log.warning("synthetic rig, %d cameras, %d board poses: %s", n_cameras, n_poses,
                json.dumps({k: round(v, 4) for k, v in errors.items()}))
    return cameras, calibration, errors


def test_reprojection_rms_matches_the_corner_noise(calibrated):
    _, calibration, errors = calibrated
    # The fit absorbs a few degrees of freedom: its RMS sits just below the detector's true error.
    assert abs(errors["rms_px"] - errors["corner_noise_rms_px"]) < 0.10 * errors["corner_noise_rms_px"]
    assert errors["held_out_rms_px"] < 1.3 * errors["corner_noise_rms_px"]
    assert calibration.report.noise_estimate_px < errors["corner_noise_rms_px"]


def test_cameras_match_the_truth_after_a_rigid_alignment(calibrated):
    _, _, errors = calibrated
    # The goals, met with only 16 / 20 board poses (measured: 0.021 / 0.033 deg, 0.25 / 0.11 mm,
    # 0.029 / 0.020 %, principal point 0.44 / 0.68 px).
    assert errors["rotation_max_deg"] < 0.05
    assert errors["centre_max_mm"] < 0.5
    assert errors["focal_max_pct"] < 0.1
    assert errors["principal_max_px"] < 1.5


def test_report_covers_every_camera_and_serialises(calibrated, tmp_path):
    cameras, calibration, _ = calibrated
    report = calibration.report
    assert [c.serial for c in report.cameras] == [c.serial for c in cameras]
    for camera in report.cameras:
        assert camera.views_used >= 4 and camera.corners_used > 50
        p = camera.residual_percentiles_px
        assert p["p50"] <= p["p90"] <= p["p99"] <= p["max"]
    assert report.held_out.frames and report.held_out.corners > 0
    assert report.reference_frame == 0 and report.reference_frame not in report.held_out.frames
    path = tmp_path / "report.json"
    report.write(path)
    doc = json.loads(path.read_text())
    assert doc["cameras"][0]["serial"] == cameras[0].serial and doc["rms_px"] == pytest.approx(report.rms_px)


def test_pictures_are_written_as_png(calibrated, tmp_path):
    _, calibration, _ = calibrated
    paths = write_pictures(calibration, tmp_path)
    for path in paths:
        image = cv2.imread(str(path))
        assert image is not None and image.shape[0] > 200 and image.std() > 5
