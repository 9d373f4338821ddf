from __future__ import annotations

import cv2
import numpy as np
import pytest

from synth.cameras import CameraSpecError, SimCamera, arc_angles, frontal_index, look_at, rig_cameras


def test_rig_layout_spans_the_arc_and_has_a_frontal_camera():
    cameras = rig_cameras(16, seed=3)
    serials = [c.serial for c in cameras]
    assert len(set(serials)) == 16 and all(len(s) == 9 and s.isdigit() for s in serials)
    angles = np.array(arc_angles(16))
    assert angles[:, 0].min() == -45.0 and angles[:, 0].max() == 45.0
    assert angles[:, 1].min() == -15.0 and angles[:, 1].max() == 15.0
    front = frontal_index(cameras)
    assert front == 8 and tuple(angles[front]) == (0.0, 0.0)
    for camera in cameras:
        assert np.linalg.norm(camera.centre) == pytest.approx(1.0)
        # Aim jitter is about a centimetre: the head centre lands near the principal point.
        head = camera.project(np.zeros((1, 3)))[0]
        assert np.linalg.norm(head - camera.K[:2, 2]) < 0.03 * camera.K[0, 0]
        assert abs(camera.K[0, 0] / (1.9 * 640) - 1.0) <= 0.02
        assert abs(camera.K[0, 2] - 319.5) <= 6.4 and abs(camera.K[1, 2] - 219.5) <= 4.4
        assert abs(camera.dist[0]) < 0.05
        # Upright images: world up projects upwards (smaller v).
        above = camera.project(np.array([[0.0, 0.0, 0.0], [0.0, 0.1, 0.0]]))
        assert above[1, 1] < above[0, 1]


@pytest.mark.parametrize("n", [1, 2, 4, 5, 6, 9, 16, 21])
def test_every_rig_size_includes_the_frontal_camera(n):
    cameras = rig_cameras(n)
    assert len(cameras) == n
    assert cameras[frontal_index(cameras)].view_direction() @ np.array([0.0, 0.0, -1.0]) > 0.9995


def test_rig_is_deterministic_per_seed():
    a, b, c = rig_cameras(6, seed=1), rig_cameras(6, seed=1), rig_cameras(6, seed=2)
    assert all(np.array_equal(x.K, y.K) and np.array_equal(x.world_2_cam, y.world_2_cam) for x, y in zip(a, b))
    assert not np.array_equal(a[0].K, c[0].K)


def test_subject_left_appears_on_the_image_right_in_the_frontal_view():
    camera = rig_cameras(16)[8]
    uv = camera.project(np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0]]))
    assert uv[1, 0] > uv[0, 0]


def test_pose_helpers_agree():
    camera = rig_cameras(5, seed=4)[1]
    assert np.allclose(camera.cam_from_world(camera.centre[None]), 0.0, atol=1e-12)
    assert np.allclose(camera.rotation @ camera.rotation.T, np.eye(3))
    pinhole = SimCamera(camera.serial, camera.width, camera.height, camera.K, np.zeros(5), camera.world_2_cam)
    points = np.random.default_rng(0).uniform(-0.1, 0.1, (20, 3))
    assert np.allclose(pinhole.project(points), camera.project_pinhole(points), atol=1e-9)
    with pytest.raises(CameraSpecError, match="shape"):
        camera.project(np.zeros((3, 2)))
    with pytest.raises(CameraSpecError, match="up vector"):
        look_at(np.array([0.0, 1.0, 0.0]), np.zeros(3))


def test_undistort_inverts_project():
    camera = rig_cameras(16, seed=5)[2]
    points = np.random.default_rng(1).uniform([-0.15, -0.1, -0.1], [0.15, 0.1, 0.1], (200, 3))
    back = camera.undistort_pixels(camera.project(points))
    assert np.abs(back - camera.project_pinhole(points)).max() < 1e-6


def test_scaled_camera_keeps_pixel_centres_aligned():
    camera = rig_cameras(3)[0]
    fine = camera.scaled(2)
    points = np.random.default_rng(2).uniform(-0.1, 0.1, (10, 3))
    assert np.allclose(fine.project(points), (camera.project(points) + 0.5) * 2 - 0.5, atol=1e-9)


def _dot(width: int, height: int, centre: np.ndarray, sigma: float = 1.5) -> np.ndarray:
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    return np.exp(-((u - centre[0]) ** 2 + (v - centre[1]) ** 2) / (2 * sigma**2)).astype(np.float32)


def _centroid(image: np.ndarray, near: np.ndarray, radius: int = 8) -> np.ndarray:
    c, r = np.round(near).astype(int)
    patch = image[r - radius:r + radius + 1, c - radius:c + radius + 1].astype(np.float64)
    v, u = np.mgrid[r - radius:r + radius + 1, c - radius:c + radius + 1]
    return np.array([(patch * u).sum(), (patch * v).sum()]) / patch.sum()


def test_distortion_maps_round_trip_a_rendered_dot():
    camera = rig_cameras(16, seed=0)[2]
    assert abs(camera.dist[0]) > 0.03
    map_x, map_y = camera.distortion_maps()
    assert map_x.shape == (camera.height, camera.width) and map_x.dtype == np.float32
    z = 1.0
    targets = []
    for u, v in [(40, 40), (600, 400), (320, 30), (20, 220), (330, 225)]:
        ray = np.linalg.solve(camera.K, np.array([u, v, 1.0])) * z
        targets.append(np.linalg.inv(camera.world_2_cam) @ np.append(ray, 1.0))
    points = np.array(targets)[:, :3]
    expected = camera.project(points)
    pinhole = camera.project_pinhole(points)
    shifts = np.linalg.norm(expected - pinhole, axis=1)
    assert shifts.max() > 1.0
    for point_pinhole, point_expected in zip(pinhole, expected):
        sensor = cv2.remap(_dot(camera.width, camera.height, point_pinhole), map_x, map_y, cv2.INTER_LINEAR)
        found = _centroid(sensor, point_expected)
        assert np.linalg.norm(found - point_expected) < 0.1
