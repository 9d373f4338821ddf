"""The torch reference is differentiable and its gradients are right (gradcheck, float64)."""

from __future__ import annotations

import pytest
import torch

from training.splat import Gaussians, SplatSettings, render
from training.splat.reference import covariance, quat_to_rotmat


def _gradcheck(scenes, sh_degree, settings, background):
    g = scenes["random"](4, seed=3, spread=0.05, log_scale=-3.0, sh_degree=sh_degree)
    cam = scenes["camera"](10, 8, focal=1.0)
    names = list(g.tensors())

    def run(*tensors):
        out = render(Gaussians(**dict(zip(names, tensors))), cam, background, backend="torch", settings=settings)
        return out.rgb, out.alpha, out.depth

    inputs = tuple(t.detach().clone().requires_grad_(True) for t in g.tensors().values())
    assert torch.autograd.gradcheck(run, inputs, eps=1e-6, atol=1e-5, rtol=1e-4, fast_mode=True)


@pytest.mark.parametrize("sh_degree, antialiased", [(None, False), (3, True), (1, False)])
def test_reference_gradcheck(scenes, sh_degree, antialiased):
    _gradcheck(scenes, sh_degree, SplatSettings(antialiased=antialiased),
               torch.tensor([0.2, 0.4, 0.6], dtype=torch.float64))


def test_reference_covariance_is_rotated_scale():
    q = torch.tensor([[0.9, 0.1, -0.3, 0.2]], dtype=torch.float64)
    R = quat_to_rotmat(q)[0]
    assert torch.allclose(R @ R.T, torch.eye(3, dtype=torch.float64), atol=1e-12)
    assert torch.isclose(torch.det(R), torch.tensor(1.0, dtype=torch.float64))
    ls = torch.tensor([[-1.0, 0.0, 0.5]], dtype=torch.float64)
    cov = covariance(ls, q)[0]
    eig = torch.linalg.eigvalsh(cov)
    assert torch.allclose(eig, torch.exp(2 * ls[0]).sort().values, atol=1e-12)


def test_single_gaussian_matches_closed_form(scenes):
    """One isotropic Gaussian straight ahead: the image is o exp(-d^2 / 2 s^2) with s^2 = (f sigma / z)^2 + 0.3."""
    cam = scenes["camera"](21, 21, distance=2.0, focal=1.0)
    sigma = 0.02
    g = Gaussians(means=torch.zeros(1, 3, dtype=torch.float64), log_scales=torch.full((1, 3),
                                                                                      float(torch.log(torch.tensor(sigma)))),
                  quats=torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64),
                  opacity_logits=torch.zeros(1, dtype=torch.float64), rgb=torch.ones(1, 3, dtype=torch.float64))
    out = render(g, cam, backend="torch")
    s2 = (21 * sigma / 2.0) ** 2 + 0.3
    ys, xs = torch.meshgrid(torch.arange(21.0, dtype=torch.float64), torch.arange(21.0, dtype=torch.float64),
                            indexing="ij")
    d2 = (xs - cam.K[0, 2]) ** 2 + (ys - cam.K[1, 2]) ** 2
    expected = 0.5 * torch.exp(-d2 / (2 * s2))
    expected = torch.where(expected >= 1 / 255, expected, torch.zeros_like(expected))
    assert torch.allclose(out.alpha, expected, atol=1e-9)
    assert torch.allclose(out.depth[expected > 0], torch.full_like(out.depth[expected > 0], 2.0))
