"""A small GaussianAvatars-format scene for the avatar's tests and benchmark: a FLAME-format head with teeth
(subdivided; by default a tiny one, about 420 faces), posed with known FLAME parameters and drawn by the
splat renderer from a ground-truth bound avatar (one opaque Gaussian per face, colour a smooth pattern)."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import torch

from gsdata.media.image import write_alpha, write_png
from tracking.flame import FlameAssets, LipRings, TeethProportions, add_teeth, save_flame_dir, subdivide_region

N_SHAPE, N_EXPR = 2, 3
RING = 5
ANGLES = (-50.0, -20.0, 5.0, 30.0)
"""Camera yaw angles, degrees (0 looks at the face); index 1 is the frontal camera by the mean-direction rule."""
SIZE = (40, 48)
"""(width, height) of the images, pixels."""
SEQUENCE = "take"
"""The scene's one sequence: timestep t is its frame t (the transforms' timestep_id)."""


def _ellipsoid(rings: int = 8, segments: int = 14) -> tuple[np.ndarray, np.ndarray]:
    theta = np.linspace(0, math.pi, rings + 2)[1:-1]
    phi = np.arange(segments) * 2 * math.pi / segments
    t, p = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(t) * np.sin(p) * 0.08, np.cos(t) * 0.11, np.sin(t) * np.cos(p) * 0.09], -1).reshape(-1, 3)
    verts = np.concatenate([[[0, 0.11, 0]], ring, [[0, -0.11, 0]]])
    grid = np.arange(rings * segments).reshape(rings, segments) + 1
    nxt = np.roll(grid, -1, 1)
    faces = np.concatenate([
        np.stack([np.zeros(segments, int), grid[0], nxt[0]], -1),
        np.stack([grid[:-1], grid[1:], nxt[1:]], -1).reshape(-1, 3),
        np.stack([grid[:-1], nxt[1:], nxt[:-1]], -1).reshape(-1, 3),
        np.stack([np.full(segments, len(verts) - 1), nxt[-1], grid[-1]], -1)])
    return verts, faces


def tiny_head(seed: int = 0) -> FlameAssets:
    """About 250 faces: an ellipsoid skull, a lip strip, GaussianAvatars' teeth (subdivided), 5 joints."""
    rng = np.random.default_rng(seed)
    skull, skull_faces = _ellipsoid()
    x = np.linspace(-0.02, 0.02, RING)
    lips = np.concatenate([np.stack([x, np.full(RING, y), np.full(RING, 0.092)], 1) for y in (-0.035, -0.043)])
    upper = len(skull) + np.arange(RING)
    lower = upper + RING
    lip_faces = [(upper[i], lower[i], upper[i + 1]) for i in range(RING - 1)]
    lip_faces += [(upper[i + 1], lower[i], lower[i + 1]) for i in range(RING - 1)]
    v = np.concatenate([skull, lips])
    f = np.concatenate([skull_faces, np.array(lip_faces)])
    joints = np.array([[0, -0.05, 0], [0, -0.08, -0.02], [0, -0.04, 0.02], [0.03, 0.03, 0.07], [-0.03, 0.03, 0.07]])
    weights = np.zeros((len(v), 5))
    weights[:, 1] = 1.0
    weights[v[:, 1] < -0.03, 1], weights[v[:, 1] < -0.03, 2] = 0.0, 1.0
    regressor = np.zeros((5, len(v)))
    for j, target in enumerate(joints):
        regressor[j, np.argsort(np.linalg.norm(v - target, axis=1))[:3]] = 1.0 / 3
    waves = np.stack([np.sin(25 * v @ rng.normal(size=3) + rng.uniform(0, 6)) for _ in range(3 * (N_SHAPE + N_EXPR))])
    assets = FlameAssets(
        v_template=v, f=f, shapedirs=3e-3 * waves.T.reshape(len(v), 3, N_SHAPE + N_EXPR),
        posedirs=np.zeros((len(v), 3, 36)), J_regressor=sp.csc_matrix(regressor), weights=weights,
        kintree_table=np.array([[-1, 0, 1, 1, 1], [0, 1, 2, 3, 4]]), n_shape=N_SHAPE, n_expr=N_EXPR,
        version="synthetic", masks={"lips": np.r_[upper, lower]}, source="tiny test head")
    rings = LipRings(upper=tuple(upper.tolist()), lower=tuple(lower.tolist()))
    return subdivide_region(add_teeth(assets, rings, TeethProportions()), "teeth")


def camera(angle_deg: float, distance: float = 0.6) -> tuple[np.ndarray, float]:
    """(OpenCV world_2_cam 4x4, camera_angle_x) of a camera on a circle around the y axis looking at the origin."""
    a = math.radians(angle_deg)
    centre = np.array([distance * math.sin(a), 0.0, distance * math.cos(a)])
    forward = -centre / np.linalg.norm(centre)
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = R, -R @ centre
    return w2c, 2 * math.atan(0.16 / distance)


def gl_camera_to_world(w2c: np.ndarray) -> np.ndarray:
    c2w = np.linalg.inv(w2c)
    c2w[:3, 1:3] *= -1
    return c2w


def frames(n: int, n_expr: int = N_EXPR, n_shape: int = N_SHAPE, seed: int = 1) -> list[dict[str, np.ndarray]]:
    """n sets of FLAME parameters (GaussianAvatars' keys), small random poses and expressions."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        out.append({"rotation": rng.normal(scale=0.05, size=(1, 3)), "neck_pose": np.zeros((1, 3)),
                    "jaw_pose": np.array([[abs(rng.normal(scale=0.1)), 0, 0]]), "eyes_pose": np.zeros((1, 6)),
                    "translation": rng.normal(scale=0.005, size=(1, 3)),
                    "expr": rng.normal(scale=1.0, size=(1, n_expr)),
                    "shape": np.resize([0.5, -0.3], n_shape), "static_offset": np.zeros((1, 0, 3))})
    return out


def truth_model(assets: FlameAssets, seed: int = 2):
    """A ground-truth avatar: one opaque Gaussian per face, colour a smooth pattern of the face's position."""
    from training.avatar.model import AvatarModel
    from training.splat.reference import SH_C0

    faces = torch.as_tensor(assets.f, dtype=torch.long)
    model = AvatarModel(faces, torch.arange(len(faces)), assets.n_expr, mode="sh", sh_degree=0)
    centre = assets.v_template[assets.f].mean(1)
    colour = 0.5 + 0.4 * np.sin(np.stack([40 * centre[:, 0], 30 * centre[:, 1] + 1, 50 * centre[:, 2] + 2], 1))
    with torch.no_grad():
        model.sh[:, 0] = (torch.as_tensor(colour, dtype=torch.float32) - 0.5) / SH_C0
        model.log_scales.fill_(math.log(0.7))
        model.log_scales[:, 2] = math.log(0.2)
        model.opacity_logits.fill_(3.0)
    return model


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    buffer = io.BytesIO()
    np.savez(buffer, **{k: np.asarray(v, np.float32) for k, v in arrays.items()})
    path.write_bytes(buffer.getvalue())


def write_scene(root: Path, n_train: int = 4, n_test: int = 1, val_camera: int | None = 1,
                assets: FlameAssets | None = None, size: tuple[int, int] = SIZE) -> Path:
    """root/flame (the head: ``assets``, default `tiny_head`) and root/export (the GaussianAvatars folder) with
    images of ``size`` (width, height); returns root."""
    from training.avatar.head import AvatarHead
    from training.splat.camera import SplatCamera
    from training.splat.dispatch import render

    assets = tiny_head() if assets is None else assets
    save_flame_dir(assets, root / "flame")
    head = AvatarHead.from_dir(root / "flame", subdivide=True)
    truth = truth_model(assets)
    out = root / "export"
    for sub in ("images", "fg_masks", "flame_param"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    params = frames(n_train + n_test, assets.n_expr, assets.n_shape)
    n_v = assets.n_vertices
    splits: dict[str, list[dict]] = {"train": [], "val": [], "test": []}
    for t, p in enumerate(params):
        p = {**p, "static_offset": np.zeros((1, n_v, 3))}
        write_npz(out / "flame_param" / f"{t:05d}.npz", p)
        flame = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in p.items()}
        verts = head.layer(shape=flame["shape"][None], expr=flame["expr"], rotation=flame["rotation"],
                           neck_pose=flame["neck_pose"], jaw_pose=flame["jaw_pose"], eyes_pose=flame["eyes_pose"],
                           translation=flame["translation"]).vertices[0]
        for c, angle in enumerate(ANGLES):
            w2c, fovx = camera(angle)
            w, h = size
            f = w / (2 * math.tan(fovx / 2))
            cam = SplatCamera(K=torch.tensor([[f, 0, w / 2 - 0.5], [0, f, h / 2 - 0.5], [0, 0, 1]]),
                              world_2_cam=torch.as_tensor(w2c, dtype=torch.float32), width=w, height=h)
            centre = torch.as_tensor(np.linalg.inv(w2c)[:3, 3], dtype=torch.float32)
            with torch.no_grad():
                img = render(truth.gaussians(verts, flame["expr"][0], flame["rotation"][0], centre), cam,
                             torch.zeros(3), backend="cpu")
            # Stored un-premultiplied with its matte, so the reader's composite over white is the render over white.
            alpha = img.alpha.clamp(1e-6, 1)[..., None]
            write_png(out / "images" / f"{t:05d}_{c:02d}.png",
                      np.round((img.rgb / alpha).clamp(0, 1).numpy() * 255).astype(np.uint8))
            write_alpha(out / "fg_masks" / f"{t:05d}_{c:02d}.png", img.alpha.clamp(0, 1).numpy())
            split = "test" if t >= n_train else ("val" if c == val_camera else "train")
            splits[split].append({
                "file_path": f"images/{t:05d}_{c:02d}.png", "fg_mask_path": f"fg_masks/{t:05d}_{c:02d}.png",
                "flame_param_path": f"flame_param/{t:05d}.npz", "timestep_index": t,
                "timestep_id": f"{SEQUENCE}/{t:05d}", "camera_index": c,
                "camera_id": f"cam{c}", "transform_matrix": gl_camera_to_world(w2c).tolist(),
                "camera_angle_x": fovx, "w": w, "h": h})
    write_npz(out / "canonical_flame_param.npz", {**{k: np.zeros_like(v) for k, v in params[0].items()},
                                                  "shape": params[0]["shape"], "static_offset": np.zeros((1, n_v, 3))})
    for split, entries in splits.items():
        (out / f"transforms_{split}.json").write_text(json.dumps({"frames": entries}))
    return root

