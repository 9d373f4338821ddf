"""Small parts of FLAME fitting: projection with distortion, pyramid intrinsics, SH shading, the subject
file, frame selection and QA flags."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from gsdata.geometry.camera import CalibratedCamera, pyramid_intrinsics
from gsdata.geometry.pose import Convention, Direction, Pose
from tracking.fitting.appearance import initial_lighting, sh_basis, shade
from tracking.fitting.config import TrackConfig
from tracking.fitting.fit import SubjectFit
from tracking.fitting.observations import SequenceObservations
from tracking.fitting.qa import FrameQA
from tracking.fitting.run import frontal_camera, shape_frames
from tracking.fitting.views import make_views


def _camera(dist: list[float], yaw_deg: float = 10.0, width: int = 640, height: int = 440) -> CalibratedCamera:
    R = cv2.Rodrigues(np.array([0.05, np.radians(yaw_deg), 0.02]))[0]
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = R, [0.01, -0.02, 0.6]
    K = np.array([[900.0, 0, 318.7], [0, 905.0, 221.2], [0, 0, 1]])
    return CalibratedCamera(width=width, height=height, K=K, dist=np.array(dist),
                            world_2_cam=Pose(w2c, Convention.OPENCV, Direction.WORLD_2_CAM))


@pytest.mark.parametrize("dist", [[0.0] * 5, [-0.12, 0.08, 4e-4, -3e-4, 0.01],
                                  [-0.1, 0.05, 2e-4, 1e-4, 0.0, 0.02, -0.01, 0.003]])
def test_projection_matches_opencv(dist: list[float]) -> None:
    camera = _camera(dist)
    view = make_views([("c", camera)], 1, torch.float64)[0]
    points = np.random.default_rng(0).uniform(-0.12, 0.12, (50, 3))
    w2c = camera.world_2_cam.matrix
    expected, _ = cv2.projectPoints(points, cv2.Rodrigues(w2c[:3, :3])[0], w2c[:3, 3], camera.K, camera.dist)
    got = view.project(torch.from_numpy(points)).numpy()
    assert np.abs(got - expected.reshape(-1, 2)).max() < 1e-6


def test_pyramid_intrinsics_follow_area_downsampling() -> None:
    """A bright pixel block at full resolution lands where the small image's K projects its centre."""
    K = np.array([[800.0, 0, 300.0], [0, 800.0, 200.0], [0, 0, 1]])
    image = np.zeros((440, 640), np.float32)
    image[120:124, 200:204] = 1.0  # centre (201.5, 121.5) in OpenCV pixel coordinates
    for d in (2, 4):
        small = cv2.resize(image, (640 // d, 440 // d), interpolation=cv2.INTER_AREA)
        rows, cols = np.nonzero(small)
        w = small[rows, cols]
        centre = np.array([(cols * w).sum() / w.sum(), (rows * w).sum() / w.sum()])
        Ks = pyramid_intrinsics(K, d)
        ray = np.linalg.solve(K, [201.5, 121.5, 1.0])
        assert np.allclose((Ks @ ray)[:2], centre, atol=1e-6)


def test_sh_constant_light_and_shading() -> None:
    normals = torch.nn.functional.normalize(torch.randn(100, 3), dim=-1)
    sh = initial_lighting(0.8)
    assert torch.allclose(shade(torch.full((100, 3), 0.5), normals, sh), torch.full((100, 3), 0.4), atol=1e-6)
    basis = sh_basis(normals)
    assert basis.shape == (100, 9)
    # band-1 coefficients on y light from above: brighter for normals pointing up
    sh[2, :] = 0.5  # SH index 2 multiplies z in this basis order (y, z, x)
    up, down = torch.tensor([[0.0, 0.0, 1.0]]), torch.tensor([[0.0, 0.0, -1.0]])
    assert float(shade(torch.ones(1, 3), up, sh)[0, 0]) > float(shade(torch.ones(1, 3), down, sh)[0, 0])


def test_subject_fit_round_trip_and_missing_key(tmp_path: Path) -> None:
    fit = SubjectFit(shape=np.arange(5, dtype=np.float32), albedo=np.full((7, 3), 0.3, np.float32),
                     sh=np.zeros((9, 3), np.float32), flame_version="synthetic")
    fit.save(tmp_path / "s.npz")
    back = SubjectFit.load(tmp_path / "s.npz")
    assert np.array_equal(back.shape, fit.shape) and back.flame_version == "synthetic"
    assert back.landmark_offsets is None
    offsets = np.full((68, 3), 0.002, np.float32)
    SubjectFit(fit.shape, fit.albedo, fit.sh, "synthetic", landmark_offsets=offsets).save(tmp_path / "o.npz")
    assert np.array_equal(SubjectFit.load(tmp_path / "o.npz").landmark_offsets, offsets)
    np.savez(tmp_path / "bad.npz", shape=fit.shape)
    with pytest.raises(ValueError, match=r"bad.npz: keys \['albedo', 'sh', 'flame_version'\] missing"):
        SubjectFit.load(tmp_path / "bad.npz")


def _obs(name: str, n: int, valid_views: np.ndarray) -> SequenceObservations:
    lmk3d = np.zeros((n, 68, 3), np.float32)
    lmk3d[n // 3] = np.nan  # one frame without triangulated landmarks
    return SequenceObservations(subject="S", sequence=name, views=(), n_frames=n,
                                lmk2d=np.zeros((2, n, 68, 2), np.float32), lmk2d_weight=np.ones((2, n, 68), np.float32),
                                lmk3d=lmk3d, valid=valid_views, read_image=lambda c, t: None,
                                read_matte=lambda c, t: None)


def test_shape_frames_spread_over_sequences_and_skip_unusable() -> None:
    valid = np.ones((2, 30), bool)
    valid[1, 10:20] = False  # one view only: unusable
    a, b = _obs("A", 30, valid), _obs("B", 12, np.ones((2, 12), bool))
    refs = shape_frames([a, b], 5)
    assert [r.obs.sequence for r in refs].count("A") == 3 and [r.obs.sequence for r in refs].count("B") == 2
    for r in refs:
        assert r.obs.valid[:, r.frame].sum() >= 2 and np.isfinite(r.obs.lmk3d[r.frame]).all()
    with pytest.raises(ValueError, match="no frame"):
        shape_frames([_obs("C", 5, np.zeros((2, 5), bool))], 3)


def test_qa_flags_frames_over_thresholds() -> None:
    qa = FrameQA(lmk_reproj_px=np.array([1.0, 12.0, 1.0, 1.0]), silhouette_iou=np.array([0.97, 0.97, 0.5, np.nan]),
                 photometric=np.array([0.01, 0.01, 0.01, np.nan]))
    assert qa.flagged(TrackConfig()) == [1, 2, 3]
    assert qa.summary()["silhouette_iou_mean"] == pytest.approx((0.97 * 2 + 0.5) / 3)


def test_frontal_camera_is_the_one_along_the_mean_view() -> None:
    cameras = {f"c{i}": _camera([0.0] * 5, yaw_deg=y) for i, y in enumerate((-40.0, -5.0, 30.0))}
    assert frontal_camera(cameras) == "c1"
