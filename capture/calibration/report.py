"""The calibration report: per-camera reprojection statistics, rounds, held-out validation, as JSON."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from capture.calibration.bundle import RoundStats
from capture.calibration.validate import HeldOut
from gsdata import schema

PERCENTILES = (50, 90, 95, 99)


@dataclass(frozen=True)
class CameraReport:
    """One camera's fit."""

    serial: str
    views_used: int
    """Board frames this camera contributed to the joint fit."""
    oblique_views_dropped: int
    corners_used: int
    """Corners kept after outlier rejection."""
    corners_rejected: int
    rms_px: float
    """RMS reprojection error (norm) of the kept corners after the bundle adjustment."""
    residual_percentiles_px: dict[str, float]
    """p50, p90, p95, p99 and max of the kept corners' reprojection error norms."""
    single_camera_rms_px: float
    """RMS of the camera's own cv2.calibrateCamera fit (before the joint adjustment)."""
    corners_refined_fraction: float = float("nan")
    """Fraction of the detected corners (all views) whose edge-model refinement was kept; nan when off."""


@dataclass(frozen=True)
class CalibrationReport:
    """Everything a person or a later step wants to know about a calibration."""

    cameras: tuple[CameraReport, ...]
    rms_px: float
    """RMS reprojection error of all kept corners."""
    noise_estimate_px: float
    """Per-axis corner noise implied by the fit: sqrt(sum of squared residuals / (residuals - parameters))."""
    rounds: tuple[RoundStats, ...]
    reference_frame: int
    """Board frame that defines the world frame (see capture.calibration.extrinsics)."""
    frames_used: tuple[int, ...]
    held_out: HeldOut
    distortion: str

    def to_dict(self) -> dict[str, Any]:
        return _finite(dataclasses.asdict(self))

    def write(self, path: Path) -> None:
        """Validate against schemas/calibration-report.v1.json and write atomically (with the "schema" field)."""
        schema.write(Path(path), "calibration-report", self.to_dict())


def _finite(value: Any) -> Any:
    """JSON has no NaN or infinity: write them as null."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def residual_percentiles(norms: np.ndarray) -> dict[str, float]:
    """Percentiles and max of error norms (N,); nan for an empty array."""
    if len(norms) == 0:
        return {**{f"p{p}": float("nan") for p in PERCENTILES}, "max": float("nan")}
    return {**{f"p{p}": float(np.percentile(norms, p)) for p in PERCENTILES}, "max": float(norms.max())}
