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


def test_nersemble_camera_params_round_trip(cameras, tmp_path):
    path = tmp_path / "camera_params.json"
    write_nersemble(path, cameras)
    poses, Ks = read_nersemble(path)
    assert set(json.loads(path.read_text())) == {"world_2_cam", "intrinsics", "distortion"}
    for serial, camera in cameras.items():
        assert poses[serial].allclose(camera.world_2_cam, atol=1e-12)
        assert np.allclose(Ks[serial], camera.K)
    shared = {s: CalibratedCamera(c.width, c.height, next(iter(cameras.values())).K, c.dist, c.world_2_cam)
              for s, c in cameras.items()}
    write_nersemble(path, shared)
    assert np.asarray(json.loads(path.read_text())["intrinsics"]).shape == (3, 3)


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
    assert frame["fl_x"] == pytest.approx(camera.K[0, 0]) and frame["w"] == camera.width
    for path in paths:
        for serial, pose in read_transforms_world_2_cam(path).items():
            assert pose.allclose(cameras[serial].world_2_cam, atol=1e-12)
