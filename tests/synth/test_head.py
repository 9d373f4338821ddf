"""The synthetic head: FLAME file round trip, rig, and what a face detector sees in renders."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from gsdata.media.srgb import linear_to_srgb
from synth.expressions import JAW_OPEN_MAX_RAD, N_EXPR, N_SHAPE, Expr
from synth.head import SyntheticHead, build_head, read_head, write_head
from synth.head_photo import detect_landmarks
from synth.head_rig import JAW, JAW_JOINT, NECK, NECK_JOINT, ROOT_JOINT
from tracking.flame import FlameLayer, load_flame_dir
from tracking.flame.subdivision import unique_edges
from tracking.flame.teeth import teeth_faces
from tracking.landmarks.models import face_models
from tracking.render import Texture, rasterize, render_rgba

log = logging.getLogger(__name__)

WIDTH, HEIGHT, FOCAL, DISTANCE = 640, 440, 1800.0, 1.0
LOOK_Y = -0.02
"""Height on the head the camera looks at (between the eyes and the mouth)."""
K = torch.tensor([[FOCAL, 0.0, WIDTH / 2], [0.0, FOCAL, HEIGHT / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)


@pytest.fixture(scope="module")
def head() -> SyntheticHead:
    return build_head(0)


@pytest.fixture(scope="module")
def layer(head: SyntheticHead) -> FlameLayer:
    return FlameLayer(head.assets, dtype=torch.float64)


@dataclass(frozen=True)
class Posed:
    vertices: np.ndarray
    landmarks: np.ndarray
    expr: np.ndarray


def pose(layer: FlameLayer, expr: dict[Expr, float] | None = None, jaw: float = 0.0) -> Posed:
    e = torch.zeros(1, N_EXPR, dtype=torch.float64)
    for k, w in (expr or {}).items():
        e[0, k] = w
    zero = torch.zeros(1, 3, dtype=torch.float64)
    out = layer(torch.zeros(1, N_SHAPE, dtype=torch.float64), e, zero, zero,
                torch.tensor([[jaw, 0.0, 0.0]], dtype=torch.float64), torch.zeros(1, 6, dtype=torch.float64), zero)
    return Posed(out.vertices[0].numpy(), out.landmarks[0].numpy(), e[0].numpy())


def to_camera(points: np.ndarray, yaw: float = 0.0) -> np.ndarray:
    """FLAME points (N, 3) -> OpenCV camera space of a camera DISTANCE in front of the face,
    the head turned by ``yaw`` about its vertical axis."""
    c, s = np.cos(yaw), np.sin(yaw)
    turned = points @ np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]).T
    return np.column_stack([turned[:, 0], LOOK_Y - turned[:, 1], DISTANCE - turned[:, 2]])


def project(points_cam: np.ndarray) -> np.ndarray:
    uvw = points_cam @ K.numpy().T
    return uvw[:, :2] / uvw[:, 2:]


def render(head: SyntheticHead, posed: Posed, yaw: float = 0.0) -> np.ndarray:
    """sRGB uint8 (H, W, 3) render of the unlit albedo on a grey background."""
    faces = torch.tensor(head.assets.f)
    uv = torch.tensor(np.column_stack([head.uv[:, 0], 1.0 - head.uv[:, 1]]))
    material = Texture(uv=uv, uv_faces=faces, image=torch.tensor(head.albedo(posed.expr), dtype=torch.float64))
    verts = torch.tensor(to_camera(posed.vertices, yaw))
    rgba = render_rgba(verts, faces, K, HEIGHT, WIDTH, material, ss=2).rgba.numpy()
    linear = rgba[..., :3] * rgba[..., 3:] + 0.2 * (1.0 - rgba[..., 3:])
    return np.round(linear_to_srgb(linear) * 255.0).astype(np.uint8)


@pytest.fixture(scope="module")
def rest(layer: FlameLayer) -> Posed:
    return pose(layer)


def test_files_round_trip(head: SyntheticHead, tmp_path) -> None:
    write_head(head, tmp_path)
    assets = load_flame_dir(tmp_path)
    assert assets.version == "synthetic"
    assert (assets.n_shape, assets.n_expr) == (N_SHAPE, N_EXPR)
    for name in ("v_template", "f", "shapedirs", "posedirs", "weights", "kintree_table"):
        np.testing.assert_array_equal(getattr(assets, name), getattr(head.assets, name), err_msg=name)
    np.testing.assert_array_equal(assets.j_regressor_dense(), head.assets.j_regressor_dense())
    assert set(assets.masks) == set(head.assets.masks)
    for name, ids in head.assets.masks.items():
        np.testing.assert_array_equal(assets.masks[name], ids, err_msg=name)
    for key, (faces, bary) in head.assets.landmarks.face_arrays().items():
        read_faces, read_bary = assets.landmarks.face_arrays()[key]
        np.testing.assert_array_equal(read_faces, faces)
        np.testing.assert_array_equal(read_bary, bary)
    back = read_head(tmp_path)
    np.testing.assert_array_equal(back.uv, head.uv)
    np.testing.assert_array_equal(back.wrinkles, head.wrinkles)
    assert back.lip_rings == head.lip_rings
    assert np.abs(back.texture - head.texture).max() < 1e-4


def test_mesh_and_rig(head: SyntheticHead) -> None:
    assets = head.assets
    assert 3000 <= assets.n_vertices <= 6000
    assert assets.landmarks.n_landmarks == 68
    assert assets.landmarks.static_faces_idx.shape == (51,)
    assert assets.posedirs.shape == (assets.n_vertices, 3, 36)
    for region in ("face", "lips", "eye_region", "left_eye_region", "right_eye_region", "forehead", "nose",
                   "neck", "scalp", "boundary", "left_eyeball", "right_eyeball", "teeth"):
        assert len(assets.masks[region]) > 0, region
    assert np.all(head.uv >= 0.0) and np.all(head.uv <= 1.0)
    # teeth: 8 rows of the 15-vertex lip rings, then one vertex per edge of the subdivided faces
    n_ring = len(head.lip_rings.upper)
    n_edges = len(unique_edges(teeth_faces(n_ring))[0])
    teeth = np.sort(assets.masks["teeth"])
    n_head = assets.n_vertices - 8 * n_ring - n_edges
    np.testing.assert_array_equal(teeth, np.arange(n_head, assets.n_vertices))
    # the joints regress from the rest vertices, the skin without teeth is closed
    joints = assets.j_regressor_dense() @ assets.v_template
    expected = rest_joints_of(head)
    np.testing.assert_allclose(joints, expected, atol=1e-6)
    np.testing.assert_array_equal(assets.kintree_table[0, 1:], [0, 1, 1, 1])
    body = assets.f[~np.isin(assets.f, teeth).any(axis=1)]
    edges = np.sort(np.concatenate([body[:, [0, 1]], body[:, [1, 2]], body[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)


def rest_joints_of(head: SyntheticHead) -> np.ndarray:
    """The designed joints: fixed root / neck / jaw, the eyes at their eyeball's centre."""
    v = head.assets.v_template
    eyes = [v[head.assets.masks[name]].mean(axis=0) for name in ("left_eyeball", "right_eyeball")]
    return np.array([ROOT_JOINT, NECK_JOINT, JAW_JOINT, *eyes])


def test_lower_teeth_follow_the_jaw(head: SyntheticHead, layer: FlameLayer) -> None:
    opened = pose(layer, jaw=JAW_OPEN_MAX_RAD).vertices
    rest_v = head.assets.v_template
    upper, lower = head.assets.masks["teeth_upper"], head.assets.masks["teeth_lower"]
    np.testing.assert_allclose(opened[upper], rest_v[upper], atol=1e-9)
    jaw = rest_joints_of(head)[JAW]
    c, s = np.cos(JAW_OPEN_MAX_RAD), np.sin(JAW_OPEN_MAX_RAD)
    rotation = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    np.testing.assert_allclose(opened[lower], (rest_v[lower] - jaw) @ rotation.T + jaw, atol=1e-9)
    assert head.assets.weights[lower, JAW].min() == 1.0 and head.assets.weights[upper, NECK].min() == 1.0


def landmark_errors(head: SyntheticHead, layer: FlameLayer, yaw: float) -> tuple[int, np.ndarray]:
    posed = pose(layer)
    image = render(head, posed, yaw)
    detector = face_models().detector
    n_faces = len(detector(image, 1))
    found, _ = detect_landmarks(image)
    embedded = project(to_camera(posed.landmarks, yaw))
    return n_faces, np.linalg.norm(found - embedded, axis=1)


def test_detector_finds_the_embedded_landmarks(head: SyntheticHead, layer: FlameLayer) -> None:
    n_faces, errors = landmark_errors(head, layer, 0.0)
    log.info("frontal dlib vs embedded landmarks: median %.2f px, max %.2f px", np.median(errors), errors.max())
    assert n_faces == 1
    assert np.median(errors) < 3.0
    assert errors.max() < 15.0


@pytest.mark.parametrize("yaw_deg", [30.0, -30.0])
def test_detector_at_yaw(head: SyntheticHead, layer: FlameLayer, yaw_deg: float) -> None:
    n_faces, errors = landmark_errors(head, layer, np.radians(yaw_deg))
    inner = errors[17:]
    log.info("yaw %+.0f deg: median %.2f px (inner 51: %.2f), max %.2f px", yaw_deg, np.median(errors),
             np.median(inner), errors.max())
    assert n_faces == 1
    assert np.median(inner) < 8.0


def dark_mouth_pixels(head: SyntheticHead, layer: FlameLayer, rest: Posed, expr: dict[Expr, float] | None,
                      jaw: float) -> int:
    """Dark pixels in a box from the resting lips down past the open jaw's lower lip."""
    posed = pose(layer, expr, jaw)
    image = render(head, posed)
    box = project(to_camera(rest.landmarks[48:68]))
    x0, y0 = np.floor(box.min(axis=0)).astype(int) - 4
    x1, y1 = np.ceil(box.max(axis=0)).astype(int) + 4
    y1 += 80
    luminance = image[y0:y1, x0:x1].astype(float) @ np.array([0.2126, 0.7152, 0.0722])
    return int((luminance < 60).sum())


def test_jaw_opens_a_dark_gap_and_press_closes_it(head: SyntheticHead, layer: FlameLayer, rest: Posed) -> None:
    closed = dark_mouth_pixels(head, layer, rest, None, 0.0)
    opened = dark_mouth_pixels(head, layer, rest, None, JAW_OPEN_MAX_RAD)
    small = dark_mouth_pixels(head, layer, rest, None, 0.06)
    pressed = dark_mouth_pixels(head, layer, rest, {Expr.LIPS_PRESS: 1.0}, 0.06)
    log.info("dark mouth pixels: rest %d, open %d, small open %d, pressed %d", closed, opened, small, pressed)
    assert opened > closed + 2000
    assert small > closed + 100
    assert pressed < closed + 0.1 * (small - closed)


def visible_eyeball_pixels(head: SyntheticHead, posed: Posed, region: str) -> int:
    faces = head.assets.f
    eyeball = np.isin(faces, head.assets.masks[region]).all(axis=1)
    frags = rasterize(torch.tensor(to_camera(posed.vertices)), torch.tensor(faces), K, HEIGHT, WIDTH, 0.01)
    return int(eyeball[frags.face.numpy()].sum())


def test_blink_covers_the_eyeball(head: SyntheticHead, layer: FlameLayer) -> None:
    open_left = visible_eyeball_pixels(head, pose(layer), "left_eyeball")
    shut_left = visible_eyeball_pixels(head, pose(layer, {Expr.BLINK_LEFT: 1.0}), "left_eyeball")
    open_right = visible_eyeball_pixels(head, pose(layer, {Expr.BLINK_LEFT: 1.0}), "right_eyeball")
    shut_right = visible_eyeball_pixels(head, pose(layer, {Expr.BLINK_RIGHT: 1.0}), "right_eyeball")
    log.info("eyeball pixels: left %d -> %d, right %d -> %d", open_left, shut_left, open_right, shut_right)
    assert open_left > 300 and open_right > 300
    assert shut_left < 0.02 * open_left
    assert shut_right < 0.02 * open_right


def test_brow_raise_lifts_the_brows_and_creases_the_forehead(head: SyntheticHead, layer: FlameLayer) -> None:
    lifted = pose(layer, {Expr.BROW_RAISE: 1.0}).landmarks[17:27, 1] - pose(layer).landmarks[17:27, 1]
    assert lifted.min() > 0.003
    forehead_uv = head.uv[head.assets.masks["forehead"]]
    size = head.texture.shape[0]
    rows = np.clip((forehead_uv[:, 1] * size).astype(int), 0, size - 1)
    cols = np.clip((forehead_uv[:, 0] * size).astype(int), 0, size - 1)
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    expr = np.zeros(N_EXPR)
    expr[Expr.BROW_RAISE] = 1.0
    delta = head.albedo(expr)[r0:r1, c0:c1] - head.texture[r0:r1, c0:c1]
    assert delta.max() <= 0.0 and delta.min() < -0.05
    assert np.abs(head.wrinkles[Expr.BLINK_LEFT]).max() == 0.0
    expr[Expr.BROW_RAISE] = -1.0
    np.testing.assert_array_equal(head.albedo(expr), head.texture)


def test_seed_changes_only_texture_noise(head: SyntheticHead) -> None:
    again, other = build_head(0), build_head(1)
    np.testing.assert_array_equal(again.texture, head.texture)
    np.testing.assert_array_equal(again.assets.v_template, head.assets.v_template)
    np.testing.assert_array_equal(other.assets.shapedirs, head.assets.shapedirs)
    np.testing.assert_array_equal(other.uv, head.uv)
    difference = np.abs(other.texture - head.texture)
    assert 0.0 < difference.mean() < 0.02
