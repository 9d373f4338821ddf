"""The torch Hessian ridge filters against scikit-image, and the pluggable wrinkle backbone."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from skimage import color, data, filters, transform

from training.perceptual.weights import WeightFileError
from training.perceptual.wrinkle import (
    CreaseNet,
    HessianRidgeBank,
    WrinkleBackbone,
    frangi,
    load_wrinkle_backbone,
    sato,
    save_crease_net,
)

# scipy's "reflect" border is reproduced, so the whole image agrees, borders included. float64 agrees to
# rounding (measured <= 1e-15); float32 to 1e-6 absolute (measured <= 4.2e-7 on responses up to 1.0).
TOL = {torch.float64: 1e-12, torch.float32: 1e-6}


def _grey(name: str, size=(40, 48)) -> np.ndarray:
    image = getattr(data, name)()
    image = color.rgb2gray(image) if image.ndim == 3 else image / 255.0
    return transform.resize(image, size, anti_aliasing=True)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("name", ["astronaut", "camera"])
@pytest.mark.parametrize("black", [True, False])
def test_matches_skimage(name, black, dtype):
    image = _grey(name)
    np_image = image.astype(np.float32 if dtype == torch.float32 else np.float64)
    x = torch.from_numpy(np_image)
    for sigmas in [(1, 2, 3), (0.5, 1.5)]:
        want_sato = filters.sato(np_image, sigmas=sigmas, black_ridges=black)
        want_frangi = filters.frangi(np_image, sigmas=sigmas, black_ridges=black)
        assert want_sato.max() > 0.1 and want_frangi.max() > 0.1
        np.testing.assert_allclose(sato(x, sigmas, black).numpy(), want_sato, atol=TOL[dtype], rtol=0)
        np.testing.assert_allclose(frangi(x, sigmas, black_ridges=black).numpy(), want_frangi, atol=TOL[dtype],
                                   rtol=0)
    fixed = filters.frangi(np_image, sigmas=(1.5,), gamma=0.05, black_ridges=black)
    np.testing.assert_allclose(frangi(x, (1.5,), gamma=0.05, black_ridges=black).numpy(), fixed, atol=TOL[dtype])


def test_batched_images_are_filtered_independently():
    a, b = _grey("astronaut"), _grey("camera")
    batch = torch.from_numpy(np.stack([a, b]))
    out = frangi(batch, (1, 2))
    np.testing.assert_allclose(out[1].numpy(), filters.frangi(b, sigmas=(1, 2)), atol=1e-12)


def test_dark_line_is_a_black_ridge():
    image = torch.ones(1, 3, 32, 32, dtype=torch.float64)
    image[:, :, :, 15:17] = 0.3  # a dark vertical crease
    feats = HessianRidgeBank(sigmas=(1.0, 2.0))(image)
    assert feats.shape == (1, 4, 32, 32)
    sato_black, sato_white = feats[0, 0], feats[0, 1]
    assert sato_black[:, 15].mean() > 10 * sato_black[:, 5].mean() + 1e-3
    assert sato_black[:, 15].mean() > 10 * sato_white[:, 15].mean()


def test_gradcheck():
    """fast_mode checks the full Jacobian along random directions (the exact one took minutes here)."""
    g = torch.Generator().manual_seed(0)
    x = torch.rand(1, 7, 8, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: sato(t, (1.5,)), (x,), fast_mode=True)
    assert torch.autograd.gradcheck(lambda t: frangi(t, (1.5,), black_ridges=False), (x,), fast_mode=True)
    rgb = torch.rand(1, 3, 7, 8, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(HessianRidgeBank(sigmas=(1.2,), filters=("sato",)), (rgb,), fast_mode=True)


def test_default_backbone_is_the_filter_bank():
    bank = load_wrinkle_backbone(None)
    assert isinstance(bank, HessianRidgeBank) and isinstance(bank, WrinkleBackbone)


def test_learned_detector_from_torchscript_and_state_dict(tmp_path):
    torch.manual_seed(0)
    net = CreaseNet((4, 8)).eval()
    x = torch.rand(2, 3, 24, 32)
    script = tmp_path / "crease.ts"
    torch.jit.save(torch.jit.script(net), str(script))
    state = tmp_path / "crease.pt"
    save_crease_net(net, state)
    for path in (script, state):
        loaded = load_wrinkle_backbone(path)
        assert not any(p.requires_grad for p in loaded.parameters())
        torch.testing.assert_close(loaded(x), net(x))
        assert loaded(x).shape == (2, 8, 6, 8)


def test_bad_detector_files_are_named(tmp_path):
    with pytest.raises(WeightFileError, match="absent.pt"):
        load_wrinkle_backbone(tmp_path / "absent.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(WeightFileError, match="junk.pt"):
        load_wrinkle_backbone(junk)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(WeightFileError, match="foreign.pt.*crease_net"):
        load_wrinkle_backbone(foreign)
    flat = tmp_path / "flat.ts"
    torch.jit.save(torch.jit.script(torch.nn.Flatten()), str(flat))
    with pytest.raises(WeightFileError, match=r"flat.ts.*\(1,C,h,w\)"):
        load_wrinkle_backbone(flat)


@pytest.mark.parametrize("truncate, tol", [(None, 1e-6), (4.0, 5e-4)])
def test_bank_channels_are_the_skimage_filters(truncate, tol):
    """The bank's default truncate (4 sigmas, not skimage's 8 / 100) shortens the kernels: measured on
    this image <= 1.8e-4 off skimage's responses (peaks 0.3-0.9), borders included."""
    rgb = transform.resize(data.astronaut(), (40, 48), anti_aliasing=True)
    grey = color.rgb2gray(rgb).astype(np.float32)
    x = torch.from_numpy(rgb.transpose(2, 0, 1).copy())[None].float()
    out = HessianRidgeBank(sigmas=(1, 2), truncate=truncate)(x)[0].numpy()
    want = [filters.sato(grey, (1, 2), True), filters.sato(grey, (1, 2), False),
            filters.frangi(grey, (1, 2), black_ridges=True), filters.frangi(grey, (1, 2), black_ridges=False)]
    for got, ref in zip(out, want):
        np.testing.assert_allclose(got, ref, atol=tol, rtol=0)
