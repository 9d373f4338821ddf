"""`gsdata calibrate` on an ingested CI rig (4 cameras, every fault, so one camera is missing): the step's
outputs, `gsdata eval --stage calibration`, the exports read back, and bad input failing the item."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest
from conftest import run_cli

from capture.calibration.exports import read_nersemble, read_transforms_world_2_cam
from capture.calibration.steps import corners_file, picture_file, report_file
from gsdata import schema
from gsdata.layout import Layout
from gsdata.records.cameras import read_cameras_json
from gsdata.rig import read_rig
from gsdata.validate import validate_root
from synth.eval.calibration import BoardTruth, UsedCornersFile, align_rigid, corner_errors_px

BOARD_POSES = 40
"""The synthetic rig's default number of board poses (SynthRigConfig.board_poses)."""


@pytest.fixture(scope="module")
def rig(ci_rig: Path) -> Path:
    from synth.config import SynthRigConfig

    assert SynthRigConfig().board_poses == BOARD_POSES
    return ci_rig


@pytest.fixture(scope="module")
def root(ci_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of the ingested CI rig, then calibrated."""
    root = tmp_path_factory.mktemp("calibration_root") / "data"
    shutil.copytree(ci_root, root, ignore=shutil.ignore_patterns("lock"))
    rc, _, err = run_cli("calibrate", "--root", str(root), "--subject", "S1")
    assert rc == 0, err
    return root


def _copy(root: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "data"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns("lock"))
    return copy


def test_the_step_writes_cameras_report_and_pictures(root):
    layout = Layout(root)
    cameras = read_cameras_json(layout.cameras_file("S1"))
    assert list(cameras) == read_rig(layout.rig_file("S1")).serials and len(cameras) == 3
    for camera in cameras.values():
        assert (camera.width, camera.height) == (640, 440)
        assert 0.9 < np.linalg.norm(camera.centre) < 1.1
    stage_report = schema.read(layout.report("calibrate", "S1"), "stage-report")
    metrics = stage_report["metrics"]
    assert metrics["cameras"] == 3 and 0.005 < metrics["reproj_rms_px"] < 0.05
    assert metrics["held_out_rms_px"] < 1.5 * metrics["reproj_rms_px"]
    assert sorted(stage_report["pictures"]) == sorted(layout.relative(picture_file(layout, "S1", name))
                                                       for name in ("residual_histograms", "camera_frustums"))
    for picture in stage_report["pictures"]:
        image = cv2.imread(str(layout.absolute(picture)))
        assert image is not None and image.shape[0] >= 200 and image.std() > 5
    report = schema.read(report_file(layout, "S1"), "calibration-report")
    found, _ = validate_root(root)
    assert not [f for f in found if f[0].startswith(("reports/calibrate/", "subjects/S1/export/"))], found
    assert [c["serial"] for c in report["cameras"]] == list(cameras)
    assert all(c["views_used"] >= 10 for c in report["cameras"])
    assert report["rms_px"] == pytest.approx(metrics["reproj_rms_px"])


def test_a_second_run_is_fresh(root):
    rc, _, err = run_cli("calibrate", "--root", str(root))
    assert rc == 0, err
    assert " 0 ran," in err


def test_eval_reports_every_metric_and_the_fit_matches_the_noise(rig, root):
    rc, out, err = run_cli("eval", "--root", str(root), "--gt", str(rig / "ground_truth"), "--stage", "calibration",
                           "--json")
    assert rc == 0, err
    m = json.loads(out)["calibration"]["metrics"]
    names = ("reproj_rms_px", "corner_noise_px", "rot_err_deg_max", "center_err_mm_max", "focal_err_pct_max",
             "pp_err_px_max")
    assert all(isinstance(m[name], float) and np.isfinite(m[name]) for name in names)
    assert abs(m["reproj_rms_px"] - m["corner_noise_px"]) < 0.10 * m["corner_noise_px"]
    # The goals. Measured on this rig: 0.022 deg, 0.039 mm, 0.0067 %, principal point 0.53 px (what
    # the 640 x 440 images and the 24-corner board determine least well).
    assert m["rot_err_deg_max"] < 0.05 and m["center_err_mm_max"] < 0.5 and m["focal_err_pct_max"] < 0.1
    assert m["pp_err_px_max"] < 1.5


def test_corner_noise_is_measured_against_the_true_corners(rig, root):
    layout = Layout(root)
    used = UsedCornersFile.read(corners_file(layout, "S1"))
    truth = BoardTruth.read(rig / "ground_truth" / "board.npz")
    errors = corner_errors_px(used, truth)
    assert len(errors) == len(used.serial) > 500
    assert 0.005 < np.sqrt(np.mean(errors**2)) < 0.05
    shifted = UsedCornersFile(used.serial, used.frame, used.corner_id, used.detected_px + [0.3, 0.4],
                              used.residual_px)
    assert np.sqrt(np.mean(corner_errors_px(shifted, truth) ** 2)) > 0.4


def test_exports_read_back(root):
    layout = Layout(root)
    cameras = read_cameras_json(layout.cameras_file("S1"))
    binary, text = layout.colmap_export("S1")
    assert (binary / "cameras.bin").exists() and (text / "cameras.txt").exists()
    for folder in (binary, text):
        reconstruction = pycolmap.Reconstruction(str(folder))
        assert reconstruction.num_images() == len(cameras)
        for image in reconstruction.images.values():
            camera = cameras[image.name.removesuffix(".png")]
            assert np.allclose(image.cam_from_world().matrix(), camera.world_2_cam.matrix[:3], atol=1e-9)
            params = reconstruction.cameras[image.camera_id].params
            assert np.allclose(params[:4], [camera.K[0, 0], camera.K[1, 1], camera.K[0, 2] + 0.5, camera.K[1, 2] + 0.5])
        # points3D: the board corners kept in two or more cameras; every track element is a 2D point of an
        # image that sees the point (COLMAP's own projection lands on it).
        assert reconstruction.num_points3D() > 300
        worst = 0.0
        for point_id, point in reconstruction.points3D.items():
            assert point.track.length() >= 2
            for element in point.track.elements:
                image = reconstruction.images[element.image_id]
                point2d = image.points2D[element.point2D_idx]
                assert point2d.point3D_id == point_id
                camera = reconstruction.cameras[image.camera_id]
                projected = np.asarray(camera.img_from_cam(image.cam_from_world() * point.xyz)).ravel()
                worst = max(worst, float(np.linalg.norm(projected - point2d.xy)))
        assert worst < 0.5, worst
    poses, K = read_nersemble(layout.nersemble_camera_params("S1"))
    assert set(poses) == set(cameras)
    assert K[0, 0] == K[1, 1] and (K[0, 2], K[1, 2]) == (319.5, 219.5)
    for serial, camera in cameras.items():
        assert poses[serial].allclose(camera.world_2_cam, atol=1e-12)
    transforms = read_transforms_world_2_cam(layout.export_dir("S1", "transforms") / "transforms_train.json")
    assert set(transforms) == set(cameras)
    for serial, camera in cameras.items():
        assert transforms[serial].allclose(camera.world_2_cam, atol=1e-9)


def test_a_wrong_board_dictionary_fails_the_item_naming_the_cameras(root, tmp_path):
    copy = _copy(root, tmp_path)
    rc, _, err = run_cli("calibrate", "--root", str(copy), "--board.dictionary", "DICT_6X6_250")
    assert rc == 1
    serials = read_rig(Layout(copy).rig_file("S1")).serials
    assert "1 failed" in err and "BoardConfigError" in err
    assert f"camera(s) {', '.join(serials)}: no ArUco marker of DICT_6X6_250" in err
    # The failed run published nothing: the earlier calibration is still there.
    assert read_cameras_json(Layout(copy).cameras_file("S1"))


def test_a_camera_with_too_few_board_views_is_named(root, tmp_path):
    copy = _copy(root, tmp_path)
    layout = Layout(copy)
    serial = read_rig(layout.rig_file("S1")).serials[1]
    for path in sorted((layout.capture_dir("S1", "charuco") / serial).glob("*.png"))[2:]:
        path.unlink()
    rc, _, err = run_cli("calibrate", "--root", str(copy))
    assert rc == 1
    assert f"TooFewDetectionsError: camera {serial}:" in err


def test_an_invalid_board_config_names_the_field(root):
    rc, _, err = run_cli("calibrate", "--root", str(root), "--board.marker-length-m", "0.05", "--dry-run")
    assert rc == 2
    assert "marker_length_m" in err and "Traceback" not in err


def _moved(cameras, world_from_new: np.ndarray):
    """The same cameras expressed in another world frame (new = inverse(world_from_new) @ world)."""
    from gsdata.geometry.camera import CalibratedCamera, opencv_pose

    return {s: CalibratedCamera(c.width, c.height, c.K, c.dist, opencv_pose(c.world_2_cam.matrix @ world_from_new))
            for s, c in cameras.items()}


@pytest.mark.parametrize("n_cameras", [4, 2], ids=["kabsch", "rotations"])
def test_the_rigid_alignment_undoes_a_change_of_world_frame(n_cameras):
    from gsdata.geometry.camera import CalibratedCamera, opencv_pose
    from synth.cameras import rig_cameras
    from synth.eval.calibration import camera_errors

    truth = {c.serial: CalibratedCamera(c.width, c.height, c.K, c.dist, opencv_pose(c.world_2_cam))
             for c in rig_cameras(n_cameras, seed=0)}
    world_from_new = np.eye(4)
    world_from_new[:3, :3] = cv2.Rodrigues(np.array([0.3, -1.2, 0.5]))[0]
    world_from_new[:3, 3] = [0.1, -0.2, 0.05]
    estimated = _moved(truth, world_from_new)
    alignment = align_rigid(estimated, truth)
    assert alignment.method == ("kabsch" if n_cameras >= 3 else "rotations")
    assert np.allclose(alignment.R, world_from_new[:3, :3], atol=1e-9)
    assert np.allclose(alignment.t, world_from_new[:3, 3], atol=1e-9)
    errors = camera_errors(estimated, truth)
    assert errors.rotation_deg.max() < 1e-5 and errors.centre_mm.max() < 1e-6
    nudged = dict(estimated)
    serial = next(iter(nudged))
    camera = nudged[serial]
    K = camera.K.copy()
    K[0, 0] *= 1.002
    K[0, 2] += 1.5
    nudged[serial] = CalibratedCamera(camera.width, camera.height, K, camera.dist, camera.world_2_cam)
    errors = camera_errors(nudged, truth)
    assert errors.focal_pct.max() == pytest.approx(0.2) and errors.principal_px.max() == pytest.approx(1.5)
