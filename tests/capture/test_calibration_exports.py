"""Every export, written from the synthetic rig's true cameras and read back."""

from __future__ import annotations

import json

import numpy as np
import pycolmap
import pytest

from capture.calibration.exports import (
    read_nersemble,
    read_transforms_world_2_cam,
    write_colmap,
    write_nersemble,
    write_transforms,
)
from capture.calibration.points import TrackedPoints
from gsdata import schema
from gsdata.geometry.camera import CalibratedCamera, opencv_pose
from gsdata.geometry.lens import DistortionModel
from gsdata.records.cameras import read_cameras_json, write_cameras_json
from synth.cameras import rig_cameras


@pytest.fixture(scope="module")
def cameras() -> dict[str, CalibratedCamera]:
    return {c.serial: CalibratedCamera(width=c.width, height=c.height, K=c.K, dist=c.dist,
                                       world_2_cam=opencv_pose(c.world_2_cam), model=DistortionModel.OPENCV5)
            for c in rig_cameras(5, seed=1)}


def test_cameras_json_round_trips_through_the_schema(cameras, tmp_path):
    path = tmp_path / "cameras.json"
    write_cameras_json(path, cameras, {s: 0.1 for s in cameras})
    doc = schema.read(path, "cameras")
    assert doc["convention"] == "opencv" and doc["units"] == "m"
    back = read_cameras_json(path)
    for serial, camera in cameras.items():
        assert np.allclose(back[serial].K, camera.K) and np.allclose(back[serial].dist, camera.dist)
        assert back[serial].world_2_cam.allclose(camera.world_2_cam, atol=1e-12)


@pytest.mark.parametrize("binary", [False, True], ids=["text", "binary"])
def test_colmap_model_reads_back_in_pycolmap(cameras, tmp_path, binary):
    write_colmap(tmp_path, cameras, binary=binary)
    reconstruction = pycolmap.Reconstruction(str(tmp_path))
    assert reconstruction.num_images() == len(cameras)
    for image in reconstruction.images.values():
        serial = image.name.removesuffix(".png")
        camera = cameras[serial]
        colmap_camera = reconstruction.cameras[image.camera_id]
        assert colmap_camera.model_name == "OPENCV"
        fx, fy, cx, cy, k1, k2, p1, p2 = colmap_camera.params
        assert np.allclose([fx, fy, cx - 0.5, cy - 0.5], [camera.K[0, 0], camera.K[1, 1], camera.K[0, 2],
                                                          camera.K[1, 2]])
        assert np.allclose([k1, k2, p1, p2], camera.dist[:4])
        assert np.allclose(image.cam_from_world().matrix(), camera.world_2_cam.matrix[:3], atol=1e-9)
        assert np.allclose(image.projection_center(), camera.centre, atol=1e-9)
        # COLMAP's own projection agrees with ours up to its half-pixel offset.
        point = camera.centre + 1.0 * camera.world_2_cam.inverse().rotation[:, 2] + [0.02, -0.01, 0.0]
        ours = camera.project(point[None])[0]
        theirs = colmap_camera.img_from_cam(image.cam_from_world() * point)
        assert np.allclose(np.asarray(theirs).ravel() - 0.5, ours, atol=1e-6)


def colmap_points(cameras) -> TrackedPoints:
    """Points 1 m in front of the rig, each seen by the cameras it projects into, plus a 2D point with none."""
    from capture.calibration.points import ImagePoints

    rng = np.random.default_rng(4)
    xyz = rng.uniform(-0.1, 0.1, size=(40, 3))
    images = {}
    n = len(cameras)
    for c, (serial, camera) in enumerate(cameras.items()):
        mask = rng.random(len(xyz)) < 0.5
        mask[c::n] = mask[(c + 1) % n::n] = True  # every point in two cameras at least
        seen = np.flatnonzero(mask)
        pixels = np.concatenate([camera.project(xyz[seen]), [[10.0, 12.0]]])
        images[serial] = ImagePoints(pixels=pixels, point_index=np.r_[seen, -1])
    return TrackedPoints(xyz=xyz, error_px=np.full(len(xyz), 0.01), images=images)


@pytest.mark.parametrize("binary", [False, True], ids=["text", "binary"])
def test_colmap_points_and_tracks_read_back_in_pycolmap(cameras, tmp_path, binary):
    points = colmap_points(cameras)
    write_colmap(tmp_path, cameras, binary=binary, points=points)
    reconstruction = pycolmap.Reconstruction(str(tmp_path))
    assert reconstruction.num_points3D() == len(points.xyz)
    serials = {image.image_id: image.name.removesuffix(".png") for image in reconstruction.images.values()}
    for point_id, point in reconstruction.points3D.items():
        np.testing.assert_allclose(point.xyz, points.xyz[point_id - 1], atol=1e-12)
        elements = point.track.elements
        expected = sum(int((obs.point_index == point_id - 1).sum()) for obs in points.images.values())
        assert len(elements) == expected >= 2
        for element in elements:
            image = reconstruction.images[element.image_id]
            point2d = image.points2D[element.point2D_idx]
            assert point2d.point3D_id == point_id
            camera = reconstruction.cameras[image.camera_id]
            # The image sees the point: COLMAP's own projection lands on the 2D point.
            projected = np.asarray(camera.img_from_cam(image.cam_from_world() * point.xyz)).ravel()
            np.testing.assert_allclose(projected, point2d.xy, atol=1e-6)
    for image in reconstruction.images.values():
        observed = points.images[serials[image.image_id]]
        assert len(image.points2D) == len(observed.pixels)
        np.testing.assert_allclose([p.xy for p in image.points2D], observed.pixels + 0.5, atol=1e-12)
        assert not image.points2D[len(observed.pixels) - 1].has_point3D()


def nersemble_reader(path) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """NeRSemble's own reader, rebuilt: nersemble-data's load_camera_calibration takes world_2_cam per serial
    (dreifus Pose, OpenCV) and ``Intrinsics(camera_params['intrinsics'])``, one 3x3 for every camera."""
    camera_params = json.loads(path.read_text())
    world_2_cam = {serial: np.array(pose, dtype=np.float64).reshape(4, 4)
                   for serial, pose in camera_params["world_2_cam"].items()}
    intrinsics = np.array(camera_params["intrinsics"], dtype=np.float64)
    assert intrinsics.shape == (3, 3), "dreifus Intrinsics takes a 3x3 matrix"
    return world_2_cam, intrinsics


def bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    u0, v0 = np.floor(uv).astype(int)
    du, dv = uv - [u0, v0]
    patch = image[v0:v0 + 2, u0:u0 + 2].astype(np.float64)
    return (patch[0, 0] * (1 - du) * (1 - dv) + patch[0, 1] * du * (1 - dv) + patch[1, 0] * (1 - du) * dv
            + patch[1, 1] * du * dv)


def test_nersemble_camera_params_read_by_their_reader(cameras, tmp_path):
    from capture.calibration.exports import NERSEMBLE_RESAMPLE, resample_maps

    path = tmp_path / "camera_params.json"
    write_nersemble(path, cameras)
    assert set(json.loads(path.read_text())) == {"world_2_cam", "intrinsics"}
    world_2_cam, K = nersemble_reader(path)
    assert set(world_2_cam) == set(cameras)
    assert K[0, 0] == K[1, 1] and (K[0, 2], K[1, 2]) == ((640 - 1) / 2, (440 - 1) / 2)
    poses, ours = read_nersemble(path)
    np.testing.assert_array_equal(ours, K)
    resample = json.loads((tmp_path / NERSEMBLE_RESAMPLE).read_text())["cameras"]
    worst = 0.0
    for serial, camera in cameras.items():
        assert poses[serial].allclose(camera.world_2_cam, atol=1e-12)
        np.testing.assert_allclose(world_2_cam[serial], camera.world_2_cam.matrix, atol=1e-12)
        np.testing.assert_allclose(resample[serial]["K"], camera.K)
        np.testing.assert_allclose(resample[serial]["distortion"], camera.dist)
        # A point where NeRSemble's camera (shared K, world_2_cam) puts it must be where the resampled image
        # has it: the remap samples the lens image at the point's lens projection.
        map_x, map_y = resample_maps(camera, K)
        for x, y in ((0.0, 0.0), (0.2, -0.1), (-0.22, 0.15)):
            point = camera.world_2_cam.inverse().apply(np.array([[x, y, 1.0]]))[0]
            cam = world_2_cam[serial][:3, :3] @ point + world_2_cam[serial][:3, 3]
            theirs = (K @ (cam / cam[2]))[:2]
            lens = camera.project(point[None])[0]
            sampled = np.array([bilinear(map_x, theirs), bilinear(map_y, theirs)])
            worst = max(worst, float(np.linalg.norm(sampled - lens)))
    assert worst < 0.01, worst


def test_nersemble_refuses_cameras_of_different_sizes(cameras, tmp_path):
    from capture.calibration.exports import ExportError

    mixed = dict(cameras)
    serial, camera = next(iter(cameras.items()))
    mixed[serial] = CalibratedCamera(320, 220, camera.K, camera.dist, camera.world_2_cam)
    with pytest.raises(ExportError, match="320x220"):
        write_nersemble(tmp_path / "camera_params.json", mixed)
    assert not (tmp_path / "camera_params.json").exists()


def test_transforms_hold_opengl_camera_to_world_that_converts_back(cameras, tmp_path):
    serials = list(cameras)
    paths = write_transforms(tmp_path, cameras, splits={"train": serials[1:], "val": serials[:1]}, timesteps=(0, 3))
    assert [p.name for p in paths] == ["transforms_train.json", "transforms_val.json"]
    doc = json.loads(paths[0].read_text())
    frame = doc["frames"][0]
    assert frame["file_path"] == "images/00000_01.png" and frame["camera_index"] == 1
    assert len(doc["frames"]) == 2 * (len(serials) - 1)
    camera = cameras[serials[1]]
    c2w = np.array(frame["transform_matrix"])
    # OpenGL: the camera looks down its -z axis, towards the head at the origin.
    assert np.dot(-c2w[:3, 2], -camera.centre) > 0.99 * np.linalg.norm(camera.centre)
    # GaussianAvatars' reader: fovy = focal2fov(fov2focal(camera_angle_x, w), h), a symmetric frustum. The
    # transforms must describe exactly that camera (the one images are resampled to).
    focal = frame["w"] / (2 * np.tan(frame["camera_angle_x"] / 2))
    assert frame["camera_angle_y"] == pytest.approx(2 * np.arctan(frame["h"] / (2 * focal)), rel=1e-12)
    assert frame["fl_x"] == frame["fl_y"] == pytest.approx(focal, rel=1e-12)
    assert frame["fl_x"] == pytest.approx((camera.K[0, 0] + camera.K[1, 1]) / 2, rel=1e-12)
    assert (frame["cx"], frame["cy"]) == (camera.width / 2, camera.height / 2) and frame["w"] == camera.width
    for path in paths:
        for serial, pose in read_transforms_world_2_cam(path).items():
            assert pose.allclose(cameras[serial].world_2_cam, atol=1e-12)


def test_board_points_keep_corners_seen_twice_at_the_fitted_board_pose(cameras):
    from capture.calibration.points import board_points

    serials = list(cameras)[:3]
    board = np.array([[x, y, 0.0] for x in (-0.05, 0.0, 0.05) for y in (-0.04, 0.04)])
    world_from_board = {3: np.eye(4), 7: np.eye(4)}
    world_from_board[7][:3, 3] = [0.02, -0.01, 0.05]
    corners = {}
    for c, serial in enumerate(serials):
        frames, ids = [], []
        for frame in (3, 7):
            keep = [i for i in range(len(board)) if not (c == 0 and frame == 7 and i == 5)]
            frames += [frame] * len(keep)
            ids += keep
        frames, ids = np.array(frames), np.array(ids)
        world = np.array([world_from_board[f][:3, :3] @ board[i] + world_from_board[f][:3, 3]
                          for f, i in zip(frames, ids, strict=True)])
        corners[serial] = (frames, ids, cameras[serial].project(world) + 0.01)
    # Corner 5 of frame 7 seen by cameras 1 and 2 only; drop it from camera 2 too: then one view, no point.
    frames, ids, px = corners[serials[2]]
    keep = ~((frames == 7) & (ids == 5))
    corners[serials[2]] = (frames[keep], ids[keep], px[keep])
    points = board_points({s: cameras[s] for s in serials}, world_from_board, board, corners)
    assert len(points.xyz) == 2 * len(board) - 1
    np.testing.assert_allclose(points.xyz[0], board[0], atol=1e-12)
    np.testing.assert_allclose(points.error_px, np.sqrt(2) * 0.01, atol=1e-6)
    lonely = points.images[serials[1]]
    frames, ids, _ = corners[serials[1]]
    assert lonely.point_index[(frames == 7) & (ids == 5)].tolist() == [-1]
    assert (points.images[serials[0]].point_index >= 0).all()
