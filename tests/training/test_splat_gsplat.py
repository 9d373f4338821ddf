"""The gsplat backend (CUDA) agrees with the cpu backend; skipped where torch sees no GPU."""

from __future__ import annotations

import pytest
import torch

from training.splat import Gaussians, SplatSettings, render
from training.splat.dispatch import pick_backend

needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(),
                                reason="gsplat rasterizes only on CUDA and torch sees no GPU here")


def test_auto_picks_cpu_without_cuda_tensors():
    assert pick_backend("auto", torch.device("cpu")) == "cpu"


def test_gsplat_refuses_cpu_tensors(scenes):
    with pytest.raises(ValueError, match="CUDA"):
        render(scenes["random"](3, dtype=torch.float32), scenes["camera"](8, 8, dtype=torch.float32), backend="gsplat")


@needs_cuda
@pytest.mark.parametrize("antialiased, sh_degree", [(False, None), (True, 3)])
def test_gsplat_agrees_with_cpu(scenes, antialiased, sh_degree):
    """Images within 2e-3, gradients within 2e-2 of their largest entry (float32 and __expf on the GPU)."""
    g = scenes["random"](500, seed=12, sh_degree=sh_degree, dtype=torch.float32)
    cam = scenes["camera"](96, 64, dtype=torch.float32)
    settings = SplatSettings(antialiased=antialiased, alpha_max=0.999)  # gsplat's fixed clamp
    background = torch.tensor([0.1, 0.5, 0.9])
    out, leaves = {}, {}
    for backend, device in (("cpu", "cpu"), ("gsplat", "cuda")):
        fields = {k: v.detach().to(device).clone().requires_grad_(True) for k, v in g.tensors().items()}
        leaves[backend] = Gaussians(**fields)
        r = render(leaves[backend], cam.to(torch.float32, device), background.to(device), backend=backend,
                   settings=settings)
        weights = torch.linspace(-1, 1, r.rgb.numel(), device=device).reshape(r.rgb.shape)
        ((r.rgb * weights).sum() + r.alpha.sum()).backward()
        out[backend] = r
    cpu, gpu = out["cpu"], out["gsplat"]
    for name in ("rgb", "alpha"):
        assert (getattr(cpu, name) - getattr(gpu, name).cpu()).abs().max() < 2e-3, name
    assert torch.equal(cpu.visible, gpu.visible.cpu())
    assert (cpu.means2d - gpu.means2d.cpu()).abs().max() < 1e-3
    for name in g.tensors():
        a, b = getattr(leaves["cpu"], name).grad, getattr(leaves["gsplat"], name).grad.cpu()
        assert (a - b).abs().max() <= 2e-2 * a.abs().max() + 1e-6, name
    a, b = cpu.means2d_grad(), gpu.means2d_grad().cpu()
    assert (a - b).abs().max() <= 2e-2 * a.abs().max() + 1e-6
