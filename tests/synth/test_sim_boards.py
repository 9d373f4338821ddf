from __future__ import annotations

import cv2
import numpy as np
import pytest

from capture.calibration.errors import BoardConfigError
from capture.colour_chart import macbeth_linear
from synth.boards import (
    BOARD_SPREAD_M,
    MAX_TILT_DEG,
    BoardSpec,
    background_plate,
    board_poses,
    chart_layout,
    colour_response,
    facing_angle_deg,
    iter_board_views,
    render_board_views,
    render_colour_charts,
)
from synth.cameras import rig_cameras

SPEC = BoardSpec()


@pytest.fixture(scope="module")
def cameras():
    rig = rig_cameras(16, seed=0)
    # Frontal, one of each row and both extremes of the middle row.
    return [rig[i] for i in (8, 0, 5, 11, 13)]


@pytest.fixture(scope="module")
def capture(cameras):
    return render_board_views(SPEC, cameras, n_poses=4, seed=1)


def _to_u8(image: np.ndarray) -> np.ndarray:
    return np.round(np.clip(image.mean(axis=2), 0.0, 1.0) ** (1 / 2.2) * 255).astype(np.uint8)


def test_board_spec_builds_an_opencv_board():
    board = SPEC.cv_board()
    assert board.getChessboardSize() == (7, 5)
    assert SPEC.corners().shape == (24, 3)
    assert SPEC.albedo().shape == (5 * 120, 7 * 120)
    with pytest.raises(BoardConfigError, match="dictionary"):
        BoardSpec(dictionary="DICT_NOPE")
    with pytest.raises(BoardConfigError, match="marker"):
        BoardSpec(marker_length_m=0.05)


def test_poses_spread_over_the_working_volume_and_tilt_both_ways():
    poses = board_poses(SPEC, 40, seed=2)
    normals = np.array([-p.world_from_board[:3, 2] for p in poses])
    tilts = np.degrees(np.arccos(normals[:, 2]))
    assert tilts[0] == pytest.approx(0.0, abs=1e-9)
    assert max(tilts) <= MAX_TILT_DEG + 1e-9 and max(tilts) > MAX_TILT_DEG - 10.0
    # Turned towards the side cameras (about the vertical axis) and up and down (about the horizontal one).
    yaw, pitch = np.degrees(np.arctan2(normals[:, 0], normals[:, 2])), np.degrees(np.arcsin(normals[:, 1]))
    assert yaw.min() < -30.0 and yaw.max() > 30.0 and pitch.min() < -30.0 and pitch.max() > 30.0
    centres = np.array([(p.world_from_board @ np.array([0.14, 0.10, 0.0, 1.0]))[:3] for p in poses])
    assert np.allclose(centres[0], 0.0, atol=1e-12)
    assert np.all(np.abs(centres) <= np.asarray(BOARD_SPREAD_M) + 1e-12)
    assert np.all(centres.max(axis=0) - centres.min(axis=0) > 1.2 * np.asarray(BOARD_SPREAD_M))


def test_every_camera_of_the_arc_sees_many_boards_at_usable_angles():
    rig = rig_cameras(16, seed=0)
    poses = board_poses(SPEC, 40, seed=0)
    corners = np.hstack([SPEC.corners(), np.ones((24, 1))])
    for camera in rig:
        usable = 0
        for pose in poses:
            uv = camera.project((pose.world_from_board @ corners.T).T[:, :3])
            inside = np.all((uv >= 0) & (uv <= [camera.width - 1, camera.height - 1]), axis=1)
            usable += facing_angle_deg(camera, pose.world_from_board, SPEC.size_m) < 60.0 and inside.sum() >= 12
        assert usable >= 12, camera.serial


def test_ground_truth_corners_are_the_projected_board_corners(capture, cameras):
    by_serial = {c.serial: c for c in cameras}
    corners = np.hstack([SPEC.corners(), np.ones((24, 1))])
    assert len(capture.views) >= 12
    for view in capture.views:
        camera = by_serial[view.serial]
        world = (view.world_from_board @ corners.T).T[view.corner_ids, :3]
        assert np.allclose(camera.project(world), view.corners_px)
        assert view.image.shape == (440, 640, 3) and view.image.dtype == np.float32
        assert np.all((view.corners_px >= 0) & (view.corners_px <= [639, 439]))


def test_detector_finds_the_corners_where_the_board_faces_the_camera(capture):
    detector = cv2.aruco.CharucoDetector(SPEC.cv_board())
    errors, checked, expected, matched = [], 0, 0, 0
    for view in capture.views:
        # Markers cut by the image border take their corners with them: judge whole boards only.
        if view.facing_deg >= 60.0 or len(view.corner_ids) < SPEC.corners().shape[0]:
            continue
        checked += 1
        found, ids, _, _ = detector.detectBoard(_to_u8(view.image))
        assert ids is not None
        truth = dict(zip(view.corner_ids.tolist(), view.corners_px))
        hits = [i for i in ids.ravel().tolist() if i in truth]
        # Steeply tilted boards lose a few foreshortened markers, and the corners next to them.
        assert len(hits) >= 0.5 * len(truth)
        expected, matched = expected + len(truth), matched + len(hits)
        errors += [np.linalg.norm(p - truth[i]) for p, i in zip(found.reshape(-1, 2), ids.ravel()) if i in truth]
    assert checked >= 6
    assert matched >= 0.85 * expected
    assert np.median(errors) < 0.2


def test_board_views_are_deterministic(cameras):
    poses = board_poses(SPEC, 1, seed=5)
    first = next(iter_board_views(SPEC, cameras[:1], poses, seed=5))
    again = next(iter_board_views(SPEC, cameras[:1], poses, seed=5))
    assert np.array_equal(first.image, again.image)


def test_background_plate_is_smooth_vignetted_and_per_camera(cameras):
    plate = background_plate(cameras[0], seed=0)
    assert plate.shape == (440, 640, 3) and plate.dtype == np.float32
    assert np.array_equal(plate, background_plate(cameras[0], seed=0))
    assert not np.allclose(plate, background_plate(cameras[1], seed=0))
    assert np.abs(np.diff(plate, axis=1)).max() < 1e-3 and np.abs(np.diff(plate, axis=0)).max() < 1e-3
    centre = plate[210:230, 310:330].mean()
    corners = np.mean([plate[r, c].mean() for r in (slice(0, 20), slice(-20, None))
                       for c in (slice(0, 20), slice(-20, None))])
    assert corners < 0.95 * centre
    assert plate[..., 2].mean() > plate[..., 0].mean()


def _patch_means(view, half: int) -> np.ndarray:
    means = []
    for u, v in np.round(view.patch_centres_px).astype(int):
        means.append(view.image[v - half:v + half + 1, u - half:u + half + 1].reshape(-1, 3).mean(axis=0))
    return np.array(means)


def test_colour_chart_patches_differ_across_cameras_by_the_applied_response(cameras):
    views = render_colour_charts(cameras[:3], seed=4)
    scene = macbeth_linear()
    assert scene.shape == (24, 3) and np.all((scene > 0) & (scene < 1))
    assert len(chart_layout()[0]) == 24
    measured = []
    for view in views:
        half = int(view.patch_half_px * 0.6)
        assert half >= 5
        observed = _patch_means(view, half)
        assert np.allclose(observed, scene @ view.response.combined.T, atol=2e-3)
        assert np.allclose(view.response.matrix.sum(axis=1), 1.0)
        measured.append(observed)
    a, b = views[0].response.combined, views[1].response.combined
    assert np.abs(measured[0] - measured[1]).max() > 0.02
    assert np.allclose(measured[1], measured[0] @ (b @ np.linalg.inv(a)).T, atol=3e-3)
    assert colour_response(cameras[0].serial, 4).gains.tolist() == views[0].response.gains.tolist()
