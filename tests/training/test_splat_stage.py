"""`gsdata render-splats`: a PLY and a cameras.json in, a PNG out."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from gsdata.geometry.camera import CalibratedCamera
from gsdata.geometry.lens import DistortionModel
from gsdata.geometry.pose import Convention, Direction, Pose
from gsdata.records.cameras import write_cameras_json
from training.splat.mesh_init import gaussians_on_mesh
from training.splat.ply import write_ply

GSDATA = str(Path(sys.executable).with_name("gsdata"))


def _camera(dist: np.ndarray, model: DistortionModel) -> CalibratedCamera:
    matrix = np.array([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 1.0], [0, 0, 0, 1]])
    return CalibratedCamera(width=64, height=48, K=np.array([[120.0, 0, 31.5], [0, 120.0, 23.5], [0, 0, 1]]),
                            dist=dist, world_2_cam=Pose(matrix, Convention.OPENCV, Direction.WORLD_2_CAM), model=model)


def test_render_splats_writes_a_picture(tmp_path, scenes):
    write_ply(tmp_path / "head.ply", gaussians_on_mesh(*scenes["ellipsoid"](), count=800, seed=1))
    write_cameras_json(tmp_path / "cameras.json", {
        "cam0": _camera(np.zeros(5), DistortionModel.NONE),
        "cam1": _camera(np.array([0.1, 0, 0, 0, 0]), DistortionModel.OPENCV5)})
    base = [GSDATA, "render-splats", str(tmp_path / "head.ply"), "--cameras", str(tmp_path / "cameras.json")]
    done = subprocess.run(base + ["--camera", "cam0", "-o", str(tmp_path / "out.png"), "--background", "0",
                                  "--alpha"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    image = cv2.imread(str(tmp_path / "out.png"))
    alpha = cv2.imread(str(tmp_path / "out.alpha.png"), cv2.IMREAD_UNCHANGED)
    assert image.shape == (48, 64, 3) and alpha.shape == (48, 64)
    assert image[24, 32].max() > 30 and image[0, 0].max() == 0  # the head in the middle, black around it
    assert alpha[24, 32] > 200 and alpha[0, 0] == 0
    distorted = subprocess.run(base + ["--camera", "cam1", "-o", str(tmp_path / "bad.png")], capture_output=True,
                               text=True)
    assert distorted.returncode != 0 and "undistorted" in distorted.stderr and not (tmp_path / "bad.png").exists()
    unknown = subprocess.run(base + ["--camera", "cam9", "-o", str(tmp_path / "bad.png")], capture_output=True,
                             text=True)
    assert unknown.returncode != 0 and "cam9" in unknown.stderr and "cam0" in unknown.stderr
