"""The `gsdata calibrate --root DATA [--subject S]` stage: the calibrate step of the DAG."""

from __future__ import annotations

from capture.calibration.config import CalibrationConfig
from capture.calibration.steps import STEPS
from gsdata.registry import Stage

STAGE = Stage(name="calibrate", help="ChArUco multi-camera calibration of each subject's session: per-camera "
              "intrinsics and distortion, a pose graph, then a robust bundle adjustment of all cameras and board "
              "poses (metres), validated on held-out board poses; writes calibration/cameras.json, COLMAP "
              "(binary and text), NeRSemble and GaussianAvatars exports, a report and pictures.",
              config=CalibrationConfig, steps=STEPS)
