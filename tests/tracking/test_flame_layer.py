from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from gsdata.geometry.rotation import rodrigues_torch as rodrigues
from tracking.flame.layer import FlameLayer
from tracking.flame.reference import reference_forward

NAMES = ("shape", "expr", "rotation", "neck_pose", "jaw_pose", "eyes_pose", "translation", "static_offset")


def random_params(assets, batch: int, seed: int, scale: float = 0.4) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "shape": rng.normal(size=(batch, assets.n_shape)),
        "expr": rng.normal(size=(batch, assets.n_expr)),
        "rotation": rng.normal(scale=scale, size=(batch, 3)),
        "neck_pose": rng.normal(scale=scale, size=(batch, 3)),
        "jaw_pose": rng.normal(scale=scale, size=(batch, 3)),
        "eyes_pose": rng.normal(scale=scale, size=(batch, 6)),
        "translation": rng.normal(scale=0.1, size=(batch, 3)),
        "static_offset": rng.normal(scale=2e-3, size=(batch, assets.n_vertices, 3)),
    }


def as_torch(params: dict[str, np.ndarray], dtype: torch.dtype) -> dict[str, torch.Tensor]:
    return {k: torch.tensor(v, dtype=dtype) for k, v in params.items()}


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_matches_numpy_reference(head, dtype) -> None:
    assets = head.assets
    params = random_params(assets, batch=4, seed=3)
    out = FlameLayer(assets, dtype=dtype)(**as_torch(params, dtype))
    for b in range(4):
        ref = reference_forward(assets, **{k: v[b] for k, v in params.items()})
        np.testing.assert_allclose(out.vertices[b].double().numpy(), ref.vertices, atol=1e-5, rtol=0)
        np.testing.assert_allclose(out.joints[b].double().numpy(), ref.joints, atol=1e-5, rtol=0)
        np.testing.assert_allclose(out.landmarks[b].double().numpy(), ref.landmarks, atol=1e-5, rtol=0)
    assert out.vertices.shape == (4, assets.n_vertices, 3)
    assert out.joints.shape == (4, 5, 3)
    assert out.landmarks.shape == (4, 68, 3)


def test_large_rotations_match_reference(head) -> None:
    assets = head.assets
    params = random_params(assets, batch=2, seed=5, scale=2.0)
    out = FlameLayer(assets, dtype=torch.float64)(**as_torch(params, torch.float64))
    for b in range(2):
        ref = reference_forward(assets, **{k: v[b] for k, v in params.items()})
        np.testing.assert_allclose(out.vertices[b].numpy(), ref.vertices, atol=1e-9)


def test_zero_parameters_give_template(head) -> None:
    assets = head.assets
    layer = FlameLayer(assets, dtype=torch.float64)
    zeros = {k: torch.zeros_like(v) for k, v in as_torch(random_params(assets, 2, 0), torch.float64).items()}
    out = layer(**zeros)
    np.testing.assert_allclose(out.vertices[1].numpy(), assets.v_template, atol=1e-12)
    np.testing.assert_allclose(out.joints[0].numpy(), assets.j_regressor_dense() @ assets.v_template, atol=1e-12)


def test_static_offset_moves_joints_and_broadcasts(head) -> None:
    assets = head.assets
    layer = FlameLayer(assets, dtype=torch.float64)
    params = as_torch(random_params(assets, 3, 7), torch.float64)
    shift = torch.full((1, assets.n_vertices, 3), 0.01, dtype=torch.float64)
    params["static_offset"] = shift
    params["rotation"] = torch.zeros(3, 3, dtype=torch.float64)
    base = layer(**{**params, "static_offset": None})
    moved = layer(**params)
    # A uniform offset is a rest-pose translation: with the root unrotated it survives posing.
    torch.testing.assert_close(moved.joints, base.joints + 0.01)
    torch.testing.assert_close(moved.vertices, base.vertices + 0.01)


def test_shape_vector_broadcasts(head) -> None:
    layer = FlameLayer(head.assets, dtype=torch.float64)
    params = as_torch(random_params(head.assets, 3, 11), torch.float64)
    params["shape"] = params["shape"][0]
    single = layer(**params)
    params["shape"] = params["shape"].expand(3, -1)
    torch.testing.assert_close(single.vertices, layer(**params).vertices)


def test_truncated_bases(head) -> None:
    assets = head.assets
    full = FlameLayer(assets, dtype=torch.float64)
    small = FlameLayer(assets, n_shape=2, n_expr=1, dtype=torch.float64)
    params = as_torch(random_params(assets, 2, 13), torch.float64)
    padded = dict(params)
    padded["shape"] = torch.cat([params["shape"][:, :2], torch.zeros(2, assets.n_shape - 2, dtype=torch.float64)], 1)
    padded["expr"] = torch.cat([params["expr"][:, :1], torch.zeros(2, assets.n_expr - 1, dtype=torch.float64)], 1)
    reduced = {**params, "shape": params["shape"][:, :2], "expr": params["expr"][:, :1]}
    torch.testing.assert_close(small(**reduced).vertices, full(**padded).vertices)
    with pytest.raises(ValueError, match="exceed"):
        FlameLayer(assets, n_shape=assets.n_shape + 1)


def test_bad_shapes_are_named(head) -> None:
    layer = FlameLayer(head.assets)
    params = as_torch(random_params(head.assets, 2, 1), torch.float32)
    with pytest.raises(ValueError, match="eyes_pose"):
        layer(**{**params, "eyes_pose": torch.zeros(2, 3)})
    with pytest.raises(ValueError, match="static_offset"):
        layer(**{**params, "static_offset": torch.zeros(2, 5, 3)})


def test_gradcheck_all_parameters(head) -> None:
    assets = head.assets
    layer = FlameLayer(assets, dtype=torch.float64)
    params = as_torch(random_params(assets, 2, 17), torch.float64)
    inputs = tuple(params[n].requires_grad_() for n in NAMES)
    rng = torch.Generator().manual_seed(0)
    w_v = torch.randn(2, assets.n_vertices, 3, generator=rng, dtype=torch.float64)
    w_l = torch.randn(2, 68, 3, generator=rng, dtype=torch.float64)
    w_j = torch.randn(2, 5, 3, generator=rng, dtype=torch.float64)

    def scalar(*args: torch.Tensor) -> torch.Tensor:
        out = layer(**dict(zip(NAMES, args, strict=True)))
        return (out.vertices * w_v).sum() + (out.landmarks * w_l).sum() + (out.joints * w_j).sum()

    assert torch.autograd.gradcheck(scalar, inputs, eps=1e-6, atol=1e-5)


def test_gradients_reach_every_parameter_at_zero_pose(head) -> None:
    assets = head.assets
    layer = FlameLayer(assets)
    shapes = as_torch(random_params(assets, 2, 2), torch.float32)
    params = {k: torch.zeros_like(v).requires_grad_() for k, v in shapes.items()}
    out = layer(**params)
    target = torch.randn_like(out.vertices)
    ((out.vertices - target) ** 2).sum().backward()
    for name in NAMES:
        grad = params[name].grad
        assert grad is not None and torch.isfinite(grad).all() and grad.abs().sum() > 0, name


def test_rodrigues_against_scipy_and_small_angles() -> None:
    rng = np.random.default_rng(4)
    vectors = np.concatenate([rng.normal(size=(50, 3)) * 2, rng.normal(size=(20, 3)) * 1e-4, np.zeros((1, 3))])
    mats = rodrigues(torch.tensor(vectors)).numpy()
    np.testing.assert_allclose(mats, Rotation.from_rotvec(vectors).as_matrix(), atol=1e-12)
    # The Taylor branch and the closed form meet at the switch-over without a step.
    edge = torch.tensor([[1e-3 - 1e-9, 0.0, 0.0], [1e-3 + 1e-9, 0.0, 0.0]], dtype=torch.float64)
    near = rodrigues(edge)
    assert torch.allclose(near[0], near[1], atol=1e-8)
