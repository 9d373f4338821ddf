"""RANSAC triangulation with distortion, refits and fills of missed views, low-lag smoothing."""

from __future__ import annotations

import numpy as np
import pytest

from gsdata.geometry.camera import CalibratedCamera, opencv_pose
from tracking.landmarks.config import LandmarksConfig
from tracking.landmarks.detect import BoxRelation
from tracking.landmarks.facing import view_weights
from tracking.landmarks.multiview import multiview_landmarks
from tracking.landmarks.records import DETECTED, MISSED, PROJECTED, REPROJECTED, CameraLandmarks
from tracking.landmarks.smooth import OneEuro, one_euro, zero_lag
from tracking.landmarks.triangulate import TriangulationError, project, triangulate


def look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """OpenCV world_2_cam (4, 4) of a camera at `centre` looking at `target`, y down."""
    z = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross([0.0, -1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = R, -R @ centre
    return m


def arc_cameras(n: int = 5) -> list[CalibratedCamera]:
    K = np.array([[1200.0, 0, 320], [0, 1200.0, 220], [0, 0, 1]])
    dist = np.array([-0.12, 0.05, 0.001, -0.001, 0.0])
    out = []
    for angle in np.linspace(-0.7, 0.7, n):
        centre = np.array([np.sin(angle), 0.05, np.cos(angle)])
        out.append(CalibratedCamera(640, 440, K, dist, opencv_pose(look_at(centre, np.zeros(3)))))
    return out


def test_ransac_recovers_points_and_rejects_outlier_views() -> None:
    rng = np.random.default_rng(0)
    cameras = arc_cameras()
    points = rng.uniform(-0.08, 0.08, size=(200, 3))
    pixels = np.stack([project(cam, points)[0] for cam in cameras], axis=1)
    pixels += rng.normal(scale=0.3, size=pixels.shape)
    pixels[:, 1] += 40.0  # one view is far off for every point
    pixels[::7, 3] = np.nan  # and another has holes
    tri = triangulate(cameras, pixels, np.ones((200, 5)), threshold_px=4.0)
    err_mm = np.linalg.norm(tri.points - points, axis=1) * 1000
    assert np.median(err_mm) < 0.5 and err_mm.max() < 2.0
    assert not tri.inliers[:, 1].any()
    assert tri.inliers[:, [0, 2, 4]].all() and not tri.inliers[::7, 3].any()
    assert np.isnan(tri.errors_px[::7, 3]).all()


def test_distortion_is_undone_before_triangulating() -> None:
    cameras = arc_cameras(3)
    points = np.array([[0.09, 0.08, 0.0], [-0.09, -0.08, 0.02]])
    pixels = np.stack([project(cam, points)[0] for cam in cameras], axis=1)
    tri = triangulate(cameras, pixels, np.ones((2, 3)), threshold_px=1.0)
    assert np.abs(tri.points - points).max() < 1e-6


def test_mismatched_inputs_raise() -> None:
    with pytest.raises(TriangulationError, match="disagree"):
        triangulate(arc_cameras(3), np.zeros((4, 2, 2)), np.ones((4, 2)), 3.0)


def _records(cameras: list[CalibratedCamera], truth: np.ndarray, missed: tuple[int, int]) -> list[CameraLandmarks]:
    out = []
    for i, cam in enumerate(cameras):
        r = CameraLandmarks.empty(f"c{i}", len(truth))
        for k in range(len(truth)):
            if (i, k) == missed:
                r.reason[k] = "no face found by the dlib detector"
                continue
            r.points[k] = project(cam, truth[k])[0]
            r.confidence[k] = 0.9
            r.box[k] = BoxRelation().box_from_points(r.points[k]).as_array()
            r.status[k] = DETECTED
        out.append(r)
    return out


def test_missed_view_is_refitted_in_the_projected_box_or_filled() -> None:
    rng = np.random.default_rng(1)
    cameras = arc_cameras(4)
    truth = rng.uniform(-0.08, 0.08, size=(3, 68, 3))
    records = _records(cameras, truth, missed=(2, 1))
    boxes = []

    def refit(view: int, frame: int, box):
        boxes.append((view, frame, box))
        return project(cameras[view], truth[frame])[0], np.full(68, 0.8)

    config = LandmarksConfig(ransac_threshold_px=2.0)
    result = multiview_landmarks(records, cameras, 30.0, config, refit)
    assert [(v, f) for v, f, _ in boxes] == [(2, 1)] and result.refitted == 1
    assert result.records[2].status[1] == PROJECTED
    pix = project(cameras[2], truth[1])[0]
    box = boxes[0][2]
    assert box.left < np.median(pix[:, 0]) < box.right and box.top < np.median(pix[:, 1]) < box.bottom
    assert np.nanmax(np.abs(result.landmarks.points_raw - truth)) < 1e-4

    filled = multiview_landmarks(records, cameras, 30.0, config, refit=None)
    assert filled.landmarks.view_status[2, 1] == REPROJECTED and records[2].status[1] == MISSED
    assert np.abs(filled.landmarks.views[2, 1] - pix).max() < 0.01
    assert filled.landmarks.inliers[1, :, 2].sum() == 0 and filled.landmarks.inliers[1, :, 0].all()


def _phase(signal: np.ndarray, t: np.ndarray, hz: float) -> float:
    """Phase (radians) of a sinusoid of `hz` in `signal`, relative to sin(2 pi hz t); negative lags."""
    return float(np.arctan2(signal @ np.cos(2 * np.pi * hz * t), signal @ np.sin(2 * np.pi * hz * t)))


def test_zero_lag_smoothing_keeps_lips_on_time() -> None:
    fps, t = 30.0, np.arange(240) / 30.0
    rng = np.random.default_rng(2)
    lip = 0.006 * np.sin(2 * np.pi * 3.0 * t)  # 3 Hz syllable rate, 6 mm
    noisy = lip + rng.normal(scale=0.0008, size=t.shape)
    x = noisy[:, None, None] * np.array([0.0, 1.0, 0.0])
    f = OneEuro(min_cutoff_hz=4.0, beta=150.0)
    causal = one_euro(x, fps, f)[:, 0, 1]
    offline = zero_lag(x, fps, f)[:, 0, 1]
    inner = slice(20, -20)
    lag_causal = -_phase(causal[inner], t[inner], 3.0) / (2 * np.pi * 3.0) * fps
    lag_offline = -_phase(offline[inner], t[inner], 3.0) / (2 * np.pi * 3.0) * fps
    assert lag_causal > 0.2  # frames: what zero_lag is there to fix
    assert abs(lag_offline) < 0.05
    assert np.sqrt(np.mean((offline - lip)[inner] ** 2)) < 0.92 * np.sqrt(np.mean((noisy - lip)[inner] ** 2))


def test_smoothing_restarts_after_gaps() -> None:
    x = np.ones((10, 1, 3))
    x[4:6] = np.nan
    x[6:] = 5.0
    out = one_euro(x, 30.0, OneEuro(1.0, 0.0))
    assert np.isnan(out[4:6]).all() and np.allclose(out[6], 5.0) and np.allclose(out[:4], 1.0)


def _face(yaw_deg: float = 0.0) -> np.ndarray:
    """(68, 3) points in the plane of a face looking along +z (turned by yaw about y), symmetric about
    its centre at the origin: eyes, mouth corners and the other points on a ring."""
    points = np.zeros((68, 3))
    ring = np.linspace(0, 2 * np.pi, 68, endpoint=False)
    points[:, 0], points[:, 1] = 0.06 * np.cos(ring), 0.07 * np.sin(ring)
    points[36:42] = [-0.03, 0.03, 0.0]
    points[42:48] = [0.03, 0.03, 0.0]
    points[48], points[54] = [-0.025, -0.03, 0.0], [0.025, -0.03, 0.0]
    points[17:] -= points[17:].mean(axis=0)
    a = np.radians(yaw_deg)
    R = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    return points @ R.T


def _side_cameras(angles_deg: tuple[float, ...]) -> list[CalibratedCamera]:
    K = np.array([[1200.0, 0, 320], [0, 1200.0, 220], [0, 0, 1]])
    out = []
    for angle in np.radians(angles_deg):
        centre = np.array([np.sin(angle), 0.0, np.cos(angle)])
        out.append(CalibratedCamera(640, 440, K, np.zeros(5), opencv_pose(look_at(centre, np.zeros(3)))))
    return out


def test_view_weights_are_the_cosine_to_each_camera_to_a_power() -> None:
    cameras = _side_cameras((0.0, 45.0, 80.0))
    frames = np.stack([_face(0.0), _face(45.0), np.full((68, 3), np.nan)])
    w = view_weights(frames, cameras, 4.0)
    expected = np.cos(np.radians([[0.0, 45.0, 80.0], [45.0, 0.0, 35.0]])) ** 4
    assert np.allclose(w[:2], np.maximum(expected, 0.02), atol=1e-6)
    assert np.array_equal(w[2], np.ones(3))  # no face direction: every view keeps its confidence
    assert np.array_equal(view_weights(frames, cameras, 0.0), np.ones((3, 3)))
    # mirrored, the eyes swap sides and the plane's normal flips: the weights do not depend on its sign
    assert np.allclose(view_weights(frames[:1] * [-1.0, 1.0, 1.0], cameras, 4.0), w[:1], atol=1e-6)


def test_weighting_views_by_obliqueness_keeps_a_biased_oblique_view_from_moving_the_points() -> None:
    cameras = _side_cameras((0.0, 25.0, 50.0))  # every oblique camera on one side, as on the CI rig
    truth = np.stack([_face(5.0 * k) for k in range(4)])
    records = _records(cameras, truth, missed=(-1, -1))
    records[2].points[..., 0] += 3.0  # the most oblique view's points shift consistently, as dlib's do
    errors = {}
    for power in (0.0, 8.0):
        config = LandmarksConfig(ransac_threshold_px=6.0, oblique_power=power)
        raw = multiview_landmarks(records, cameras, 30.0, config).landmarks.points_raw
        errors[power] = np.median(np.linalg.norm(raw - truth, axis=-1)) * 1000
    assert errors[8.0] < 0.3 * errors[0.0], errors
