"""`gsdata eval --stage calibration`: calibrated cameras and detected corners against the synthetic truth.

Cameras are compared after the rigid transform (rotation and translation, no scale: both worlds are in
metres, so a wrong board size shows up as a centre error) that best maps the calibrated camera centres
onto the true ones (Kabsch). With fewer than three cameras, or three in a line, the centres do not fix a
rotation; the rotation is then the chordal mean of the per-camera rotation differences.

Corner noise is what the detector's corners on the ingested PNGs miss the true (projected) corners by,
over exactly the corners the calibration kept, so that it is comparable with the fit's RMS.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from capture.calibration.extrinsics import average_poses
from capture.calibration.steps import corners_file
from gsdata.errors import GsdataError
from gsdata.geometry.camera import CalibratedCamera
from gsdata.layout import Layout
from gsdata.records.cameras import read_cameras_json
from gsdata.step import ItemFilter
from synth.truth import TruthLayout

_COLLINEAR = 1e-6
"""Smallest second singular value (relative to the first) of the centred camera centres that fixes a rotation."""


@dataclass(frozen=True)
class RigidAlignment:
    """true_world = R @ calibrated_world + t."""

    R: np.ndarray
    """(3,3)."""
    t: np.ndarray
    """(3,)."""
    method: str
    """'kabsch' (camera centres) or 'rotations' (too few or collinear cameras)."""


@dataclass(frozen=True)
class CameraErrors:
    """Per-camera errors against the truth after the alignment, in the order of ``serials``."""

    serials: tuple[str, ...]
    rotation_deg: np.ndarray
    """(C,) angle of est_R_aligned^T true_R."""
    centre_mm: np.ndarray
    """(C,) distance of the aligned calibrated centre to the true one."""
    focal_pct: np.ndarray
    """(C,) max over fx, fy of |f / f_true - 1|, percent."""
    principal_px: np.ndarray
    """(C,) distance of the principal points."""
    alignment: RigidAlignment


def _rotation_mean(estimated: Mapping[str, CalibratedCamera], truth: Mapping[str, CalibratedCamera],
                   serials: list[str]) -> np.ndarray:
    """R (3,3) averaging, over cameras, the true_from_calibrated world rotation each camera implies."""
    implied = []
    for serial in serials:
        M = np.eye(4)
        M[:3, :3] = truth[serial].world_2_cam.rotation.T @ estimated[serial].world_2_cam.rotation
        implied.append(M)
    return average_poses(implied, [1.0] * len(implied))[:3, :3]


def align_rigid(estimated: Mapping[str, CalibratedCamera], truth: Mapping[str, CalibratedCamera]) -> RigidAlignment:
    """The rigid map of the calibrated world onto the true one, from the cameras both have."""
    serials = [s for s in estimated if s in truth]
    if not serials:
        raise GsdataError("calibration eval: no camera is both calibrated and in the ground truth")
    est = np.array([estimated[s].centre for s in serials])
    true = np.array([truth[s].centre for s in serials])
    est_mean, true_mean = est.mean(axis=0), true.mean(axis=0)
    singular = np.linalg.svd(est - est_mean, compute_uv=False) if len(serials) >= 3 else np.zeros(2)
    if len(serials) >= 3 and singular[1] > _COLLINEAR * max(singular[0], 1e-12):
        U, _, Vt = np.linalg.svd((true - true_mean).T @ (est - est_mean))
        R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
        method = "kabsch"
    else:
        R = _rotation_mean(estimated, truth, serials)
        method = "rotations"
    return RigidAlignment(R=R, t=true_mean - R @ est_mean, method=method)


def camera_errors(estimated: Mapping[str, CalibratedCamera], truth: Mapping[str, CalibratedCamera]) -> CameraErrors:
    """Rotation, centre, focal and principal point errors of every calibrated camera the truth knows."""
    alignment = align_rigid(estimated, truth)
    serials = tuple(s for s in estimated if s in truth)
    rotation, centre, focal, principal = [], [], [], []
    for serial in serials:
        est, true = estimated[serial], truth[serial]
        # world_2_cam in the true world: R_est @ R^T.
        dR = est.world_2_cam.rotation @ alignment.R.T @ true.world_2_cam.rotation.T
        rotation.append(math.degrees(math.acos(float(np.clip((np.trace(dR) - 1.0) / 2.0, -1.0, 1.0)))))
        centre.append(1000.0 * float(np.linalg.norm(alignment.R @ est.centre + alignment.t - true.centre)))
        focal.append(100.0 * max(abs(est.K[0, 0] / true.K[0, 0] - 1.0), abs(est.K[1, 1] / true.K[1, 1] - 1.0)))
        principal.append(float(np.linalg.norm(est.K[:2, 2] - true.K[:2, 2])))
    return CameraErrors(serials=serials, rotation_deg=np.array(rotation), centre_mm=np.array(centre),
                        focal_pct=np.array(focal), principal_px=np.array(principal), alignment=alignment)


@dataclass(frozen=True)
class BoardTruth:
    """ground_truth/board.npz: the true (projected, noise-free) corners of every rendered view."""

    corners: dict[tuple[str, int, int], np.ndarray]
    """(serial, board pose frame, corner id) -> (2,) true pixel position."""

    @classmethod
    def read(cls, path: Path) -> BoardTruth:
        try:
            with np.load(path) as data:
                pose, serial, offsets = data["view_pose"], data["view_serial"], data["view_offsets"]
                ids, px = data["corner_ids"], data["corners_px"]
        except (OSError, KeyError, ValueError) as error:
            raise GsdataError(f"{path}: not a synthetic rig board truth ({error})") from error
        corners = {}
        for v in range(len(pose)):
            for k in range(int(offsets[v]), int(offsets[v + 1])):
                corners[(str(serial[v]), int(pose[v]), int(ids[k]))] = px[k]
        return cls(corners=corners)


@dataclass(frozen=True)
class UsedCornersFile:
    """The corners a calibration kept (what the calibrate step writes beside its report)."""

    serial: np.ndarray
    """(N,) str."""
    frame: np.ndarray
    """(N,) int board pose frame."""
    corner_id: np.ndarray
    """(N,) int."""
    detected_px: np.ndarray
    """(N,2)."""
    residual_px: np.ndarray
    """(N,2) predicted - detected."""

    @classmethod
    def read(cls, path: Path) -> UsedCornersFile:
        try:
            with np.load(path) as data:
                return cls(serial=data["serial"].astype(str), frame=data["frame"], corner_id=data["corner_id"],
                           detected_px=data["detected_px"], residual_px=data["residual_px"])
        except (OSError, KeyError, ValueError) as error:
            raise GsdataError(f"{path}: not a calibration corners file ({error})") from error


def corner_errors_px(used: UsedCornersFile, truth: BoardTruth) -> np.ndarray:
    """|detected - true| (M,) of the used corners that the truth has (all of them on a synthetic rig)."""
    errors = [float(np.linalg.norm(detected - true)) for serial, frame, corner, detected
              in zip(used.serial, used.frame, used.corner_id, used.detected_px, strict=True)
              if (true := truth.corners.get((str(serial), int(frame), int(corner)))) is not None]
    return np.asarray(errors, dtype=np.float64)


def _rms(values: list[np.ndarray]) -> float:
    pooled = np.concatenate(values) if values else np.zeros(0)
    return float(np.sqrt(np.mean(pooled**2))) if len(pooled) else float("nan")


def evaluate(layout: Layout, gt: Path, flt: ItemFilter) -> dict[str, float | int | bool]:
    """RMS over every used corner and the worst camera, over the calibrated subjects (all unless filtered)."""

    truth_layout = TruthLayout(Path(gt))
    true_cameras = read_cameras_json(truth_layout.cameras)
    board = BoardTruth.read(truth_layout.board)
    subjects = [s for s in layout.subjects() if layout.cameras_file(s).exists()
                and (not flt.subjects or s in flt.subjects)]
    if not subjects:
        raise GsdataError(f"{layout.root}: no subject has calibration/cameras.json: run gsdata calibrate first")
    residuals, noise, errors = [], [], []
    for subject in subjects:
        errors.append(camera_errors(read_cameras_json(layout.cameras_file(subject)), true_cameras))
        used = UsedCornersFile.read(corners_file(layout, subject))
        residuals.append(np.linalg.norm(used.residual_px, axis=1))
        noise.append(corner_errors_px(used, board))
    return {"reproj_rms_px": _rms(residuals), "corner_noise_px": _rms(noise),
            "rot_err_deg_max": max(float(e.rotation_deg.max()) for e in errors),
            "center_err_mm_max": max(float(e.centre_mm.max()) for e in errors),
            "focal_err_pct_max": max(float(e.focal_pct.max()) for e in errors),
            "pp_err_px_max": max(float(e.principal_px.max()) for e in errors),
            "cameras": sum(len(e.serials) for e in errors), "subjects": len(subjects)}
