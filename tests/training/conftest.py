"""Scenes for the splat renderer tests."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from training.splat import Gaussians, SplatCamera


def look_camera(width: int, height: int, distance: float = 1.0, focal: float = 1.9,
                dtype: torch.dtype = torch.float64) -> SplatCamera:
    """Camera at (0, 0, distance) looking down -z at the origin, y up in the world; K off-centre a little."""
    K = torch.tensor([[focal * width, 0, width / 2 - 0.3], [0, focal * width, height / 2 + 0.2], [0, 0, 1]],
                     dtype=dtype)
    M = torch.tensor([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, distance], [0, 0, 0, 1]], dtype=dtype)
    return SplatCamera(K=K, world_2_cam=M, width=width, height=height)


def random_gaussians(n: int, seed: int = 0, spread: float = 0.15, log_scale: float = -4.0, sh_degree: int | None = None,
                     dtype: torch.dtype = torch.float64) -> Gaussians:
    g = torch.Generator().manual_seed(seed)
    rnd = lambda *shape: torch.randn(*shape, generator=g, dtype=dtype)  # noqa: E731
    colour = {"rgb": torch.rand(n, 3, generator=g, dtype=dtype)} if sh_degree is None else \
        {"sh": 0.5 * rnd(n, (sh_degree + 1) ** 2, 3)}
    return Gaussians(means=rnd(n, 3) * spread, log_scales=rnd(n, 3) * 0.5 + log_scale, quats=rnd(n, 4),
                     opacity_logits=rnd(n), **colour)


def ellipsoid_mesh(rings: int = 24, segments: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """A head-sized ellipsoid (16 x 24 x 20 cm) as a triangle mesh: vertices (V,3), faces (F,3)."""
    theta = np.linspace(0, math.pi, rings + 2)[1:-1]
    phi = np.arange(segments) * 2 * math.pi / segments
    t, p = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(t) * np.cos(p) * 0.08, -np.cos(t) * 0.12, np.sin(t) * np.sin(p) * 0.1], -1).reshape(-1, 3)
    verts = np.concatenate([[[0, -0.12, 0]], ring, [[0, 0.12, 0]]])
    grid = np.arange(rings * segments).reshape(rings, segments) + 1
    nxt = np.roll(grid, -1, 1)
    faces = np.concatenate([
        np.stack([np.zeros(segments, int), nxt[0], grid[0]], -1),
        np.stack([grid[:-1], nxt[1:], grid[1:]], -1).reshape(-1, 3),
        np.stack([grid[:-1], nxt[:-1], nxt[1:]], -1).reshape(-1, 3),
        np.stack([np.full(segments, len(verts) - 1), grid[-1], nxt[-1]], -1)])
    return verts, faces


def with_grad(gaussians: Gaussians) -> Gaussians:
    """A copy whose differentiable fields are fresh leaves that require grad."""
    fields = {k: v.detach().clone().requires_grad_(True) for k, v in gaussians.tensors().items()}
    return Gaussians(**fields, binding=gaussians.binding)


@pytest.fixture
def camera_factory():
    return look_camera


@pytest.fixture
def scenes():
    """The scene builders, for tests in this folder."""
    return {"random": random_gaussians, "ellipsoid": ellipsoid_mesh, "with_grad": with_grad, "camera": look_camera}
