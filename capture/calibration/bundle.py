"""Joint bundle adjustment of all cameras (intrinsics, distortion, pose) and board poses.

Levenberg-Marquardt on the normal equations, the robust loss by iteratively reweighted least squares.
A corner's residual depends only on its camera's block and its board frame's block, so the Jacobian is
sparse and its finite differences cost about 2 x (camera block + frame block) evaluations whatever the
rig size. (scipy.optimize.least_squares with jac_sparsity was tried first: its iterative lsmr trust
region steps stalled on this ill-conditioned problem and ran out of 200 evaluations per round without
converging, 25 s for four cameras.)
The reference board frame is held fixed: it fixes the world frame (the gauge); the board's printed
size fixes the scale. Rounds of outlier rejection follow, each re-solving on the kept corners.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.sparse import csr_matrix

from capture.calibration.config import CalibrationConfig
from capture.calibration.loss import robust_cost, weight
from gsdata.geometry.lens import project_camera_points
from gsdata.geometry.rotation import rodrigues, rotation_to_rvec

log = logging.getLogger(__name__)

# Median of the norm of a 2D isotropic Gaussian with unit per-axis sigma (Rayleigh): sqrt(2 ln 2).
RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))
_COST_TOLERANCE = 1e-12
_STEP_TOLERANCE = 1e-12


@dataclass(frozen=True)
class Observations:
    """Every corner seen, flattened: N rows."""

    camera: np.ndarray
    """(N,) int camera index."""
    frame: np.ndarray
    """(N,) int board frame index (into the frame list of the state)."""
    corner_id: np.ndarray
    """(N,) int board corner id."""
    board_points: np.ndarray
    """(N,3) the corner in the board frame, metres."""
    uv: np.ndarray
    """(N,2) detected pixel position."""

    def subset(self, mask: np.ndarray) -> Observations:
        return Observations(self.camera[mask], self.frame[mask], self.corner_id[mask], self.board_points[mask],
                            self.uv[mask])

    def __len__(self) -> int:
        return len(self.camera)


@dataclass(frozen=True)
class RigState:
    """All unknowns: C cameras and F board frames."""

    K: np.ndarray
    """(C,3,3)."""
    dist: np.ndarray
    """(C,D) OpenCV coefficients."""
    cam_from_world: np.ndarray
    """(C,4,4)."""
    world_from_board: np.ndarray
    """(F,4,4)."""

    def project(self, obs: Observations) -> np.ndarray:
        """Predicted pixels (N,2) of every observation."""
        wb = self.world_from_board[obs.frame]
        cw = self.cam_from_world[obs.camera]
        world = np.einsum("nij,nj->ni", wb[:, :3, :3], obs.board_points) + wb[:, :3, 3]
        cam = np.einsum("nij,nj->ni", cw[:, :3, :3], world) + cw[:, :3, 3]
        return project_camera_points(cam, self.K[obs.camera], self.dist[obs.camera])


@dataclass(frozen=True)
class RoundStats:
    """One bundle adjustment round."""

    corners: int
    rms_px: float
    threshold_px: float
    """Outlier threshold applied after this round (inf when no rejection followed)."""
    rejected: int
    evaluations: int


@dataclass(frozen=True)
class BundleResult:
    state: RigState
    inliers: np.ndarray
    """(N,) bool: the corners kept in the last round."""
    rounds: tuple[RoundStats, ...]
    n_parameters: int


def _pose(rvec: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.zeros(rvec.shape[:-1] + (4, 4))
    out[..., :3, :3] = rodrigues(rvec).reshape(rvec.shape[:-1] + (3, 3))
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


class _Layout:
    """Where each unknown sits in the parameter vector."""

    def __init__(self, n_cameras: int, n_frames: int, reference: int, free_dist: tuple[int, ...]):
        self.n_cameras, self.n_frames, self.reference = n_cameras, n_frames, reference
        self.free_dist = list(free_dist)
        self.camera_block = 4 + len(free_dist) + 6
        self.frame_columns = np.full(n_frames, -1)
        movable = [f for f in range(n_frames) if f != reference]
        self.frame_columns[movable] = n_cameras * self.camera_block + 6 * np.arange(len(movable))
        self.size = n_cameras * self.camera_block + 6 * len(movable)

    def pack(self, s: RigState) -> np.ndarray:
        x = np.zeros(self.size)
        for c in range(self.n_cameras):
            K, pose = s.K[c], s.cam_from_world[c]
            block = [K[0, 0], K[1, 1], K[0, 2], K[1, 2], *s.dist[c, self.free_dist],
                     *rotation_to_rvec(pose[:3, :3]), *pose[:3, 3]]
            x[c * self.camera_block:(c + 1) * self.camera_block] = block
        for f, col in enumerate(self.frame_columns):
            if col >= 0:
                pose = s.world_from_board[f]
                x[col:col + 6] = [*rotation_to_rvec(pose[:3, :3]), *pose[:3, 3]]
        return x

    def unpack(self, x: np.ndarray, template: RigState) -> RigState:
        cams = x[: self.n_cameras * self.camera_block].reshape(self.n_cameras, self.camera_block)
        K = np.zeros((self.n_cameras, 3, 3))
        K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = cams[:, 0], cams[:, 1], cams[:, 2], cams[:, 3], 1
        dist = template.dist.copy()
        n_free = len(self.free_dist)
        dist[:, self.free_dist] = cams[:, 4:4 + n_free]
        cam_from_world = _pose(cams[:, 4 + n_free:7 + n_free], cams[:, 7 + n_free:10 + n_free])
        world_from_board = template.world_from_board.copy()
        movable = self.frame_columns >= 0
        frames = np.stack([x[col:col + 6] for col in self.frame_columns[movable]]) if movable.any() else None
        if frames is not None:
            world_from_board[movable] = _pose(frames[:, :3], frames[:, 3:])
        return RigState(K=K, dist=dist, cam_from_world=cam_from_world, world_from_board=world_from_board)

    def camera_columns(self) -> np.ndarray:
        """(C, camera_block) parameter index of each camera's unknowns."""
        return np.arange(self.n_cameras)[:, None] * self.camera_block + np.arange(self.camera_block)[None, :]


def robust_sigma(norms: np.ndarray) -> float:
    """Per-axis noise standard deviation from reprojection error norms (N,), robust to outliers."""
    return float(np.median(norms)) / RAYLEIGH_MEDIAN


def _jacobian(x: np.ndarray, residuals: Callable[[np.ndarray], np.ndarray], obs: Observations,
              layout: _Layout) -> csr_matrix:
    """Central-difference Jacobian (2N, P), sparse.

    A residual depends on one camera block and one frame block only, so one perturbation of column j of
    every camera block at once (and likewise of every frame block) gives column j of all of them:
    2 * (camera_block + 6) evaluations whatever the rig size.
    """
    n = len(obs)
    cam_cols = layout.camera_columns()
    starts = layout.frame_columns[:, None]
    frame_cols = np.where(starts >= 0, starts + np.arange(6)[None, :], -1)
    moving = layout.frame_columns[obs.frame] >= 0
    step = 1e-6 * np.maximum(1.0, np.abs(x))
    rows = np.stack([2 * np.arange(n), 2 * np.arange(n) + 1], axis=1)
    data, row_index, col_index = [], [], []
    for columns, owner, keep in ((cam_cols, obs.camera, np.ones(n, bool)), (frame_cols, obs.frame, moving)):
        for j in range(columns.shape[1]):
            idx = columns[:, j][columns[:, j] >= 0]
            forward, backward = x.copy(), x.copy()
            forward[idx] += step[idx]
            backward[idx] -= step[idx]
            delta = (residuals(forward) - residuals(backward)).reshape(n, 2)
            col = columns[owner, j]
            derivative = delta / (2.0 * step[np.maximum(col, 0)])[:, None]
            data.append(derivative[keep].ravel())
            row_index.append(rows[keep].ravel())
            col_index.append(np.repeat(col[keep], 2))
    return csr_matrix((np.concatenate(data), (np.concatenate(row_index), np.concatenate(col_index))),
                      shape=(2 * n, layout.size))


def _solve(obs: Observations, state: RigState, layout: _Layout, config: CalibrationConfig) -> tuple[RigState, int]:
    """Levenberg-Marquardt on the normal equations with IRLS weights for the robust loss."""
    scale = config.loss_scale_px

    def residuals(x: np.ndarray) -> np.ndarray:
        return (layout.unpack(x, state).project(obs) - obs.uv).ravel()

    x = layout.pack(state)
    r = residuals(x)
    cost = robust_cost(r.reshape(-1, 2), config.robust_loss, scale)
    damping, iterations = 1e-3, 0
    while iterations < config.max_iterations:
        iterations += 1
        J = _jacobian(x, residuals, obs, layout)
        w = np.repeat(weight(np.sum(r.reshape(-1, 2) ** 2, axis=1) / scale**2, config.robust_loss), 2)
        JtW = J.T.multiply(w[None, :]).tocsr()
        H = (JtW @ J).toarray()
        g = JtW @ r
        diagonal = np.maximum(np.diag(H), 1e-12)
        improved = False
        while damping < 1e12:
            try:
                step = -cho_solve(cho_factor(H + damping * np.diag(diagonal)), g)
            except np.linalg.LinAlgError:
                damping *= 10.0
                continue
            r_new = residuals(x + step)
            cost_new = robust_cost(r_new.reshape(-1, 2), config.robust_loss, scale)
            if np.isfinite(cost_new) and cost_new < cost:
                improved = True
                break
            damping *= 10.0
        if not improved:
            break
        x, r = x + step, r_new
        converged = cost - cost_new < _COST_TOLERANCE * cost
        cost, damping = cost_new, max(damping / 10.0, 1e-12)
        if converged or np.max(np.abs(step) / np.maximum(1.0, np.abs(x))) < _STEP_TOLERANCE:
            break
    return layout.unpack(x, state), iterations


def bundle_adjust(obs: Observations, initial: RigState, reference_frame: int,
                  config: CalibrationConfig) -> BundleResult:
    """Adjust everything but the reference frame's board pose; reject outliers for config.outlier_rounds rounds."""
    layout = _Layout(len(initial.K), len(initial.world_from_board), reference_frame,
                     config.distortion.free(config.fixed_coeffs))
    inliers = np.ones(len(obs), dtype=bool)
    state, rounds = initial, []
    for round_index in range(config.outlier_rounds + 1):
        state, evaluations = _solve(obs.subset(inliers), state, layout, config)
        norms = np.linalg.norm(state.project(obs) - obs.uv, axis=1)
        rms = float(np.sqrt(np.mean(norms[inliers] ** 2)))
        last = round_index == config.outlier_rounds
        threshold = np.inf if last else max(config.outlier_floor_px,
                                            config.outlier_threshold_sigmas * robust_sigma(norms[inliers]))
        kept = inliers & (norms <= threshold)
        rounds.append(RoundStats(corners=int(inliers.sum()), rms_px=rms, threshold_px=float(threshold),
                                 rejected=int(inliers.sum() - kept.sum()), evaluations=evaluations))
        log.info("bundle round %d: %d corners, RMS %.4f px, threshold %.3f px, %d rejected",
                 round_index, rounds[-1].corners, rms, threshold, rounds[-1].rejected)
        inliers = kept
    return BundleResult(state=state, inliers=inliers, rounds=tuple(rounds), n_parameters=layout.size)
