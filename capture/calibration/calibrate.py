"""The calibration entry point: ChArUco images of every camera -> calibrated cameras, report, validation.

Pipeline: detect corners (detect) -> per-camera intrinsics and oblique-view removal (intrinsics) ->
initial poses from a pose graph over cameras and board frames (extrinsics) -> joint bundle adjustment
with a robust loss and outlier rounds (bundle) -> validation on held-out board frames (validate).
The world frame is the first seen board pose's, as extrinsics documents; units are the board's (metres).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from capture.calibration import exports
from capture.calibration.board import Board, BoardLike
from capture.calibration.bundle import BundleResult, Observations, RigState, bundle_adjust
from capture.calibration.config import CalibrationConfig
from capture.calibration.detect import CameraDetections, Image, detect_all
from capture.calibration.errors import BoardConfigError, TooFewDetectionsError
from capture.calibration.extrinsics import build_pose_graph
from capture.calibration.intrinsics import CameraIntrinsics, calibrate_intrinsics
from capture.calibration.points import TrackedPoints, board_points
from capture.calibration.report import CalibrationReport, CameraReport, residual_percentiles
from capture.calibration.validate import HeldOut, validate_held_out
from gsdata.geometry.camera import CalibratedCamera, opencv_pose
from gsdata.records.cameras import write_cameras_json

log = logging.getLogger(__name__)

MAX_SINGLE_CAMERA_RMS_PX = 3.0
"""A camera's own fit worse than this means the detected corners do not fit the configured board."""


@dataclass(frozen=True)
class UsedCorners:
    """One camera's corners kept by the bundle adjustment."""

    frames: np.ndarray
    """(N,) board frame of each corner."""
    ids: np.ndarray
    """(N,) corner id."""
    detected_px: np.ndarray
    """(N,2) detected position."""
    residuals_px: np.ndarray
    """(N,2) predicted - detected, after the adjustment."""


@dataclass(frozen=True)
class Calibration:
    """The result of :func:`calibrate`."""

    cameras: dict[str, CalibratedCamera]
    """serial -> calibrated camera, in the input's order."""
    report: CalibrationReport
    held_out: HeldOut
    world_from_board: dict[int, np.ndarray]
    """Board frame -> (4,4) board pose in the world, for the frames used in the fit."""
    corners: dict[str, UsedCorners]
    """serial -> the corners the fit kept, with their residuals."""
    board: Board

    def write_cameras_json(self, path: Path) -> None:
        write_cameras_json(path, self.cameras, {c.serial: c.rms_px for c in self.report.cameras})

    def points(self) -> TrackedPoints:
        """The board corners kept in two or more cameras, placed by the fitted board poses, with their tracks."""
        return board_points(self.cameras, self.world_from_board, self.board.corners(),
                            {s: (c.frames, c.ids, c.detected_px) for s, c in self.corners.items()})

    def write_colmap(self, folder: Path, binary: bool = True) -> None:
        exports.write_colmap(folder, self.cameras, binary=binary, points=self.points())

    def write_nersemble(self, path: Path) -> None:
        exports.write_nersemble(path, self.cameras)

    def write_transforms(self, folder: Path, splits: Mapping[str, Sequence[str]] | None = None,
                         timesteps: Sequence[int] = (0,)) -> list[Path]:
        return exports.write_transforms(folder, self.cameras, splits=splits, timesteps=timesteps)


def _check_detections(found: Mapping[str, CameraDetections], board: Board, config: CalibrationConfig) -> None:
    """Turn 'nothing detected' into the error that names its likely cause and the cameras."""
    blind = [s for s, d in found.items() if not d.detections]
    if not blind:
        return
    if all(found[s].markers_seen == 0 for s in found):
        raise BoardConfigError(f"camera(s) {', '.join(found)}: no ArUco marker of {board.dictionary} found in any "
                               f"board image: check the board config's dictionary")
    markers = [s for s in blind if found[s].markers_seen > 0]
    if markers and len(blind) == len(found):
        raise BoardConfigError(f"camera(s) {', '.join(markers)}: ArUco markers found but no {board.squares[0]}x"
                               f"{board.squares[1]} board corners: check the board config's squares and "
                               f"legacy_pattern")
    serial = blind[0]
    raise TooFewDetectionsError(f"camera {serial}: no board view with >= {config.min_corners_per_view} corners in "
                                f"{found[serial].images} images")


def split_frames(frames: Sequence[int], fraction: float) -> tuple[list[int], list[int]]:
    """(fit frames, held-out frames): every k-th frame held out, the first frame (world reference) never."""
    frames = sorted(frames)
    n_held = int(fraction * len(frames))
    if n_held == 0:
        return frames, []
    candidates = frames[1:]
    picks = {candidates[int((i + 0.5) * len(candidates) / n_held)] for i in range(n_held)}
    return [f for f in frames if f not in picks], sorted(picks)


def _check_board_fit(intrinsics: Mapping[str, CameraIntrinsics]) -> None:
    bad = [f"{s} ({i.rms_px:.1f} px)" for s, i in intrinsics.items() if i.rms_px > MAX_SINGLE_CAMERA_RMS_PX]
    if bad:
        raise BoardConfigError(f"camera(s) {', '.join(bad)}: the detected corners fit no single camera better "
                               f"than {MAX_SINGLE_CAMERA_RMS_PX} px RMS: the board config (squares, "
                               f"legacy_pattern, marker length) probably does not match the filmed board")


def _observations(intrinsics: Mapping[str, CameraIntrinsics], frame_index: Mapping[int, int],
                  board: Board) -> Observations:
    corners = board.corners()
    parts: list[tuple[np.ndarray, ...]] = []
    for c, intr in enumerate(intrinsics.values()):
        for view in intr.views:
            d = view.detection
            n = len(d.ids)
            parts.append((np.full(n, c), np.full(n, frame_index[d.frame]), d.ids, corners[d.ids], d.corners_px))
    camera, frame, ids, points, uv = (np.concatenate(p) for p in zip(*parts, strict=True))
    return Observations(camera=camera.astype(int), frame=frame.astype(int), corner_id=ids.astype(int),
                        board_points=points, uv=uv)


def _camera_reports(result: BundleResult, obs: Observations, intrinsics: Mapping[str, CameraIntrinsics],
                    frames: Sequence[int], found: Mapping[str, CameraDetections],
                    refine: bool) -> tuple[tuple[CameraReport, ...], dict[str, UsedCorners]]:
    residuals = result.state.project(obs) - obs.uv
    reports, kept = [], {}
    for c, (serial, intr) in enumerate(intrinsics.items()):
        mine = obs.camera == c
        keep = mine & result.inliers
        norms = np.linalg.norm(residuals[keep], axis=1)
        kept[serial] = UsedCorners(frames=np.asarray(frames)[obs.frame[keep]], ids=obs.corner_id[keep],
                                   detected_px=obs.uv[keep], residuals_px=residuals[keep])
        reports.append(CameraReport(
            serial=serial, views_used=len(np.unique(obs.frame[keep])), oblique_views_dropped=intr.oblique_dropped,
            corners_used=int(keep.sum()), corners_rejected=int(mine.sum() - keep.sum()),
            rms_px=float(np.sqrt(np.mean(norms**2))), residual_percentiles_px=residual_percentiles(norms),
            single_camera_rms_px=intr.rms_px,
            corners_refined_fraction=(found[serial].corners_refined / max(1, found[serial].corners_found)
                                      if refine else float("nan"))))
    return tuple(reports), kept


def calibrate(images: Mapping[str, Sequence[Image | None]], board: BoardLike | None = None,
              config: CalibrationConfig = CalibrationConfig()) -> Calibration:
    """Calibrate every camera from its ChArUco images.

    ``images[serial][f]`` is the camera's image of board pose frame f (linear float RGB / grey in [0, 1],
    or 8-bit sRGB), or None where the camera has no image of that frame; frame f must be the same board
    pose in every camera. ``board``, when given, replaces ``config.board``.
    """
    if board is not None:
        config = replace(config, board=Board.of(board))
    board = config.board
    found = detect_all(images, board, config.min_corners_per_view, config.refine_corners)
    _check_detections(found, board, config)
    all_frames = sorted({d.frame for cam in found.values() for d in cam.detections})
    fit_frames, held_frames = split_frames(all_frames, config.held_out_fraction)
    intrinsics = {serial: calibrate_intrinsics(cam, set(fit_frames), config) for serial, cam in found.items()}
    _check_board_fit(intrinsics)
    graph = build_pose_graph(intrinsics, board)
    frames = sorted(graph.world_from_board)
    frame_index = {f: i for i, f in enumerate(frames)}
    obs = _observations(intrinsics, frame_index, board)
    initial = RigState(K=np.stack([i.K for i in intrinsics.values()]),
                       dist=np.stack([i.dist for i in intrinsics.values()]),
                       cam_from_world=np.stack([graph.cam_from_world[s] for s in intrinsics]),
                       world_from_board=np.stack([graph.world_from_board[f] for f in frames]))
    result = bundle_adjust(obs, initial, frame_index[graph.reference_frame], config)
    state = result.state
    cameras = {serial: CalibratedCamera(width=intr.width, height=intr.height, K=state.K[c], dist=state.dist[c],
                                        world_2_cam=opencv_pose(state.cam_from_world[c]), model=config.distortion)
               for c, (serial, intr) in enumerate(intrinsics.items())}
    camera_reports, used = _camera_reports(result, obs, intrinsics, frames, found, config.refine_corners)
    threshold = result.rounds[-2].threshold_px if len(result.rounds) > 1 else float("inf")
    held_out = validate_held_out(held_frames, {s: list(c.detections) for s, c in found.items()}, cameras,
                                 threshold, config)
    kept = (state.project(obs) - obs.uv)[result.inliers]
    n_residuals = 2 * len(kept)
    report = CalibrationReport(
        cameras=camera_reports, rms_px=float(np.sqrt(np.mean(np.sum(kept**2, axis=1)))),
        noise_estimate_px=float(np.sqrt(np.sum(kept**2) / max(1, n_residuals - result.n_parameters))),
        rounds=result.rounds, reference_frame=graph.reference_frame, frames_used=tuple(frames), held_out=held_out,
        distortion=config.distortion.value)
    log.info("calibrated %d cameras: RMS %.4f px, held-out RMS %.4f px", len(cameras), report.rms_px, held_out.rms_px)
    return Calibration(cameras=cameras, report=report, held_out=held_out,
                       world_from_board={f: state.world_from_board[i] for f, i in frame_index.items()},
                       corners=used, board=board)
