"""The numba `cpu` backend draws what the torch reference draws, with the same gradients.

Tolerances: the cpu compositor works in float32 (projection in float64), the reference here in
float64. Images agree to 2e-5 absolute; each gradient to 1e-3 of its largest entry (float32 rounding
of transmittance recovered by division over up to a few hundred layers).
"""

from __future__ import annotations

import math

import pytest
import torch

from training.splat import Gaussians, SplatSettings, render
from training.splat.mesh_init import gaussians_on_mesh

IMAGE_ATOL = 2e-5
GRAD_RTOL = 1e-3


def _loss(out):
    gen = torch.Generator().manual_seed(7)
    w = torch.randn(out.rgb.shape, generator=gen, dtype=out.rgb.dtype)
    return (out.rgb * w).sum() + 0.3 * out.alpha.sum() + 0.05 * (out.depth * out.alpha.detach()).sum()


def compare(scenes, gaussians, camera, settings=None, background=None):
    """Render with both backends, backpropagate the same loss, assert agreement; returns both renders."""
    background = torch.tensor([0.1, 0.5, 0.9], dtype=torch.float64) if background is None else background
    renders, leaves = {}, {}
    for backend in ("torch", "cpu"):
        g = scenes["with_grad"](gaussians)
        out = render(g, camera, background, backend=backend, settings=settings)
        if len(g):
            _loss(out).backward()
        renders[backend], leaves[backend] = out, g
    ref, cpu = renders["torch"], renders["cpu"]
    assert cpu.backend == "cpu"
    for name in ("rgb", "alpha", "depth"):
        diff = (getattr(ref, name) - getattr(cpu, name)).abs().max().item()
        tol = IMAGE_ATOL * (10.0 if name == "depth" else 1.0)
        assert diff <= tol, f"{name} differs by {diff}"
    assert torch.equal(ref.visible, cpu.visible) and torch.equal(ref.radii, cpu.radii)
    if len(gaussians):
        pairs = [(f, getattr(leaves["torch"], f).grad, getattr(leaves["cpu"], f).grad) for f in gaussians.tensors()]
        pairs.append(("means2d", ref.means2d_grad(), cpu.means2d_grad()))
        for name, a, b in pairs:
            scale = a.abs().max().item()
            diff = (a - b).abs().max().item()
            assert diff <= GRAD_RTOL * scale + 1e-7, f"gradient of {name}: differs by {diff} (largest {scale})"
    return ref, cpu


def test_random_scene(scenes):
    ref, _ = compare(scenes, scenes["random"](400, seed=1), scenes["camera"](64, 48))
    assert ref.alpha.max() > 0.9 and ref.visible.sum() > 350  # the scene is not trivially empty


@pytest.mark.parametrize("sh_degree", [0, 3])
def test_sh_colours_and_antialiased(scenes, sh_degree):
    compare(scenes, scenes["random"](200, seed=2, sh_degree=sh_degree), scenes["camera"](40, 30),
            SplatSettings(antialiased=True, alpha_max=0.999))


def test_head_like_surface(scenes):
    """Flat Gaussians covering a head-sized ellipsoid at 1 m: many layers, T reaches its floor."""
    g = gaussians_on_mesh(*scenes["ellipsoid"](), count=1500, seed=0, opacity=0.9)
    g64 = Gaussians(**{k: v.double() for k, v in g.tensors().items()}, binding=g.binding)
    ref, _ = compare(scenes, g64, scenes["camera"](48, 64, focal=2.0))
    assert (ref.alpha > 0.999).sum() > 100


def test_image_borders_and_off_screen(scenes):
    """Gaussians centred outside the image whose footprint reaches in, and wide ones on the corners."""
    cam = scenes["camera"](32, 24)
    g = scenes["random"](120, seed=4, spread=0.01, log_scale=-3.0)
    half = torch.tensor([32 / 2 / (1.9 * 32), 24 / 2 / (1.9 * 32), 0.0], dtype=torch.float64)
    signs = torch.tensor([[1, 1, 0], [-1, 1, 0], [1, -1, 0], [-1, -1, 0], [1, 0, 0], [0, -1, 0]], dtype=torch.float64)
    offsets = signs.repeat(20, 1) * half * (1.0 + 0.3 * torch.rand(120, 1, generator=torch.Generator().manual_seed(0)))
    g = Gaussians(means=g.means + offsets, log_scales=g.log_scales, quats=g.quats, opacity_logits=g.opacity_logits,
                  rgb=g.rgb)
    ref, _ = compare(scenes, g, cam)
    assert ref.alpha[0].max() > 0.05 and ref.alpha[:, -1].max() > 0.05


def test_behind_camera_and_near_plane(scenes):
    """Gaussians behind the camera, straddling the near plane, and just beyond it."""
    cam = scenes["camera"](32, 24, distance=1.0)
    g = scenes["random"](90, seed=5, spread=0.02, log_scale=-3.5)
    z = torch.cat([torch.full((30,), 1.5), torch.full((30,), 1.0 - 0.005), torch.linspace(0.0, 0.995, 30)])
    means = torch.stack([g.means[:, 0] * 0.1, g.means[:, 1] * 0.1, z.double()], -1)  # world z: camera at z = 1
    g = Gaussians(means=means, log_scales=g.log_scales, quats=g.quats, opacity_logits=g.opacity_logits, rgb=g.rgb)
    ref, _ = compare(scenes, g, cam, SplatSettings(near_plane=0.01))
    assert not ref.visible[:30].any() and ref.visible[60:].any()


def test_degenerate_gaussians(scenes):
    """Flat (one axis e^-20), needle, huge (covering the image) and tiny (sub-pixel, dilation-dominated)."""
    g = scenes["random"](80, seed=6, spread=0.05)
    ls = g.log_scales.clone()
    ls[:20, 2] = -20.0
    ls[20:30, :2] = -20.0
    ls[30:35] = math.log(0.5)
    ls[35:60] = -14.0
    g = Gaussians(means=g.means, log_scales=ls, quats=g.quats, opacity_logits=g.opacity_logits - 2.0, rgb=g.rgb)
    compare(scenes, g, scenes["camera"](32, 24))


def test_opaque_stack_hits_clamp_and_transmittance_floor(scenes):
    g = scenes["random"](60, seed=8, spread=0.01, log_scale=-2.5)
    g = Gaussians(means=g.means, log_scales=g.log_scales, quats=g.quats,
                  opacity_logits=torch.full((60,), 6.0, dtype=torch.float64), rgb=g.rgb)
    ref, _ = compare(scenes, g, scenes["camera"](24, 24))
    assert (1 - ref.alpha).min() < 1e-3


def test_empty_images(scenes):
    cam = scenes["camera"](16, 12)
    background = torch.tensor([0.25, 0.5, 0.75], dtype=torch.float64)
    empty = scenes["random"](0)
    far_away = scenes["random"](10, seed=9)
    far_away = Gaussians(means=far_away.means + torch.tensor([0.0, 0.0, 5.0], dtype=torch.float64),
                         log_scales=far_away.log_scales, quats=far_away.quats,
                         opacity_logits=far_away.opacity_logits, rgb=far_away.rgb)
    for g in (empty, far_away):
        ref, cpu = compare(scenes, g, cam, background=background)
        assert torch.allclose(cpu.rgb, background.expand(12, 16, 3)) and not cpu.alpha.any()


def test_tile_size_does_not_change_the_image(scenes):
    g = scenes["random"](300, seed=10)
    cam = scenes["camera"](50, 34)
    a = render(g, cam, backend="cpu", settings=SplatSettings(tile_size=16))
    b = render(g, cam, backend="cpu", settings=SplatSettings(tile_size=8))
    assert torch.allclose(a.rgb, b.rgb, atol=1e-6) and torch.allclose(a.alpha, b.alpha, atol=1e-6)


def test_screen_mean_gradient_is_exposed(scenes):
    g = scenes["with_grad"](scenes["random"](50, seed=11))
    out = render(g, scenes["camera"](32, 24), backend="cpu")
    out.rgb.sum().backward()
    grad = out.means2d_grad()
    assert grad is not None and grad.shape == (50, 2)
    assert torch.all(grad[~out.visible] == 0) and grad[out.visible].abs().sum() > 0
    assert torch.all((out.radii > 0).any(1) == out.visible)


def test_bad_input_is_refused(scenes):
    g = scenes["random"](5)
    with pytest.raises(ValueError, match="backend"):
        render(g, scenes["camera"](8, 8), backend="vulkan")
    with pytest.raises(ValueError, match="quats"):
        Gaussians(means=g.means, log_scales=g.log_scales, quats=g.quats[:, :3], opacity_logits=g.opacity_logits,
                  rgb=g.rgb)
    with pytest.raises(ValueError, match="exactly one"):
        Gaussians(means=g.means, log_scales=g.log_scales, quats=g.quats, opacity_logits=g.opacity_logits)


@pytest.mark.slow
def test_synthetic_head(scenes):
    """Gaussians on the synthetic rig's head mesh (the scene the benchmark times), front and profile views."""
    from synth.head import build_head

    assets = build_head().assets
    g = gaussians_on_mesh(assets.v_template, assets.f, count=3000, seed=2)
    g64 = Gaussians(**{k: v.double() for k, v in g.tensors().items()}, binding=g.binding)
    front = scenes["camera"](48, 56, distance=0.8, focal=2.0)
    ref, _ = compare(scenes, g64, front)
    assert (ref.alpha > 0.99).sum() > 200
    turn = torch.tensor([[0.0, 0, 1, 0], [0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 1]], dtype=torch.float64)
    side = type(front)(K=front.K, world_2_cam=front.world_2_cam @ turn, width=48, height=56)
    compare(scenes, g64, side)
