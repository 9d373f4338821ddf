"""Photo-consistent depth: landmarks moved along the reference view's ray onto a textured surface."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from capture.calibration.camera import CalibratedCamera, opencv_pose
from tests.tracking.test_landmarks_triangulate import look_at
from tracking.landmarks.config import LandmarksConfig
from tracking.landmarks.multiview import multiview_landmarks
from tracking.landmarks.photo_depth import CONTOUR, photo_depth
from tracking.landmarks.records import DETECTED, CameraLandmarks, SequenceLandmarks
from tracking.landmarks.triangulate import project, undistort

RADIUS = 0.1
"""The surface: a sphere at the origin, its textured cap towards the cameras (+z)."""
W, H = 640, 440


def cameras_at(degrees: tuple[float, ...]) -> list[CalibratedCamera]:
    K = np.array([[1200.0, 0, 320], [0, 1200.0, 220], [0, 0, 1]])
    dist = np.array([-0.08, 0.03, 0.0005, -0.0005, 0.0])
    out = []
    for angle in np.radians(degrees):
        centre = np.array([np.sin(angle), 0.03, np.cos(angle)])
        out.append(CalibratedCamera(W, H, K, dist, opencv_pose(look_at(centre, np.zeros(3)))))
    return out


def texture(points: np.ndarray, seed: int = 0) -> np.ndarray:
    """Grey values (0-255) of a smooth random pattern (features 3-15 mm across) at (N, 3) points."""
    rng = np.random.default_rng(seed)
    value = np.full(len(points), 128.0)
    for _ in range(24):
        k = rng.normal(size=3)
        k *= rng.uniform(400.0, 2000.0) / np.linalg.norm(k)  # rad/m
        value += rng.uniform(8.0, 20.0) * np.sin(points @ k + rng.uniform(0, 2 * np.pi))
    return np.clip(value, 0.0, 255.0)


def render(camera: CalibratedCamera, seed: int = 0, flat: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The sphere seen by `camera`: (H, W) float32 grey image (background 40) and its (H, W) alpha."""
    ys, xs = np.mgrid[0:H, 0:W]
    normalised = undistort(camera, np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64))
    rot = camera.world_2_cam.matrix[:3, :3]
    rays = np.column_stack([normalised, np.ones(len(normalised))]) @ rot
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    centre = camera.centre
    b = rays @ centre
    disc = b * b - (centre @ centre - RADIUS ** 2)
    hit = disc > 0
    s = -b - np.sqrt(np.where(hit, disc, 0.0))
    points = centre + s[:, None] * rays
    grey = np.full(len(rays), 40.0)
    grey[hit] = 128.0 if flat else texture(points[hit], seed)
    return grey.reshape(H, W).astype(np.float32), hit.reshape(H, W).astype(np.float32)


def face_points(rng: np.random.Generator) -> np.ndarray:
    """(68, 3) points on the sphere's cap, eyes and mouth corners where a face has them (facing +z)."""
    xy = rng.uniform(-0.045, 0.045, size=(68, 2))
    xy[36:42] = [-0.03, 0.03] + rng.normal(scale=0.004, size=(6, 2))
    xy[42:48] = [0.03, 0.03] + rng.normal(scale=0.004, size=(6, 2))
    xy[48], xy[54] = [-0.025, -0.035], [0.025, -0.035]
    z = np.sqrt(RADIUS ** 2 - (xy ** 2).sum(axis=1))
    return np.column_stack([xy, z])


def scene(degrees: tuple[float, ...], n_frames: int = 2, seed: int = 0, flat: bool = False):  # noqa: ANN201
    """Cameras, true points (T, 68, 3), their pixels (C, T, 68, 2), images and mattes per view."""
    rng = np.random.default_rng(seed)
    cameras = cameras_at(degrees)
    truth = np.stack([face_points(rng) for _ in range(n_frames)])
    pixels = np.stack([np.stack([project(cam, truth[k])[0] for k in range(n_frames)]) for cam in cameras])
    renders = [render(cam, flat=flat) for cam in cameras]
    return cameras, truth, pixels, [r[0] for r in renders], [r[1] for r in renders]


def pushed_in_depth(truth: np.ndarray, camera: CalibratedCamera, seed: int = 1) -> np.ndarray:
    """The true points moved along the camera's rays by up to 8 mm (a triangulation's depth error)."""
    rays = truth - camera.centre
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    shift = np.random.default_rng(seed).uniform(-0.008, 0.008, size=truth.shape[:2])
    return truth + shift[..., None] * rays


def run(cameras, truth, pixels, images, mattes, start, config=None, with_mattes=True):  # noqa: ANN001, ANN201
    C, T = pixels.shape[:2]
    return photo_depth(start, pixels, np.ones((C, T), bool), np.ones((T, 68, C), bool), cameras,
                       lambda view, frame: images[view], config or LandmarksConfig(), 1,
                       (lambda view, frame: mattes[view]) if with_mattes else None)


def test_points_move_onto_the_surface_along_the_reference_ray() -> None:
    cameras, truth, pixels, images, mattes = scene((-40.0, -20.0, 0.0, 20.0))
    start = pushed_in_depth(truth, cameras[2])
    out = run(cameras, truth, pixels, images, mattes, start, with_mattes=False)
    assert (out.reference == 2).all()  # the camera the face looks at
    inner = slice(CONTOUR, 68)
    assert out.refined[:, inner].all() and not out.refined[:, :CONTOUR].any()
    err_mm = np.linalg.norm(out.points - truth, axis=-1) * 1000
    before_mm = np.linalg.norm(start - truth, axis=-1) * 1000
    assert np.median(before_mm[:, inner]) > 3.0
    # what is left is the patch's plane against the sphere's slant (up to 40 deg at the cap's edge)
    assert np.median(err_mm[:, inner]) < 0.3 and np.percentile(err_mm[:, inner], 95) < 0.8
    assert err_mm[:, inner].max() < 1.5
    assert np.array_equal(out.points[:, :CONTOUR], start[:, :CONTOUR])  # no matte: the contour stays
    assert np.median(out.score[:, inner]) > 0.8

    with_matte = run(cameras, truth, pixels, images, mattes, start)
    assert with_matte.refined.all()
    assert np.median(np.linalg.norm(with_matte.points - truth, axis=-1)[:, :CONTOUR]) * 1000 < 0.3


def test_only_views_near_the_reference_are_matched() -> None:
    """A 40 deg neighbour is beyond photo_max_angle_deg: alone with it the points keep their depth;
    allowed, it is matched."""
    cameras, truth, pixels, images, mattes = scene((0.0, 40.0))
    start = pushed_in_depth(truth, cameras[0])
    out = run(cameras, truth, pixels, images, mattes, start)
    assert not out.refined.any() and (out.reference == -1).all() and np.array_equal(out.points, start)
    wide = run(cameras, truth, pixels, images, mattes, start, LandmarksConfig(photo_max_angle_deg=45.0))
    assert wide.refined[:, CONTOUR:].mean() > 0.7
    err_mm = np.linalg.norm(wide.points - truth, axis=-1)[wide.refined] * 1000
    assert np.median(err_mm) < 0.5


def test_featureless_or_mismatched_patches_keep_their_triangulated_depth() -> None:
    cameras, truth, pixels, images, mattes = scene((-20.0, 0.0), flat=True)
    start = pushed_in_depth(truth, cameras[1])
    flat = run(cameras, truth, pixels, images, mattes, start)
    assert not flat.refined.any() and np.array_equal(flat.points, start)

    cameras, truth, pixels, images, mattes = scene((-20.0, 0.0))
    other, _ = render(cameras[0], seed=7)  # the neighbour shows another surface
    mismatched = run(cameras, truth, pixels, [other, images[1]], mattes, start)
    assert mismatched.refined.mean() < 0.1


def test_unreadable_images_skip_the_frame_and_the_search_range_is_honoured() -> None:
    cameras, truth, pixels, images, mattes = scene((-20.0, 0.0), n_frames=3)
    start = pushed_in_depth(truth, cameras[1])
    C, T = pixels.shape[:2]

    def read(view: int, frame: int):  # noqa: ANN202
        return None if frame == 1 and view == 0 else images[view]

    out = photo_depth(start, pixels, np.ones((C, T), bool), np.ones((T, 68, C), bool), cameras, read,
                      LandmarksConfig(), 1, None)
    assert out.reference.tolist() == [1, -1, 1] and not out.refined[1].any()
    assert np.array_equal(out.points[1], start[1])
    # a range narrower than the depth error: the peak is on its edge, so the points stay
    narrow = run(cameras, truth, pixels, images, mattes, start, replace(LandmarksConfig(), photo_range_mm=1.0))
    far = np.abs(np.linalg.norm(start - truth, axis=-1)) > 0.002
    assert not narrow.refined[far].any()


def test_multiview_keeps_the_triangulated_points_beside_the_refined_ones(tmp_path) -> None:  # noqa: ANN001
    cameras, truth, pixels, images, mattes = scene((-20.0, 0.0, 20.0))
    rng = np.random.default_rng(3)
    records = []
    for i, cam in enumerate(cameras):
        r = CameraLandmarks.empty(f"c{i}", len(truth))
        r.points[:] = pixels[i] + rng.normal(scale=0.6, size=pixels[i].shape)  # a detector's noise
        r.confidence[:], r.status[:] = 0.9, DETECTED
        records.append(r)
    config = LandmarksConfig(ransac_threshold_px=5.0)
    plain = multiview_landmarks(records, cameras, 30.0, config).landmarks
    assert not plain.depth_refined.any() and np.array_equal(plain.points_raw, plain.points_triangulated)
    result = multiview_landmarks(records, cameras, 30.0, config, read_gray=lambda v, k: images[v],
                                 read_matte=lambda v, k: mattes[v])
    seq = result.landmarks
    assert result.depth_refined == int(seq.depth_refined.sum()) > 0.9 * seq.depth_refined.size
    err_refined = np.linalg.norm(seq.points_raw - truth, axis=-1)[seq.depth_refined]
    err_triangulated = np.linalg.norm(seq.points_triangulated - truth, axis=-1)[seq.depth_refined]
    assert np.array_equal(seq.points_triangulated, plain.points_triangulated)
    assert np.median(err_refined) < np.median(err_triangulated)
    path = tmp_path / "landmarks_3d.npz"
    seq.save(path)
    back = SequenceLandmarks.load(path)
    assert np.array_equal(back.depth_refined, seq.depth_refined)
    assert np.array_equal(back.points_triangulated, seq.points_triangulated)


def test_files_without_the_refinement_arrays_still_load(tmp_path) -> None:  # noqa: ANN001
    T, C = 2, 3
    arrays = dict(serials=np.array(["a", "b", "c"]), points=np.zeros((T, 68, 3), np.float32),
                  points_raw=np.ones((T, 68, 3), np.float32), inliers=np.ones((T, 68, C), bool),
                  reprojection_px=np.zeros((T, 68, C), np.float32), views=np.zeros((C, T, 68, 2), np.float32),
                  view_status=np.full((C, T), "detected"))
    np.savez(tmp_path / "old.npz", **arrays)
    old = SequenceLandmarks.load(tmp_path / "old.npz")
    assert np.array_equal(old.points_triangulated, old.points_raw) and not old.depth_refined.any()
    np.savez(tmp_path / "bad.npz", **arrays, depth_refined=np.zeros((T, 60), bool))
    with pytest.raises(ValueError, match=r"bad\.npz.*depth_refined"):
        SequenceLandmarks.load(tmp_path / "bad.npz")
