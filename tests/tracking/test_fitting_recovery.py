"""The fitter recovers known FLAME parameters from observations rendered in memory: three views of the
synthetic head with its texture, landmarks projected from its embedding plus detector-like noise. No
dataset and no ground-truth folder is involved; the truth is what this test rendered."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from gsdata.geometry.camera import CalibratedCamera
from gsdata.geometry.pose import Convention, Direction, Pose
from tracking.fitting.appearance import initial_lighting, shade
from tracking.fitting.config import SequenceConfig, TrackConfig
from tracking.fitting.fit import Fitter, FrameParams
from tracking.fitting.model import HeadModel
from tracking.fitting.objective import FrameRef
from tracking.fitting.observations import SequenceObservations
from tracking.fitting.params import PER_FRAME
from tracking.fitting.views import make_views
from tracking.render import vertex_normals
from tracking.render.differentiable import render

W, H, F = 240, 200, 420.0
DISTANCE = 0.55


@pytest.fixture(scope="module")
def head():
    from synth.head import build_head

    return build_head(0)


def _camera(azimuth_deg: float) -> CalibratedCamera:
    """A camera on a circle around the origin at head height, looking at it (OpenCV world_2_cam)."""
    a = np.radians(azimuth_deg)
    centre = DISTANCE * np.array([np.sin(a), 0.0, np.cos(a)])
    z = -centre / np.linalg.norm(centre)
    x = np.cross([0.0, -1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = R, -R @ centre
    K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]])
    return CalibratedCamera(width=W, height=H, K=K, dist=np.zeros(5),
                            world_2_cam=Pose(w2c, Convention.OPENCV, Direction.WORLD_2_CAM))


def _truth(n_frames: int, n_shape: int, n_expr: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    rng = np.random.default_rng(3)
    shape = rng.normal(0.0, 0.7, n_shape).astype(np.float32)
    t = np.linspace(0.0, 1.0, n_frames)[:, None]
    rows = {k: np.zeros((n_frames, w if w else n_expr), np.float32) for k, w in PER_FRAME.items()}
    rows["rotation"][:] = np.array([0.05, 0.15, 0.0]) + t * np.array([0.0, 0.06, 0.02])
    rows["translation"][:] = np.array([0.004, -0.03, 0.0]) + t * np.array([0.003, 0.0, -0.002])
    rows["jaw_pose"][:, 0] = 0.05 + 0.06 * np.sin(np.pi * t[:, 0])  # speech-like: ~0.03 rad per frame
    rows["expr"][:, 0] = 0.25 * t[:, 0]
    rows["expr"][:, 4] = 0.3 * (1.0 - t[:, 0])
    return shape, rows


def _observations(head, views, vertices: np.ndarray, landmarks: np.ndarray) -> SequenceObservations:
    """Render every frame in every view: textured, lit by a key + ambient light, plus the exact matte."""
    assets = head.assets
    faces = torch.from_numpy(assets.f)
    uv = head.uv
    rows = np.clip((uv[:, 1] * head.texture.shape[0]).astype(int), 0, head.texture.shape[0] - 1)
    cols = np.clip((uv[:, 0] * head.texture.shape[1]).astype(int), 0, head.texture.shape[1] - 1)
    albedo = torch.from_numpy(head.texture[rows, cols].astype(np.float32))
    sh = initial_lighting(0.6)
    sh[1:4, :] = torch.tensor([0.35, 0.45, 0.3])[:, None]  # a light from above, front, side
    T, C = len(vertices), len(views)
    images = np.zeros((C, T, H, W, 3), np.float32)
    mattes = np.zeros((C, T, H, W), np.float32)
    lmk2d = np.zeros((C, T, 68, 2), np.float32)
    rng = np.random.default_rng(5)
    for t in range(T):
        verts = torch.from_numpy(vertices[t])
        normals = vertex_normals(verts, faces)
        for c, view in enumerate(views):
            with torch.no_grad():
                out = render(view.to_camera(verts), faces, view.K_image, H, W,
                             attributes=torch.cat((albedo, normals), dim=1))
                colour = shade(out.attributes[..., :3], out.attributes[..., 3:], sh)
                background = torch.tensor([0.2, 0.25, 0.3])
                images[c, t] = torch.where(out.mask[..., None], colour, background).clamp(0, 1).numpy()
                mattes[c, t] = out.mask.float().numpy()
                lmk2d[c, t] = view.project(torch.from_numpy(landmarks[t])).numpy()
    lmk2d += rng.normal(0.0, 1.0, lmk2d.shape).astype(np.float32)
    lmk3d = landmarks + rng.normal(0.0, 0.001, landmarks.shape).astype(np.float32)
    return SequenceObservations(
        subject="S", sequence="Q", views=tuple(views), n_frames=T, lmk2d=lmk2d,
        lmk2d_weight=np.ones((C, T, 68), np.float32), lmk3d=lmk3d, valid=np.ones((C, T), bool),
        read_image=lambda c, t: images[c, t], read_matte=lambda c, t: mattes[c, t])


def test_fitter_recovers_shape_pose_and_expression(head) -> None:
    torch.manual_seed(0)
    torch.set_num_threads(1)
    model = HeadModel(assets=head.assets, version="synthetic", source="test")
    config = TrackConfig(rigid_steps=60, landmark_steps=120, silhouette_steps=40, texture_steps=20, photo_steps=60,
                         sequence=SequenceConfig(global_batch=4), shape_frames=2)
    fitter = Fitter(model, config)
    shape, rows = _truth(4, fitter.layer.n_shape, fitter.layer.n_expr)
    params = FrameParams(4, fitter.layer.n_expr)
    params.load(rows, slice(0, 4))
    with torch.no_grad():
        out = fitter.flame(torch.from_numpy(shape), params.values())
    true_v, true_l = out.vertices.numpy(), out.landmarks.numpy()
    views = make_views([(f"c{i}", _camera(a)) for i, a in enumerate((-30.0, 0.0, 30.0))], 1)
    obs = _observations(head, views, true_v, true_l)

    rigid = fitter.rigid_init(FrameRef(obs, 0))
    assert rigid is not None
    start = FrameParams(1, fitter.layer.n_expr)
    start.load(rigid, slice(0, 1))
    with torch.no_grad():
        rigid_v = fitter.flame(torch.zeros(fitter.layer.n_shape), start.values()).vertices[0].numpy()
    subject, _ = fitter.fit_subject([FrameRef(obs, 0), FrameRef(obs, 3)])
    seq = fitter.track_sequence([FrameRef(obs, t) for t in range(4)], subject)
    fitted = fitter.vertices(seq)

    face = model.region("face")
    rigid_mm = np.linalg.norm(rigid_v[face] - true_v[0, face], axis=-1).mean() * 1000.0
    err_mm = np.linalg.norm(fitted[:, face] - true_v[:, face], axis=-1).mean() * 1000.0
    neutral = np.linalg.norm(fitter.vertices(replace(seq, expr=np.zeros_like(seq.expr),
                                                     jaw_pose=np.zeros_like(seq.jaw_pose)))[:, face]
                             - true_v[:, face], axis=-1).mean() * 1000.0
    jaw_err = np.abs(seq.jaw_pose[:, 0] - rows["jaw_pose"][:, 0]).max()
    # Measured: rigid start 3.5 mm, fit 0.42 mm (2.2 mm with 3 colour rounds and 20 steps per frame), jaw
    # within 0.01 rad, 2.6 mm with expression and jaw left at rest. The bounds catch a fitter that loses
    # either the subject stage's gains or the per-frame tracking's.
    assert err_mm < 1.0 and err_mm < 0.3 * rigid_mm, (err_mm, rigid_mm)
    assert neutral > 3.0 * err_mm, (neutral, err_mm)  # expression and jaw were fitted, not left at rest
    assert jaw_err < 0.03, (seq.jaw_pose[:, 0], rows["jaw_pose"][:, 0])
    assert seq.flame_version == "synthetic" and seq.frames.tolist() == [0, 1, 2, 3]


def test_landmark_offsets_turn_with_the_head(head) -> None:
    fitter = Fitter(HeadModel(assets=head.assets, version="synthetic", source="test"), TrackConfig())
    params = FrameParams(1, fitter.layer.n_expr)
    with torch.no_grad():
        params.rotation[0] = torch.tensor([0.0, np.pi / 2, 0.0])  # a quarter turn about +y: x -> -z
        out = fitter.flame(torch.zeros(fitter.layer.n_shape), params.values())
        assert torch.equal(fitter.detected_landmarks(out, params.values()), out.landmarks)  # none fitted yet
        fitter.landmark_offsets = torch.zeros(68, 3)
        fitter.landmark_offsets[30] = torch.tensor([0.003, 0.0, 0.0])
        moved = fitter.detected_landmarks(out, params.values()) - out.landmarks
    assert torch.allclose(moved[0, 30], torch.tensor([0.0, 0.0, -0.003]), atol=1e-7)
    assert float(moved[0, :30].abs().max()) == 0.0


def test_a_non_finite_step_is_skipped_and_counted(head) -> None:
    fitter = Fitter(HeadModel(assets=head.assets, version="synthetic", source="test"), TrackConfig())
    p = torch.nn.Parameter(torch.tensor([1.0, 2.0]))
    fitter._optimise("nan", [p], 3, 0.1, lambda: (p * torch.tensor([float("nan"), 1.0])).sum())
    assert fitter.skipped_steps == 3 and p.tolist() == [1.0, 2.0]  # no step taken, nothing poisoned
    fitter._optimise("finite", [p], 3, 0.1, lambda: (p ** 2).sum())
    assert fitter.skipped_steps == 3 and float(p.detach().abs().sum()) < 3.0
