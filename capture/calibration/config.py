"""The calibration's settings: one frozen dataclass, defaults that work on the synthetic rig."""

from __future__ import annotations

from dataclasses import dataclass, field

from capture.calibration.board import Board
from capture.calibration.errors import CalibrationError
from gsdata.geometry.lens import COEFFICIENT_NAMES, DistortionModel

ROBUST_LOSSES = ("linear", "huber", "soft_l1", "cauchy", "arctan")


@dataclass(frozen=True)
class CalibrationConfig:
    """How `gsdata calibrate` turns ChArUco captures into cameras."""

    board: Board = field(default_factory=Board)
    """The ChArUco board that was filmed (squares, ArUco dictionary, square and marker length, legacy layout)."""
    distortion: DistortionModel = DistortionModel.OPENCV5
    """Lens model estimated for every camera."""
    fixed_coeffs: tuple[str, ...] = ("k3",)
    """Distortion coefficients of the model held at 0 (names from k1, k2, p1, p2, k3, k4, k5, k6). Hold k3 with long
    lenses (it trades off against k1, k2 and the focal length); keep p1, p2 free (docs/tuning.md)."""
    refine_corners: bool = True
    """Move every detected corner to where a blurred-saddle model of its two edges, fitted in linear light
    over bands along the board's grid lines, puts it (capture.calibration.refine); off: the
    CharucoDetector's cornerSubPix positions."""
    min_corners_per_view: int = 8
    """Board corners a view needs (not all on one board row or column) to be used."""
    min_views_per_camera: int = 4
    """Usable views a camera needs for its intrinsics; fewer is an error naming the camera."""
    max_obliquity_deg: float = 60.0
    """Views whose board is seen more obliquely than this (angle between the board normal and the line of
    sight) are dropped: on the synthetic rig CharucoDetector's corner error grows from 0.12-0.16 px below 60 deg to
    0.37-0.69 px beyond."""
    robust_loss: str = "huber"
    """Robust loss of the bundle adjustment (and of the held-out board pose fits): linear, huber, soft_l1,
    cauchy or arctan."""
    loss_scale_px: float = 1.0
    """Residual (px) at which the robust loss stops being quadratic."""
    outlier_threshold_sigmas: float = 4.0
    """After each round, corners whose reprojection error exceeds this many robust standard deviations
    (per axis, from the median error) are dropped."""
    outlier_floor_px: float = 0.5
    """Never drop a corner whose reprojection error is below this, however small the noise."""
    outlier_rounds: int = 2
    """Rounds of outlier rejection, each followed by a new bundle adjustment."""
    held_out_fraction: float = 0.2
    """Fraction of board pose frames kept out of the fit and used to validate it with the cameras fixed."""
    max_iterations: int = 100
    """Levenberg-Marquardt iterations allowed per bundle adjustment round."""

    def __post_init__(self) -> None:
        if not isinstance(self.board, Board):
            object.__setattr__(self, "board", Board.of(self.board))
        if not isinstance(self.distortion, DistortionModel):
            try:
                object.__setattr__(self, "distortion", DistortionModel(self.distortion))
            except ValueError as error:
                names = ", ".join(m.value for m in DistortionModel)
                raise CalibrationError(f"calibration config: distortion {self.distortion!r} is not one of "
                                       f"{names}") from error
        unknown = [name for name in self.fixed_coeffs if name not in COEFFICIENT_NAMES]
        if unknown:
            raise CalibrationError(f"calibration config: fixed_coeffs {unknown} are not among "
                                   f"{', '.join(COEFFICIENT_NAMES)}")
        object.__setattr__(self, "fixed_coeffs", tuple(self.fixed_coeffs))
        checks = (
            ("robust_loss", self.robust_loss in ROBUST_LOSSES, f"one of {', '.join(ROBUST_LOSSES)}"),
            ("min_corners_per_view", self.min_corners_per_view >= 6, ">= 6"),
            ("min_views_per_camera", self.min_views_per_camera >= 3, ">= 3"),
            ("max_obliquity_deg", 0.0 < self.max_obliquity_deg <= 90.0, "in (0, 90]"),
            ("loss_scale_px", self.loss_scale_px > 0.0, "> 0"),
            ("outlier_threshold_sigmas", self.outlier_threshold_sigmas > 0.0, "> 0"),
            ("outlier_floor_px", self.outlier_floor_px >= 0.0, ">= 0"),
            ("outlier_rounds", self.outlier_rounds >= 0, ">= 0"),
            ("held_out_fraction", 0.0 <= self.held_out_fraction < 0.5, "in [0, 0.5)"),
            ("max_iterations", self.max_iterations >= 1, ">= 1"),
        )
        for name, ok, expected in checks:
            if not ok:
                raise CalibrationError(f"calibration config: {name} must be {expected}, got {getattr(self, name)!r}")
