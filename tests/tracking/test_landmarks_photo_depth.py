"""Photo-consistent depth: landmarks moved along the reference view's ray onto a textured surface."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gsdata.geometry.camera import CalibratedCamera, opencv_pose
from tests.tracking.test_landmarks_triangulate import look_at
from tracking.landmarks.config import LandmarksConfig
from tracking.landmarks.multiview import multiview_landmarks
from tracking.landmarks.photo_depth import CONTOUR, photo_depth
from tracking.landmarks.records import DETECTED, CameraLandmarks, SequenceLandmarks
from tracking.landmarks.triangulate import project, undistort

RADIUS = 0.1
"""The surface: a sphere at the origin, its textured cap towards the cameras (+z)."""
W, H = 640, 440
MOUTH = (0.02, 0.006, -0.035)
"""An open mouth: its opening's half-width, half-height and centre height (metres, on the cap)."""
TEETH_MM = 12.0
"""How far behind the lips the open mouth shows another surface."""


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


def render(camera: CalibratedCamera, seed: int = 0, flat: bool = False, open_mouth: bool = False
           ) -> tuple[np.ndarray, np.ndarray]:
    """The sphere seen by `camera`: (H, W) float32 grey image (background 40) and its (H, W) alpha. With
    `open_mouth`, rays through the MOUTH opening see a plane TEETH_MM behind it, textured otherwise and with
    three times the contrast."""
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
    if open_mouth:
        half_w, half_h, y0 = MOUTH
        inside = hit & ((points[:, 0] / half_w) ** 2 + ((points[:, 1] - y0) / half_h) ** 2 < 1.0)
        wall_z = np.sqrt(RADIUS ** 2 - y0 ** 2) - TEETH_MM / 1000.0
        wall = centre + ((wall_z - centre[2]) / rays[inside, 2])[:, None] * rays[inside]
        grey[inside] = np.clip(128.0 + 3.0 * (texture(wall, seed + 11) - 128.0), 0.0, 255.0)  # teeth: contrasty
    return grey.reshape(H, W).astype(np.float32), hit.reshape(H, W).astype(np.float32)


def face_points(rng: np.random.Generator, open_mouth: bool = False) -> np.ndarray:
    """(68, 3) points on the sphere's cap, eyes and lips where a face has them (facing +z); with
    `open_mouth` the inner lips on the MOUTH opening's edge."""
    xy = rng.uniform(-0.045, 0.045, size=(68, 2))
    xy[:48, 1] = rng.uniform(-0.02, 0.045, size=48)  # clear of the mouth
    xy[36:42] = [-0.03, 0.03] + rng.normal(scale=0.004, size=(6, 2))
    xy[42:48] = [0.03, 0.03] + rng.normal(scale=0.004, size=(6, 2))
    outer = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)  # 48-59 from the left corner, upper lip first
    xy[48:60] = np.column_stack([-0.025 * np.cos(outer), -0.035 + 0.008 * np.sin(outer)])
    inner = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)  # 60-67 likewise
    xy[60:68] = np.column_stack([-0.02 * np.cos(inner), -0.035 + 0.003 * np.sin(inner)])
    xy[48:68] += rng.normal(scale=0.001, size=(20, 2))
    if open_mouth:
        half_w, half_h, y0 = MOUTH
        xy[48:60] = np.column_stack([-(half_w + 0.005) * np.cos(outer), y0 + (half_h + 0.006) * np.sin(outer)])
        xy[60:68] = np.column_stack([-half_w * 1.02 * np.cos(inner), y0 + half_h * 1.02 * np.sin(inner)])
    z = np.sqrt(RADIUS ** 2 - (xy ** 2).sum(axis=1))
    return np.column_stack([xy, z])


def scene(degrees: tuple[float, ...], n_frames: int = 2, seed: int = 0, flat: bool = False,
          open_mouth: bool = False):
    """Cameras, true points (T, 68, 3), their pixels (C, T, 68, 2), images and mattes per view."""
    rng = np.random.default_rng(seed)
    cameras = cameras_at(degrees)
    truth = np.stack([face_points(rng, open_mouth) for _ in range(n_frames)])
    pixels = np.stack([np.stack([project(cam, truth[k])[0] for k in range(n_frames)]) for cam in cameras])
    renders = [render(cam, flat=flat, open_mouth=open_mouth) for cam in cameras]
    return cameras, truth, pixels, [r[0] for r in renders], [r[1] for r in renders]


def pushed_in_depth(truth: np.ndarray, camera: CalibratedCamera, seed: int = 1) -> np.ndarray:
    """The true points moved along the camera's rays by up to 8 mm (a triangulation's depth error)."""
    rays = truth - camera.centre
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    shift = np.random.default_rng(seed).uniform(-0.008, 0.008, size=truth.shape[:2])
    return truth + shift[..., None] * rays


def run(cameras, truth, pixels, images, mattes, start, config=None, with_mattes=True):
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


def test_references_near_the_first_average_out_the_detector_noise() -> None:
    """Each reference view moves its own (noisy) detections onto the surface; averaging views within
    photo_reference_angle_deg of the most frontal one lowers the error, a view further round is not used,
    and the jaw contour comes from the first reference alone."""
    cameras, truth, pixels, images, mattes = scene((-12.0, 0.0, 12.0), n_frames=3)
    noisy = pixels + np.random.default_rng(5).normal(scale=1.0, size=pixels.shape)  # each view's detector
    start = pushed_in_depth(truth, cameras[1])
    one = run(cameras, truth, noisy, images, mattes, start, LandmarksConfig(photo_references=1))
    three = run(cameras, truth, noisy, images, mattes, start, LandmarksConfig(photo_references=3))
    assert (one.reference == 1).all() and (three.reference == 1).all()
    inner = slice(CONTOUR, 68)
    err_one = np.linalg.norm(one.points - truth, axis=-1)[:, inner] * 1000
    err_three = np.linalg.norm(three.points - truth, axis=-1)[:, inner] * 1000
    assert np.median(err_three) < 0.8 * np.median(err_one)
    assert np.array_equal(three.points[:, :CONTOUR], one.points[:, :CONTOUR])

    near = run(cameras, truth, noisy, images, mattes, start, LandmarksConfig(photo_references=3,
                                                                             photo_reference_angle_deg=8.0))
    assert np.array_equal(near.points, one.points)  # the 12 deg views are too far round to be references


def test_the_mouth_opening_is_masked_and_the_inner_lips_stay_on_the_lips() -> None:
    """Through the open mouth the views see a surface TEETH_MM behind the lips, and the opening's edge moves
    with the view: the inner lips (on that edge) match on the lips' side of their patches. Where the
    detector puts them on the teeth instead, photo_lip_depth_mm keeps them near their outer partners."""
    cameras, truth, pixels, images, mattes = scene((-20.0, 0.0, 20.0), open_mouth=True)
    start = pushed_in_depth(truth, cameras[1])
    out = run(cameras, truth, pixels, images, mattes, start)
    lips = slice(60, 68)
    assert out.refined[:, lips].mean() > 0.8
    err_mm = np.linalg.norm(out.points - truth, axis=-1)[:, lips][out.refined[:, lips]] * 1000
    # (unmasked, fewer than half move and some by 8 mm; what is left is the octagon the 8 points outline
    # against the elliptic opening)
    assert np.median(err_mm) < 1.2 and err_mm.max() < 2.0

    # the detector's inner lips on the teeth: 3.5 mm inside the opening's edge, on the plane behind
    half_w, half_h, y0 = MOUTH
    inner = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
    wall_z = np.sqrt(RADIUS ** 2 - y0 ** 2) - TEETH_MM / 1000.0
    teeth = np.column_stack([-(half_w - 0.0035) * np.cos(inner), y0 + (half_h - 0.0035) * np.sin(inner),
                             np.full(8, wall_z)])
    on_teeth = pixels.copy()
    for c, camera in enumerate(cameras):
        on_teeth[c, :, lips] = project(camera, teeth)[0]
    reference = cameras[1]
    axis = reference.world_2_cam.matrix[2, :3]
    partners = [48, 50, 51, 52, 54, 58, 57, 56]
    for bound, deep in ((6.0, False), (40.0, True)):
        got = run(cameras, truth, on_teeth, images, mattes, start, LandmarksConfig(photo_lip_depth_mm=bound))
        behind_mm = ((got.points[:, lips] - got.points[:, partners]) @ axis) * 1000  # + = further away
        moved = got.refined[:, lips]
        on_the_teeth = np.linalg.norm(got.points[:, lips] - teeth, axis=-1) < 0.001
        if deep:  # unbounded, most go to the teeth
            assert moved.mean() > 0.5 and on_the_teeth[moved].mean() > 0.8
        else:
            assert np.all(np.abs(behind_mm[moved]) <= bound + 0.5)
            teeth_behind_mm = ((teeth - got.points[:, partners]) @ axis) * 1000
            assert not (on_the_teeth & (teeth_behind_mm > bound + 0.5)).any()


def test_unreadable_images_skip_the_frame_and_the_search_range_is_honoured() -> None:
    cameras, truth, pixels, images, mattes = scene((-20.0, 0.0), n_frames=3)
    start = pushed_in_depth(truth, cameras[1])
    C, T = pixels.shape[:2]

    def read(view: int, frame: int):
        return None if frame == 1 and view == 0 else images[view]

    out = photo_depth(start, pixels, np.ones((C, T), bool), np.ones((T, 68, C), bool), cameras, read,
                      LandmarksConfig(), 1, None)
    assert out.reference.tolist() == [1, -1, 1] and not out.refined[1].any()
    assert np.array_equal(out.points[1], start[1])
    # a range narrower than the depth error: the peak is on its edge, so the points stay
    narrow = run(cameras, truth, pixels, images, mattes, start, replace(LandmarksConfig(), photo_range_mm=1.0))
    far = np.abs(np.linalg.norm(start - truth, axis=-1)) > 0.002
    assert not narrow.refined[far].any()


def test_multiview_keeps_the_triangulated_points_beside_the_refined_ones(tmp_path) -> None:
    cameras, truth, pixels, images, mattes = scene((-20.0, 0.0, 20.0))
    rng = np.random.default_rng(3)
    records = []
    for i, _cam in enumerate(cameras):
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


def test_files_without_the_refinement_arrays_still_load(tmp_path) -> None:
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
