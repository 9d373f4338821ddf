"""The calibration report names its schema, so `gsdata validate` checks it instead of flagging it."""

from __future__ import annotations

import json
import math

import numpy as np

from capture.calibration.bundle import RoundStats
from capture.calibration.report import CalibrationReport, CameraReport, residual_percentiles
from capture.calibration.validate import HeldOut, HeldOutCamera
from gsdata import schema
from gsdata.validate import validate_root


def _report() -> CalibrationReport:
    camera = CameraReport(serial="cam0", views_used=12, oblique_views_dropped=1, corners_used=280, corners_rejected=2,
                          rms_px=0.02, residual_percentiles_px=residual_percentiles(np.array([0.01, 0.02, 0.05])),
                          single_camera_rms_px=0.03)
    rounds = (RoundStats(corners=282, rms_px=0.03, threshold_px=0.2, rejected=2, evaluations=9),
              RoundStats(corners=280, rms_px=0.02, threshold_px=math.inf, rejected=0, evaluations=4))
    held_out = HeldOut(frames=(), corners=0, rejected=0, rms_px=math.nan,
                       cameras=(HeldOutCamera(serial="cam0", views=0, corners=0, rejected=0, rms_px=math.nan),))
    return CalibrationReport(cameras=(camera,), rms_px=0.02, noise_estimate_px=0.015, rounds=rounds,
                             reference_frame=0, frames_used=(0, 1, 2), held_out=held_out, distortion="opencv5")


def test_the_report_validates_in_a_root(tmp_path):
    root = tmp_path / "data"
    path = root / "reports" / "calibrate" / "S1.calibration.json"
    path.parent.mkdir(parents=True)
    _report().write(path)
    doc = schema.read(path, "calibration-report")
    assert doc["schema"] == "gsdata/calibration-report@1"
    assert doc["rounds"][-1]["threshold_px"] is None and doc["held_out"]["rms_px"] is None
    found, _ = validate_root(root)
    assert [f for f in found if f[0] != "dataset.json"] == []
    broken = json.loads(path.read_text())
    del broken["cameras"][0]["rms_px"]
    path.write_text(json.dumps(broken))
    found, _ = validate_root(root)
    assert ("reports/calibrate/S1.calibration.json", "cameras.0.rms_px", "'rms_px' is a required property") in found
