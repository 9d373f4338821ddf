"""Validation on held-out board frames: cameras fixed, only each held-out board pose is fitted."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

from capture.calibration.board import Board
from capture.calibration.config import CalibrationConfig
from capture.calibration.detect import Detection
from capture.calibration.extrinsics import average_poses
from capture.calibration.intrinsics import obliquity_deg, spans_two_lines
from gsdata.geometry.camera import CalibratedCamera
from gsdata.geometry.rotation import rodrigues, rotation_to_rvec


@dataclass(frozen=True)
class HeldOutCamera:
    serial: str
    views: int
    corners: int
    rejected: int
    """Corners beyond the calibration's last outlier threshold (left out of rms_px)."""
    rms_px: float
    """RMS reprojection error of the kept corners (nan without views)."""


@dataclass(frozen=True)
class HeldOut:
    """Reprojection error on board frames the fit never saw."""

    frames: tuple[int, ...]
    """Board frames held out (and seen well enough by at least one camera)."""
    corners: int
    rejected: int
    rms_px: float
    """Over all kept held-out corners (nan when nothing was held out)."""
    cameras: tuple[HeldOutCamera, ...]


def _pnp(detection: Detection, camera: CalibratedCamera, board: Board) -> np.ndarray:
    ok, rvec, tvec = cv2.solvePnP(board.corners()[detection.ids], detection.corners_px, camera.K, camera.dist,
                                  flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return np.full((4, 4), np.nan)
    rvec, tvec = cv2.solvePnPRefineLM(board.corners()[detection.ids], detection.corners_px, camera.K, camera.dist,
                                      rvec, tvec)
    out = np.eye(4)
    out[:3, :3] = cv2.Rodrigues(rvec)[0]
    out[:3, 3] = tvec.ravel()
    return out


def fit_board_pose(views: list[tuple[CalibratedCamera, Detection]], initial: np.ndarray, board: Board,
                   config: CalibrationConfig) -> np.ndarray:
    """world_from_board (4,4) minimising the reprojection error in every given view, cameras fixed."""
    corners = board.corners()

    def residuals(x: np.ndarray) -> np.ndarray:
        R = rodrigues(x[:3])[0]
        out = []
        for camera, detection in views:
            world = corners[detection.ids] @ R.T + x[3:]
            out.append((camera.project(world) - detection.corners_px).ravel())
        return np.concatenate(out)

    x0 = np.concatenate([rotation_to_rvec(initial[:3, :3]), initial[:3, 3]])
    x = least_squares(residuals, x0, loss=config.robust_loss, f_scale=config.loss_scale_px, x_scale="jac").x
    out = np.eye(4)
    out[:3, :3] = rodrigues(x[:3])[0]
    out[:3, 3] = x[3:]
    return out


def validate_held_out(frames: list[int], detections: Mapping[str, list[Detection]],
                      cameras: Mapping[str, CalibratedCamera], threshold_px: float,
                      config: CalibrationConfig) -> HeldOut:
    """Fit each held-out frame's board pose with the cameras fixed and measure every camera's error."""
    board = config.board
    errors: dict[str, list[np.ndarray]] = {serial: [] for serial in cameras}
    view_counts = dict.fromkeys(cameras, 0)
    used_frames = []
    for frame in frames:
        views, guesses = [], []
        for serial, camera in cameras.items():
            for detection in detections.get(serial, []):
                if detection.frame != frame or not spans_two_lines(detection.ids, board):
                    continue
                cam_from_board = _pnp(detection, camera, board)
                square = obliquity_deg(cam_from_board, board) <= config.max_obliquity_deg
                if np.all(np.isfinite(cam_from_board)) and square:
                    views.append((camera, detection))
                    guesses.append(np.linalg.inv(camera.world_2_cam.matrix) @ cam_from_board)
        if not views:
            continue
        used_frames.append(frame)
        world_from_board = fit_board_pose(views, average_poses(guesses, [1.0] * len(guesses)), board, config)
        for camera, detection in views:
            serial = detection.serial
            predicted = camera.project(board.corners()[detection.ids] @ world_from_board[:3, :3].T
                                       + world_from_board[:3, 3])
            errors[serial].append(np.linalg.norm(predicted - detection.corners_px, axis=1))
            view_counts[serial] += 1
    per_camera, kept_all, rejected_all = [], [], 0
    for serial in cameras:
        norms = np.concatenate(errors[serial]) if errors[serial] else np.zeros(0)
        kept = norms[norms <= threshold_px]
        kept_all.append(kept)
        rejected_all += len(norms) - len(kept)
        per_camera.append(HeldOutCamera(serial=serial, views=view_counts[serial], corners=len(norms),
                                        rejected=len(norms) - len(kept),
                                        rms_px=float(np.sqrt(np.mean(kept**2))) if len(kept) else float("nan")))
    kept = np.concatenate(kept_all)
    return HeldOut(frames=tuple(used_frames), corners=int(sum(c.corners for c in per_camera)), rejected=rejected_all,
                   rms_px=float(np.sqrt(np.mean(kept**2))) if len(kept) else float("nan"), cameras=tuple(per_camera))
