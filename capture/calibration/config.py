"""The calibration's settings: one frozen dataclass, defaults that work on the synthetic rig."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum


from capture.calibration.board import Board
from capture.calibration.errors import CalibrationError

ROBUST_LOSSES = ("linear", "huber", "soft_l1", "cauchy", "arctan")
COEFFICIENT_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
_CV_FIX = {name: f"CALIB_FIX_{name.upper()}" for name in ("k1", "k2", "k3", "k4", "k5", "k6")}
"""Radial coefficient -> the name of OpenCV's flag that holds it (OpenCV is imported on use)."""


class DistortionModel(Enum):
    """Lens models, named as schemas/cameras.v1.json names them.

    Internally a camera always carries OpenCV's coefficient vector (k1, k2, p1, p2, k3[, k4, k5, k6]);
    the model says which entries are free and which are written to cameras.json.
    """

    NONE = "none"
    """Pinhole: no coefficients."""
    RADIAL3 = "radial3"
    """k1, k2, k3; no tangential terms. Written as [k1, k2, k3]."""
    OPENCV5 = "opencv5"
    """k1, k2, p1, p2, k3 (OpenCV's default). Written as all five."""
    OPENCV8 = "opencv8"
    """OpenCV's rational model k1, k2, p1, p2, k3, k4, k5, k6. Written as all eight."""

    @property
    def n_coeffs(self) -> int:
        """Length of the internal OpenCV coefficient vector."""
        return 8 if self is DistortionModel.OPENCV8 else 5

    def free(self, fixed: tuple[str, ...]) -> tuple[int, ...]:
        """Indices of the internal coefficient vector that calibration estimates (``fixed`` names held at 0)."""
        return tuple(i for i in self.written() if COEFFICIENT_NAMES[i] not in fixed)

    def written(self) -> tuple[int, ...]:
        """Indices of the internal vector that cameras.json stores for this model, in order."""
        return {DistortionModel.NONE: (), DistortionModel.RADIAL3: (0, 1, 4),
                DistortionModel.OPENCV5: (0, 1, 2, 3, 4), DistortionModel.OPENCV8: tuple(range(8))}[self]

    def cv_flags(self, fixed: tuple[str, ...]) -> int:
        """cv2.calibrateCamera flags that free exactly :meth:`free`."""
        import cv2

        free = {COEFFICIENT_NAMES[i] for i in self.free(fixed)}
        flags = cv2.CALIB_RATIONAL_MODEL if self is DistortionModel.OPENCV8 else 0
        if not {"p1", "p2"} & free:
            flags |= cv2.CALIB_ZERO_TANGENT_DIST
        for name, flag_name in _CV_FIX.items():
            flag = getattr(cv2, flag_name)
            if name not in free:
                flags |= flag
        return flags


@dataclass(frozen=True)
class CalibrationConfig:
    """How `gsdata calibrate` turns ChArUco captures into cameras."""

    board: Board = field(default_factory=Board)
    """The ChArUco board that was filmed (squares, ArUco dictionary, square and marker length, legacy layout)."""
    distortion: DistortionModel = DistortionModel.OPENCV5
    """Lens model estimated for every camera."""
    fixed_coeffs: tuple[str, ...] = ("k2", "k3", "p1", "p2")
    """Distortion coefficients of the model held at 0 (names from k1, k2, p1, p2, k3, k4, k5, k6). With long
    lenses (the rig's ~30 deg field of view, normalised radius <= 0.27) k2 and k3 move a corner by < 0.03 px
    and p1, p2 of 5e-4 by < 0.1 px, but they trade off against k1, the focal length and the principal
    point. Measured on the 4-camera synthetic rig (30 board poses): freeing k2, p1 and p2 raises the worst
    rotation error from 0.048 to 0.073 deg; with ideal Gaussian corners the worst principal point error
    goes from 1.8 to 4.5 px. The price of holding p1, p2 at 0 is a bias: with noise-free corners of lenses
    with |p| <= 5e-4 the worst camera is off by 1.4-1.9 px in principal point and 0.07-0.09 deg in rotation
    however many views (with p1, p2 free: exact). With ~0.08 px corner noise per axis, freeing them wins
    from about 160 board poses on (4 cameras, 6 seeds: worst rotation median 0.045 against 0.082 deg;
    at 240 poses 0.041 against 0.087): set fixed_coeffs = ["k2", "k3"] for long calibration takes."""
    min_corners_per_view: int = 8
    """Board corners a view needs (not all on one board row or column) to be used."""
    min_views_per_camera: int = 4
    """Usable views a camera needs for its intrinsics; fewer is an error naming the camera."""
    max_obliquity_deg: float = 60.0
    """Views whose board is seen more obliquely than this (angle between the board normal and the line of
    sight) are dropped: on the synthetic rig corner error grows from 0.12-0.16 px below 60 deg to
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
