"""The perceptual losses of Eq. 3-7: values on hand-made cases, gradients, patch sampling."""

from __future__ import annotations

import pytest
import torch

from training.perceptual.losses import (
    content_loss,
    global_loss,
    gram,
    patch_loss,
    sample_patches,
    style_loss,
    wrinkle_loss,
)
from training.perceptual.wrinkle import HessianRidgeBank


def _feats(seed: int, dtype=torch.float64, grad=False):
    g = torch.Generator().manual_seed(seed)
    return [torch.rand(2, c, s, s + 1, generator=g, dtype=dtype).requires_grad_(grad) for c, s in ((3, 4), (5, 2))]


def test_content_and_style_values():
    a = [torch.zeros(1, 2, 2, 2), torch.zeros(1, 1, 1, 1)]
    b = [torch.full((1, 2, 2, 2), 0.5), torch.full((1, 1, 1, 1), 2.0)]
    assert content_loss(a, b).item() == pytest.approx(0.5 + 2.0)
    f = torch.tensor([[[[1.0, 2.0]], [[3.0, 4.0]]]])  # (1,2,1,2)
    torch.testing.assert_close(gram(f), torch.tensor([[[5.0, 11.0], [11.0, 25.0]]]) / 4)
    assert style_loss([f], [f]).item() == 0
    assert style_loss([f], [2 * f]).item() == pytest.approx(((gram(2 * f) - gram(f)).abs().mean()).item())


def test_gradcheck():
    a, b = _feats(0, grad=True), _feats(1)
    assert torch.autograd.gradcheck(lambda x, y: content_loss([x, y], b), tuple(a))
    assert torch.autograd.gradcheck(lambda x, y: style_loss([x, y], b), tuple(a))
    assert torch.autograd.gradcheck(gram, (a[0],))


def test_mismatched_layers_are_refused():
    a, b = _feats(0), _feats(1)
    with pytest.raises(ValueError, match="equally long"):
        content_loss(a, b[:1])
    with pytest.raises(ValueError, match="layer 1"):
        style_loss(a, [b[0], b[1][:, :2]])


def test_global_loss_is_content_plus_style():
    net = torch.nn.Conv2d(3, 4, 3)
    x, y = torch.rand(1, 3, 8, 8), torch.rand(1, 3, 8, 8)
    fx, fy = [net(x)], [net(y)]
    torch.testing.assert_close(global_loss(lambda t: [net(t)], x, y), content_loss(fx, fy) + style_loss(fx, fy))


def test_patches_come_from_the_mask_and_fit():
    mask = torch.zeros(40, 50)
    mask[30:34, 2:6] = 1  # a small face near the bottom-left corner
    corners = sample_patches(mask, 200, 16, torch.Generator().manual_seed(0))
    assert corners.shape == (200, 2)
    assert (corners[:, 0] >= 0).all() and (corners[:, 0] <= 24).all() and (corners[:, 1] <= 34).all()
    centres = corners + 8
    inside = (centres[:, 0] >= 30) & (centres[:, 0] < 34) & (centres[:, 1] >= 2) & (centres[:, 1] < 6)
    shifted = corners[:, 0] == 24  # rows near the bottom border are pushed inward
    assert (inside | shifted | (corners[:, 1] == 0)).all()
    again = sample_patches(mask, 200, 16, torch.Generator().manual_seed(0))
    assert torch.equal(corners, again)
    with pytest.raises(ValueError, match="do not fit"):
        sample_patches(mask, 1, 41, torch.Generator())


def test_patch_loss_sees_only_the_masked_area():
    g = torch.Generator().manual_seed(0)
    pred = torch.rand(1, 3, 48, 64, generator=g)
    target = pred.clone()
    target[:, :, :, 40:] = torch.rand(1, 3, 48, 24, generator=g)  # differs only on the right
    net = torch.nn.Conv2d(3, 2, 1)
    left = torch.zeros(1, 48, 64)
    left[:, :, :8] = 1
    right = torch.zeros(1, 48, 64)
    right[:, :, 56:] = 1
    feats = lambda t: [net(t)]  # noqa: E731
    assert patch_loss(pred, target, left, 4, 16, torch.Generator().manual_seed(1), feats).item() == 0
    assert patch_loss(pred, target, right, 4, 16, torch.Generator().manual_seed(1), feats).item() > 0.01


def test_patch_loss_with_vgg_has_gradients():
    g = torch.Generator().manual_seed(0)
    target = torch.rand(1, 3, 40, 40, generator=g)
    pred = (target + 0.1).clamp(0, 1).requires_grad_(True)
    loss = patch_loss(pred, target, torch.ones(1, 1, 40, 40), 2, 32, torch.Generator().manual_seed(0))
    loss.backward()
    assert loss.item() > 0 and pred.grad.abs().sum() > 0


def test_wrinkle_loss_sees_a_crease():
    smooth = torch.full((1, 3, 24, 24), 0.7)
    creased = smooth.clone()
    creased[:, :, 11:13, 4:20] = 0.4
    bank = HessianRidgeBank(sigmas=(1.0, 2.0))
    assert wrinkle_loss(smooth, smooth.clone(), bank).item() == 0
    x = smooth.clone().requires_grad_(True)
    loss = wrinkle_loss(x, creased, bank)
    loss.backward()
    assert loss.item() > 1e-3 and x.grad[0, :, 11:13, 4:20].abs().sum() > 0
