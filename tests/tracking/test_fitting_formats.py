"""FLAME parameter files (GaussianAvatars flame_param, NeRSemble tracking npz) and the GaussianAvatars export.

The export is read back by a reader written here from the documented GaussianAvatars layout (json, numpy
and cv2 only), not by the writer's code.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from gsdata.geometry.camera import CalibratedCamera
from gsdata.geometry.pose import Convention, Direction, Pose
from tracking.fitting.formats import (
    FlameFileError,
    flame_param_arrays,
    read_flame_param,
    read_tracking_npz,
    write_canonical_flame_param,
    write_flame_param,
    write_tracking_npz,
)
from tracking.fitting.gaussian_avatars import (
    ExportSequence,
    GaussianAvatarsExportError,
    export_gaussian_avatars,
)
from tracking.fitting.params import FlameSequence

POSE_KEYS = {"translation": 3, "rotation": 3, "neck_pose": 3, "jaw_pose": 3, "eyes_pose": 6}


def make_sequence(n_frames: int = 3, n_shape: int = 6, n_expr: int = 4, n_vertices: int | None = 10,
                  first_frame: int = 0, seed: int = 0, shape: np.ndarray | None = None,
                  static_offset: np.ndarray | None = None) -> FlameSequence:
    rng = np.random.default_rng(seed)
    if static_offset is None and n_vertices is not None:
        static_offset = rng.normal(scale=1e-3, size=(n_vertices, 3))
    return FlameSequence(
        shape=rng.normal(size=n_shape) if shape is None else shape, expr=rng.normal(size=(n_frames, n_expr)),
        rotation=rng.normal(scale=0.1, size=(n_frames, 3)), neck_pose=rng.normal(scale=0.1, size=(n_frames, 3)),
        jaw_pose=rng.normal(scale=0.1, size=(n_frames, 3)), eyes_pose=rng.normal(scale=0.1, size=(n_frames, 6)),
        translation=rng.normal(scale=0.01, size=(n_frames, 3)),
        frames=np.arange(first_frame, first_frame + n_frames), flame_version="synthetic",
        static_offset=static_offset)


# -- GaussianAvatars flame_param ---------------------------------------------------------------

def test_flame_param_round_trip(tmp_path: Path) -> None:
    seq = make_sequence()
    path = tmp_path / "00001.npz"
    write_flame_param(path, seq, 1)
    got = read_flame_param(path)
    assert set(got) == {*POSE_KEYS, "expr", "shape", "static_offset"}
    for key, width in POSE_KEYS.items():
        assert got[key].shape == (1, width) and got[key].dtype == np.float32
        np.testing.assert_array_equal(got[key][0], getattr(seq, key)[1])
    np.testing.assert_array_equal(got["expr"], seq.expr[1:2])
    np.testing.assert_array_equal(got["shape"], seq.shape)
    np.testing.assert_array_equal(got["static_offset"], seq.static_offset[None])
    with np.load(path) as raw:  # the file itself, as GaussianAvatars loads it
        assert all(raw[key].dtype == np.float32 for key in raw.files)
    assert [p.name for p in tmp_path.iterdir()] == ["00001.npz"]


def test_flame_param_pads_to_flame_counts(tmp_path: Path) -> None:
    seq = make_sequence()
    path = tmp_path / "p.npz"
    write_flame_param(path, seq, 2, n_shape=300, n_expr=100)
    got = read_flame_param(path)
    assert got["shape"].shape == (300,) and got["expr"].shape == (1, 100)
    np.testing.assert_array_equal(got["shape"][:6], seq.shape)
    np.testing.assert_array_equal(got["expr"][0, :4], seq.expr[2])
    assert not got["shape"][6:].any() and not got["expr"][0, 4:].any()


@pytest.mark.parametrize(("kwargs", "key"), [({"n_expr": 2}, "expr"), ({"n_shape": 3}, "shape")])
def test_flame_param_never_truncates(tmp_path: Path, kwargs: dict, key: str) -> None:
    path = tmp_path / "p.npz"
    with pytest.raises(FlameFileError, match=key) as error:
        write_flame_param(path, make_sequence(), 0, **kwargs)
    assert str(path) in str(error.value)
    assert not path.exists()


def test_static_offset_zeros_need_n_vertices(tmp_path: Path) -> None:
    bare = make_sequence(n_vertices=None)
    with pytest.raises(FlameFileError, match="n_vertices"):
        write_flame_param(tmp_path / "a.npz", bare, 0)
    write_flame_param(tmp_path / "a.npz", bare, 0, n_vertices=7)
    offset = read_flame_param(tmp_path / "a.npz")["static_offset"]
    assert offset.shape == (1, 7, 3) and not offset.any()
    with pytest.raises(FlameFileError, match="10 vertices"):
        write_flame_param(tmp_path / "b.npz", make_sequence(n_vertices=10), 0, n_vertices=7)


def test_flame_param_row_out_of_range(tmp_path: Path) -> None:
    with pytest.raises(FlameFileError, match="row 3"):
        write_flame_param(tmp_path / "p.npz", make_sequence(n_frames=3), 3)


def test_canonical_flame_param(tmp_path: Path) -> None:
    seq = make_sequence()
    path = tmp_path / "canonical_flame_param.npz"
    write_canonical_flame_param(path, seq, n_shape=300, n_expr=100)
    got = read_flame_param(path)
    for key, width in POSE_KEYS.items():
        assert got[key].shape == (1, width) and not got[key].any()
    assert got["expr"].shape == (1, 100) and not got["expr"].any()
    np.testing.assert_array_equal(got["shape"][:6], seq.shape)
    np.testing.assert_array_equal(got["static_offset"][0], seq.static_offset)


def _good_flame_param() -> dict[str, np.ndarray]:
    arrays = {key: np.zeros((1, width), np.float32) for key, width in POSE_KEYS.items()}
    return {**arrays, "expr": np.zeros((1, 100), np.float32), "shape": np.zeros(300, np.float32),
            "static_offset": np.zeros((1, 5, 3), np.float32)}


@pytest.mark.parametrize(("change", "key", "message"), [
    (lambda a: a.pop("jaw_pose"), "jaw_pose", "missing"),
    (lambda a: a.update(eyes_pose=np.zeros((1, 3), np.float32)), "eyes_pose", r"\(1, 6\)"),
    (lambda a: a.update(shape=np.zeros((1, 300), np.float32)), "shape", r"\(N,\)"),
    (lambda a: a.update(static_offset=np.zeros((5, 3), np.float32)), "static_offset", r"\(1, N, 3\)"),
    (lambda a: a.update(expr=np.full((1, 100), np.nan, np.float32)), "expr", "non-finite"),
    (lambda a: a.update(rotation=np.array([["a", "b", "c"]])), "rotation", "dtype"),
])
def test_read_flame_param_names_file_and_key(tmp_path: Path, change, key: str, message: str) -> None:
    arrays = _good_flame_param()
    change(arrays)
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(FlameFileError, match=message) as error:
        read_flame_param(path)
    assert str(path) in str(error.value) and repr(key) in str(error.value)


def test_read_flame_param_rejects_non_npz_and_pickles(tmp_path: Path) -> None:
    text = tmp_path / "text.npz"
    text.write_text("not a zip")
    with pytest.raises(FlameFileError, match="not a readable npz"):
        read_flame_param(text)
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, **_good_flame_param(), extra=np.array([{"a": 1}], dtype=object))
    with pytest.raises(FlameFileError, match="pickled"):
        read_flame_param(pickled)
    with pytest.raises(FlameFileError, match="no such file"):
        read_flame_param(tmp_path / "absent.npz")


# -- NeRSemble tracking npz ----------------------------------------------------------------------

@pytest.mark.parametrize("n_vertices", [10, None])
def test_tracking_npz_round_trip(tmp_path: Path, n_vertices: int | None) -> None:
    seq = make_sequence(n_frames=5, first_frame=12, n_vertices=n_vertices)
    path = tmp_path / "tracking.npz"
    write_tracking_npz(path, seq)
    back = read_tracking_npz(path)
    for key in ("shape", "expr", "rotation", "neck_pose", "jaw_pose", "eyes_pose", "translation", "frames"):
        np.testing.assert_array_equal(getattr(back, key), getattr(seq, key))
    assert back.flame_version == "synthetic"
    if n_vertices is None:
        assert back.static_offset is None
    else:
        np.testing.assert_array_equal(back.static_offset, seq.static_offset)


def test_tracking_npz_has_nersemble_keys_and_pads(tmp_path: Path) -> None:
    seq = make_sequence(n_frames=5)
    path = tmp_path / "tracking.npz"
    write_tracking_npz(path, seq, n_shape=300, n_expr=100)
    with np.load(path) as raw:
        shapes = {key: raw[key].shape for key in raw.files}
        assert raw["scale"][0, 0] == 1.0 and raw["frames"].dtype.kind == "i"
        np.testing.assert_array_equal(raw["expression"][:, :4], seq.expr)
        assert not raw["expression"][:, 4:].any() and not raw["shape"][0, 6:].any()
    assert shapes == {"shape": (1, 300), "expression": (5, 100), "rotation": (5, 3), "translation": (5, 3),
                      "jaw": (5, 3), "neck": (5, 3), "eyes": (5, 6), "frames": (5,), "scale": (1, 1),
                      "flame_version": (), "static_offset": (1, 10, 3)}
    back = read_tracking_npz(path)
    assert back.shape.shape == (300,) and back.n_expr == 100
    with pytest.raises(FlameFileError, match="expression"):
        write_tracking_npz(tmp_path / "t.npz", seq, n_expr=3)


def _nersemble_file(path: Path, **changes: np.ndarray) -> Path:
    """A tracking file as NeRSemble writes it (no flame_version), with ``changes`` applied (None drops a key)."""
    t = 4
    arrays = {"shape": np.zeros((1, 300)), "expression": np.zeros((t, 100)), "rotation": np.zeros((t, 3)),
              "translation": np.zeros((t, 3)), "jaw": np.zeros((t, 3)), "neck": np.zeros((t, 3)),
              "eyes": np.zeros((t, 6)), "frames": np.arange(t), "scale": np.ones((1, 1))}
    arrays.update(changes)
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    return path


def test_read_tracking_npz_from_nersemble(tmp_path: Path) -> None:
    path = _nersemble_file(tmp_path / "nersemble.npz")
    with pytest.raises(FlameFileError, match="flame_version"):
        read_tracking_npz(path)
    seq = read_tracking_npz(path, flame_version="2023")
    assert seq.flame_version == "2023" and seq.n_frames == 4 and seq.static_offset is None
    ours = tmp_path / "ours.npz"
    write_tracking_npz(ours, make_sequence())
    with pytest.raises(FlameFileError, match="'synthetic'"):
        read_tracking_npz(ours, flame_version="2023")


@pytest.mark.parametrize(("changes", "key", "message"), [
    ({"jaw": None}, "jaw", "missing"),
    ({"expression": np.zeros((3, 100))}, "expression", r"\(4, N\)"),
    ({"eyes": np.zeros((4, 3))}, "eyes", r"\(4, 6\)"),
    ({"frames": np.linspace(0, 1, 4)}, "frames", "integer"),
    ({"scale": np.full((1, 1), 2.0)}, "scale", "only scale 1"),
    ({"shape": np.zeros(300)}, "shape", r"\(1, N\)"),
])
def test_read_tracking_npz_names_file_and_key(tmp_path: Path, changes: dict, key: str, message: str) -> None:
    path = _nersemble_file(tmp_path / "bad.npz", **changes)
    with pytest.raises(FlameFileError, match=message) as error:
        read_tracking_npz(path, flame_version="2023")
    assert str(path) in str(error.value) and repr(key) in str(error.value)


# -- the GaussianAvatars export -------------------------------------------------------------------

W, H, F = 160, 120, 140.0
DIST = np.array([-0.25, 0.05, 0.001, -0.001, 0.0])
GRID = [(x, y) for x in (-0.42, -0.14, 0.14, 0.42) for y in (-0.3, 0.0, 0.3)]
"""Normalised pinhole coordinates of the test points in each camera (blob spacing ~20 px and more)."""
SIGMA = 1.5


def look_at(centre: np.ndarray) -> Pose:
    """OpenCV world_2_cam of a camera at ``centre`` looking at the origin, world +y up."""
    z = -centre / np.linalg.norm(centre)
    y = np.array([0.0, -1.0, 0.0])
    y = y - z * (y @ z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    R = np.stack([x, y, z])
    return Pose.from_rt(R, -R @ centre, Convention.OPENCV, Direction.WORLD_2_CAM)


def make_cameras() -> dict[str, CalibratedCamera]:
    cameras = {}
    for serial, angle, k in (("cam_a", -40.0, 1.0), ("cam_b", 0.0, 0.8), ("cam_c", 40.0, 1.2)):
        a = math.radians(angle)
        K = np.array([[F, 0.0, (W - 1) / 2 + 1.3], [0.0, F * 1.01, (H - 1) / 2 - 0.7], [0.0, 0.0, 1.0]])
        cameras[serial] = CalibratedCamera(width=W, height=H, K=K, dist=DIST * k,
                                           world_2_cam=look_at(np.array([math.sin(a), 0.1, math.cos(a)])))
    return cameras


def world_points(camera: CalibratedCamera) -> np.ndarray:
    """(N, 3) world points at depth 1 m whose pinhole projections are GRID."""
    cam = np.array([[x, y, 1.0] for x, y in GRID])
    return camera.world_2_cam.inverse().apply(cam)


def blobs(camera: CalibratedCamera) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) float image of Gaussian blobs at the distorted projections of world_points, and the (N, 2)
    distorted pixels (cv2.projectPoints: the lens model as OpenCV applies it)."""
    w2c = camera.world_2_cam.matrix
    rvec, _ = cv2.Rodrigues(w2c[:3, :3])
    uv, _ = cv2.projectPoints(world_points(camera), rvec, w2c[:3, 3], camera.K, camera.dist)
    uv = uv.reshape(-1, 2)
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    image = np.zeros((H, W))
    for pu, pv in uv:
        image += np.exp(-((u - pu) ** 2 + (v - pv) ** 2) / (2 * SIGMA**2))
    return image.clip(0, 1), uv


def code(frame: int, camera_index: int) -> int:
    """The green value that marks a source image as (frame, camera)."""
    return 20 + 10 * frame + camera_index


def write_sources(root: Path, cameras: dict[str, CalibratedCamera], sequences: dict[str, list[int]]) -> None:
    """Images (red: blobs, green: the frame / camera code) and mattes (the blobs; 16-bit for cam_c)."""
    for c, (serial, camera) in enumerate(cameras.items()):
        pattern, _ = blobs(camera)
        for name, frames in sequences.items():
            for frame in frames:
                folder = root / name / serial
                folder.mkdir(parents=True, exist_ok=True)
                bgr = np.zeros((H, W, 3), np.uint8)
                bgr[..., 2] = np.round(pattern * 255)
                bgr[..., 1] = code(frame, c)
                assert cv2.imwrite(str(folder / f"{frame:05d}.png"), bgr)
                matte = (np.round(pattern * 65535).astype(np.uint16) if serial == "cam_c"
                         else np.round(pattern * 255).astype(np.uint8))
                assert cv2.imwrite(str(folder / f"{frame:05d}_matte.png"), matte)


def export_sequences(root: Path, params: dict[str, FlameSequence]) -> list[ExportSequence]:
    return [ExportSequence(name=name, params=seq,
                           image_path=lambda serial, frame, name=name: root / name / serial / f"{frame:05d}.png",
                           matte_path=lambda serial, frame, name=name: root / name / serial / f"{frame:05d}_matte.png")
            for name, seq in params.items()]


# The test's own GaussianAvatars reader: the documented layout, json + numpy + cv2.

def read_transforms(folder: Path) -> dict[str, list[dict]]:
    return {split: json.loads((folder / f"transforms_{split}.json").read_text())["frames"]
            for split in ("train", "val", "test")}


def opencv_world_2_cam(frame: dict) -> np.ndarray:
    """transform_matrix (OpenGL camera_to_world) -> OpenCV world_2_cam, as GaussianAvatars converts it."""
    c2w = np.array(frame["transform_matrix"], dtype=np.float64)
    c2w[:3, 1:3] *= -1
    return np.linalg.inv(c2w)


def pinhole_K(frame: dict) -> np.ndarray:
    """K with integer pixel centres from the transforms' intrinsics (cx / cy put the first pixel's centre at 0.5)."""
    return np.array([[frame["fl_x"], 0.0, frame["cx"] - 0.5], [0.0, frame["fl_y"], frame["cy"] - 0.5], [0, 0, 1]])


# GaussianAvatars' camera, rebuilt as its code builds it (scene/dataset_readers.py readCamerasFromTransforms,
# scene/cameras.py Camera, utils/graphics_utils.py): from transform_matrix, camera_angle_x, w and h only.

def fov2focal(fov: float, pixels: int) -> float:
    return pixels / (2 * math.tan(fov / 2))


def focal2fov(focal: float, pixels: int) -> float:
    return 2 * math.atan(pixels / (2 * focal))


def reader_projection(frame: dict, znear: float = 0.01, zfar: float = 100.0) -> np.ndarray:
    """The (4, 4) full_proj_transform of GaussianAvatars' Camera (row vectors: clip = [x, 1] @ M)."""
    c2w = np.array(frame["transform_matrix"], dtype=np.float64)
    c2w[:3, 1:3] *= -1
    w2c = np.linalg.inv(c2w)
    R, T = w2c[:3, :3].T, w2c[:3, 3]
    view = np.eye(4)
    view[:3, :3], view[:3, 3] = R.T, T
    fovx = frame["camera_angle_x"]
    fovy = focal2fov(fov2focal(fovx, frame["w"]), frame["h"])
    top, right = math.tan(fovy / 2) * znear, math.tan(fovx / 2) * znear
    P = np.zeros((4, 4))
    P[0, 0], P[1, 1] = znear / right, znear / top
    P[3, 2], P[2, 2], P[2, 3] = 1.0, zfar / (zfar - znear), -(zfar * znear) / (zfar - znear)
    return view.T @ P.T


def reader_project(frame: dict, points: np.ndarray) -> np.ndarray:
    """World points (N, 3) -> pixels (N, 2) (integer pixel centres) as the Gaussian rasteriser maps NDC
    (ndc2Pix: ((ndc + 1) * size - 1) / 2)."""
    clip = np.concatenate([points, np.ones((len(points), 1))], axis=1) @ reader_projection(frame)
    ndc = clip[:, :2] / clip[:, 3:]
    return ((ndc + 1.0) * [frame["w"], frame["h"]] - 1.0) / 2.0


def centroid(image: np.ndarray, uv: np.ndarray, radius: int = 5) -> np.ndarray:
    u0, v0 = np.round(uv).astype(int)
    patch = image[v0 - radius:v0 + radius + 1, u0 - radius:u0 + radius + 1].astype(np.float64)
    v, u = np.mgrid[v0 - radius:v0 + radius + 1, u0 - radius:u0 + radius + 1]
    return np.array([(patch * u).sum(), (patch * v).sum()]) / patch.sum()


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("export")
    cameras = make_cameras()
    frames = {"SEQA": [0, 1, 2], "SEQB": [5, 6, 7]}
    shape = np.random.default_rng(9).normal(size=6)
    offset = np.random.default_rng(8).normal(scale=1e-3, size=(10, 3))
    params = {name: make_sequence(n_frames=3, first_frame=f[0], seed=i, shape=shape, static_offset=offset)
              for i, (name, f) in enumerate(frames.items())}
    write_sources(root / "src", cameras, frames)
    (root / "src" / "SEQA" / "cam_a" / "00001.png").unlink()
    for serial in ("cam_a", "cam_b"):
        (root / "src" / "SEQB" / serial / "00007.png").unlink()
    (root / "src" / "SEQB" / "cam_c" / "00007_matte.png").unlink()
    out = root / "out" / "gaussianavatars"
    summary = export_gaussian_avatars(out, cameras, export_sequences(root / "src", params), val_camera="cam_b",
                                      test_sequences={"SEQB"})
    return out, cameras, params, summary


def test_export_splits_and_summary(exported) -> None:
    out, cameras, _, summary = exported
    serials = list(cameras)
    splits = read_transforms(out)
    assert summary.folder == out and summary.n_timesteps == 5
    assert summary.timesteps == (("SEQA", 0), ("SEQA", 1), ("SEQA", 2), ("SEQB", 5), ("SEQB", 6))
    assert dict(summary.counts) == {"train": 5, "val": 3, "test": 6}
    assert {split: len(f) for split, f in splits.items()} == dict(summary.counts)
    skipped = {(s.sequence, s.frame, s.camera): s.reason for s in summary.skipped}
    assert set(skipped) == {("SEQA", 1, "cam_a"), ("SEQB", 7, "cam_a"), ("SEQB", 7, "cam_b"),
                            ("SEQB", 7, "cam_c"), ("SEQB", 7, None)}
    assert skipped[("SEQA", 1, "cam_a")].startswith("image missing") and "00001.png" in skipped[("SEQA", 1, "cam_a")]
    assert skipped[("SEQB", 7, "cam_c")].startswith("matte missing")
    val_index = serials.index("cam_b")
    train = {(f["timestep_index"], f["camera_index"]) for f in splits["train"]}
    val = {(f["timestep_index"], f["camera_index"]) for f in splits["val"]}
    test = {(f["timestep_index"], f["camera_index"]) for f in splits["test"]}
    assert all(c != val_index for _, c in train)
    assert val == {(t, val_index) for t in (0, 1, 2)}
    assert train == {(t, c) for t in (0, 1, 2) for c in (0, 2)} - {(1, 0)}
    assert test == {(t, c) for t in (3, 4) for c in (0, 1, 2)}
    assert not any(p.name.startswith(".") for p in out.parent.iterdir())


def test_export_frame_keys_and_cameras(exported) -> None:
    out, cameras, _, _ = exported
    serials = list(cameras)
    required = {"file_path", "fg_mask_path", "flame_param_path", "transform_matrix", "camera_angle_x",
                "camera_angle_y", "cx", "cy", "fl_x", "fl_y", "w", "h", "timestep_index", "camera_index"}
    for frames in read_transforms(out).values():
        for frame in frames:
            assert required <= set(frame)
            t, c = frame["timestep_index"], frame["camera_index"]
            assert frame["file_path"] == f"images/{t:05d}_{c:02d}.png"
            assert frame["fg_mask_path"] == f"fg_masks/{t:05d}_{c:02d}.png"
            assert frame["flame_param_path"] == f"flame_param/{t:05d}.npz"
            camera = cameras[serials[c]]
            np.testing.assert_allclose(opencv_world_2_cam(frame), camera.world_2_cam.matrix, atol=1e-9)
            assert math.isclose(frame["fl_x"], frame["w"] / (2 * math.tan(frame["camera_angle_x"] / 2)), rel_tol=1e-9)
            assert math.isclose(frame["fl_y"], frame["h"] / (2 * math.tan(frame["camera_angle_y"] / 2)), rel_tol=1e-9)
            # What the transforms say is the camera GaussianAvatars builds from camera_angle_x alone.
            focal = fov2focal(frame["camera_angle_x"], frame["w"])
            np.testing.assert_allclose(pinhole_K(frame), [[focal, 0, (frame["w"] - 1) / 2],
                                                          [0, focal, (frame["h"] - 1) / 2], [0, 0, 1]], atol=1e-9)
            assert focal == pytest.approx((camera.K[0, 0] + camera.K[1, 1]) / 2, rel=1e-12)
            image = cv2.imread(str(out / frame["file_path"]), cv2.IMREAD_COLOR)
            mask = cv2.imread(str(out / frame["fg_mask_path"]), cv2.IMREAD_UNCHANGED)
            assert image.shape == (frame["h"], frame["w"], 3)
            assert mask.shape == (frame["h"], frame["w"]) and mask.dtype == np.uint8
            sequence, source_frame = frame["timestep_id"].split("/")
            assert frame["camera_id"] == serials[c]
            assert image[frame["h"] // 2, frame["w"] // 2, 1] == code(int(source_frame), c), (sequence, frame)


def test_export_flame_params(exported) -> None:
    out, _, params, summary = exported
    frames = [f for split in read_transforms(out).values() for f in split]
    timesteps = sorted({f["timestep_index"] for f in frames})
    assert timesteps == list(range(5))
    assert sorted(p.name for p in (out / "flame_param").iterdir()) == [f"{t:05d}.npz" for t in timesteps]
    for t, (name, frame) in enumerate(summary.timesteps):
        seq = params[name]
        row = int(np.flatnonzero(seq.frames == frame)[0])
        with np.load(out / "flame_param" / f"{t:05d}.npz") as raw:
            assert raw["shape"].shape == (300,) and raw["expr"].shape == (1, 100)
            assert raw["static_offset"].shape == (1, 10, 3)
            np.testing.assert_array_equal(raw["expr"][0, :4], seq.expr[row])
            assert not raw["expr"][0, 4:].any()
            for key in POSE_KEYS:
                np.testing.assert_array_equal(raw[key][0], getattr(seq, key)[row])
            np.testing.assert_array_equal(raw["shape"][:6], seq.shape)
            np.testing.assert_array_equal(raw["static_offset"][0], seq.static_offset)
    with np.load(out / "canonical_flame_param.npz") as raw:
        assert not any(raw[key].any() for key in (*POSE_KEYS, "expr"))
        np.testing.assert_array_equal(raw["shape"][:6], params["SEQA"].shape)


def test_export_undistorts_to_the_pinhole(exported) -> None:
    out, cameras, _, _ = exported
    serials = list(cameras)
    worst_image = worst_mask = lens_shift = 0.0
    for frame in read_transforms(out)["val"] + read_transforms(out)["test"][:3]:
        camera = cameras[serials[frame["camera_index"]]]
        pinhole = reader_project(frame, world_points(camera))
        _, distorted = blobs(camera)
        lens_shift = max(lens_shift, float(np.linalg.norm(distorted - pinhole, axis=1).max()))
        red = cv2.imread(str(out / frame["file_path"]), cv2.IMREAD_COLOR)[..., 2]
        mask = cv2.imread(str(out / frame["fg_mask_path"]), cv2.IMREAD_UNCHANGED)
        for uv in pinhole:
            worst_image = max(worst_image, float(np.linalg.norm(centroid(red, uv) - uv)))
            worst_mask = max(worst_mask, float(np.linalg.norm(centroid(mask, uv) - uv)))
    assert lens_shift > 3.0, "the lens must move the test points, or the check proves nothing"
    assert worst_image < 0.5 and worst_mask < 0.5, (worst_image, worst_mask)


def test_export_failure_leaves_folder_untouched(tmp_path: Path) -> None:
    cameras = make_cameras()
    frames = {"SEQA": [0, 1], "SEQB": [0]}
    params = {name: make_sequence(n_frames=len(f), static_offset=np.zeros((10, 3)), shape=np.ones(6))
              for name, f in frames.items()}
    write_sources(tmp_path / "src", cameras, frames)
    out = tmp_path / "out" / "ga"
    out.mkdir(parents=True)
    (out / "old.txt").write_text("previous export")
    wrong = tmp_path / "src" / "SEQA" / "cam_b" / "00001.png"
    cv2.imwrite(str(wrong), np.zeros((H // 2, W // 2, 3), np.uint8))
    sequences = export_sequences(tmp_path / "src", params)
    with pytest.raises(GaussianAvatarsExportError, match="80x60") as error:
        export_gaussian_avatars(out, cameras, sequences, "cam_b", {"SEQB"})
    assert str(wrong) in str(error.value)
    assert [p.name for p in out.iterdir()] == ["old.txt"]
    assert [p.name for p in out.parent.iterdir()] == ["ga"]
    write_sources(tmp_path / "src", cameras, frames)
    summary = export_gaussian_avatars(out, cameras, sequences, "cam_b", {"SEQB"}, background=(1.0, 1.0, 1.0))
    assert summary.n_timesteps == 3 and not summary.skipped
    assert not (out / "old.txt").exists() and (out / "transforms_train.json").is_file()
    assert [p.name for p in out.parent.iterdir()] == ["ga"]
    image = cv2.imread(str(out / "images" / "00000_00.png"), cv2.IMREAD_COLOR)
    mask = cv2.imread(str(out / "fg_masks" / "00000_00.png"), cv2.IMREAD_UNCHANGED)
    clear = mask == 0
    assert clear.any() and (image[clear] == 255).all()


def test_export_rejects_inconsistent_inputs(tmp_path: Path) -> None:
    cameras = make_cameras()
    a = make_sequence(seed=1)
    b = make_sequence(seed=2)
    src = tmp_path / "src"
    seqs = export_sequences(src, {"SEQA": a, "SEQB": b})
    out = tmp_path / "out"
    with pytest.raises(GaussianAvatarsExportError, match="val_camera"):
        export_gaussian_avatars(out, cameras, seqs, "cam_x", {"SEQB"})
    with pytest.raises(GaussianAvatarsExportError, match="SEQC"):
        export_gaussian_avatars(out, cameras, seqs, "cam_b", {"SEQC"})
    with pytest.raises(GaussianAvatarsExportError, match="train split would be empty"):
        export_gaussian_avatars(out, cameras, seqs, "cam_b", {"SEQA", "SEQB"})
    with pytest.raises(GaussianAvatarsExportError, match="shape"):
        export_gaussian_avatars(out, cameras, seqs, "cam_b", {"SEQB"})
    with pytest.raises(FlameFileError, match="n_vertices"):
        bare = make_sequence(n_vertices=None)
        export_gaussian_avatars(out, cameras, export_sequences(src, {"SEQA": bare}), "cam_b", set())
    assert not out.exists() and not any(tmp_path.glob(".*"))


# -- the GaussianAvatars export seen through GaussianAvatars' camera: the tracked mesh against the fg_masks --

MESH_W, MESH_H, MESH_F = 320, 220, 300.0
MESH_SS = 4
"""Supersampling of the silhouette rasteriser (alpha from the covered share of 4 x 4 samples)."""


def mesh_cameras() -> dict[str, CalibratedCamera]:
    """Off-centre principal points and fx != fy as the CI rig calibrates them (+4.7 / -1.7 px), with distortion."""
    cameras = {}
    for serial, angle, k in (("cam_a", -35.0, 1.0), ("cam_b", 0.0, 0.6), ("cam_c", 35.0, 1.3)):
        a = math.radians(angle)
        K = np.array([[MESH_F, 0.0, (MESH_W - 1) / 2 + 4.7], [0.0, MESH_F * 1.004, (MESH_H - 1) / 2 - 1.7],
                      [0.0, 0.0, 1.0]])
        cameras[serial] = CalibratedCamera(width=MESH_W, height=MESH_H, K=K, dist=DIST * k,
                                           world_2_cam=look_at(np.array([math.sin(a), 0.1, math.cos(a)])))
    return cameras


def silhouette(pixels: np.ndarray, faces: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W) float alpha of the union of the projected triangles; ``pixels`` (V, 2), integer pixel centres."""
    fine = np.zeros((height * MESH_SS, width * MESH_SS), np.uint8)
    corners = np.round(((pixels + 0.5) * MESH_SS - 0.5) * 16).astype(np.int32)
    for triangle in corners[faces]:  # one call per triangle: fillPoly's even-odd rule would cut overlaps out
        cv2.fillConvexPoly(fine, triangle, 1, lineType=cv2.LINE_8, shift=4)
    return cv2.resize(fine.astype(np.float32), (width, height), interpolation=cv2.INTER_AREA)


def lens_project(camera: CalibratedCamera, points: np.ndarray) -> np.ndarray:
    w2c = camera.world_2_cam.matrix
    uv, _ = cv2.projectPoints(points, cv2.Rodrigues(w2c[:3, :3])[0], w2c[:3, 3], camera.K, camera.dist)
    return uv.reshape(-1, 2)


def flame_vertices(layer, arrays: dict[str, np.ndarray]) -> np.ndarray:
    import torch

    t = {k: torch.as_tensor(np.asarray(v, np.float64)) for k, v in arrays.items()}
    with torch.no_grad():
        out = layer(shape=t["shape"], expr=t["expr"], rotation=t["rotation"], neck_pose=t["neck_pose"],
                    jaw_pose=t["jaw_pose"], eyes_pose=t["eyes_pose"], translation=t["translation"],
                    static_offset=t["static_offset"])
    return out.vertices[0].double().numpy()


def boundary_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (px) from each boundary pixel of mask a to the nearest boundary pixel of mask b, and back."""
    def edge(mask: np.ndarray) -> np.ndarray:
        return mask & ~cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)

    ea, eb = edge(a), edge(b)
    to_b = cv2.distanceTransform((~eb).astype(np.uint8), cv2.DIST_L2, 5)
    to_a = cv2.distanceTransform((~ea).astype(np.uint8), cv2.DIST_L2, 5)
    return np.concatenate([to_b[ea], to_a[eb]])


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def test_the_tracked_mesh_through_gaussian_avatars_camera_lands_on_the_fg_masks(head, tmp_path: Path) -> None:
    """Mattes are the mesh's silhouette through each calibrated lens camera; after the export, GaussianAvatars'
    own camera (rebuilt from the transforms alone) must put the mesh of our flame_param files on our fg_masks
    as well as the calibrated camera puts it on the source mattes."""
    import torch

    from tracking.flame.layer import FlameLayer

    layer = FlameLayer(head.assets, dtype=torch.float64)
    cameras = mesh_cameras()
    seq = make_sequence(n_frames=2, n_shape=head.assets.n_shape, n_expr=head.assets.n_expr,
                        n_vertices=head.assets.n_vertices, seed=3)
    faces = head.assets.f
    for row, frame in enumerate(seq.frames.tolist()):
        vertices = flame_vertices(layer, flame_param_arrays(seq, row))
        for serial, camera in cameras.items():
            folder = tmp_path / "src" / "SEQA" / serial
            folder.mkdir(parents=True, exist_ok=True)
            alpha = silhouette(lens_project(camera, vertices), faces, MESH_W, MESH_H)
            assert cv2.imwrite(str(folder / f"{frame:05d}_matte.png"), np.round(alpha * 255).astype(np.uint8))
            assert cv2.imwrite(str(folder / f"{frame:05d}.png"), np.full((MESH_H, MESH_W, 3), 128, np.uint8))
    out = tmp_path / "ga"
    summary = export_gaussian_avatars(out, cameras, export_sequences(tmp_path / "src", {"SEQA": seq}), "cam_b",
                                      set(), n_shape=None, n_expr=None)
    assert summary.cropped_foreground == 0.0, "the head must stay in frame"
    serials = list(cameras)
    ious, reference, distances = [], [], []
    for split in ("train", "val"):
        for frame in json.loads((out / f"transforms_{split}.json").read_text())["frames"]:
            vertices = flame_vertices(layer, dict(np.load(out / frame["flame_param_path"])))
            theirs = silhouette(reader_project(frame, vertices), faces, frame["w"], frame["h"]) > 0.5
            mask = cv2.imread(str(out / frame["fg_mask_path"]), cv2.IMREAD_UNCHANGED) > 127
            ious.append(iou(theirs, mask))
            distances.append(boundary_distances(theirs, mask))
            camera = cameras[serials[frame["camera_index"]]]
            source = frame["timestep_id"].split("/")[1]
            lens = cv2.imread(str(tmp_path / "src" / "SEQA" / frame["camera_id"] / f"{source}_matte.png"),
                              cv2.IMREAD_UNCHANGED) > 127
            reference.append(iou(silhouette(lens_project(camera, vertices), faces, MESH_W, MESH_H) > 0.5, lens))
    distances = np.concatenate(distances)
    # Measured: IoU 0.994-0.998, as the calibrated camera gives on the source mattes; boundary distance median
    # 0 px, p95 0.15 px, max 1 px. Before the export resampled to GaussianAvatars' camera: IoU 0.80, boundary
    # median 3.2 px, max 5.4 px (the principal point's 4.7 px, as on the CI rig).
    assert min(ious) > 0.99 and min(ious) > min(reference) - 0.01, (ious, reference)
    assert np.median(distances) <= 0.5 and np.percentile(distances, 95) <= 1.0, np.percentile(distances, [50, 95, 100])


def test_resampling_measures_the_foreground_it_crops() -> None:
    from tracking.fitting.gaussian_avatars import ViewResampling

    camera = mesh_cameras()["cam_a"]
    resampling = ViewResampling.of(camera)
    full = np.ones((MESH_H, MESH_W), np.float32)
    # The principal point moves 4.7 px to the centre: at least that many columns of the lens image fall out.
    assert resampling.cropped(full) > 4.0 / MESH_W
    centre = np.zeros_like(full)
    centre[80:140, 120:200] = 1.0
    assert resampling.cropped(centre) == 0.0
