"""The `lpips` package's LPIPS (a test dependency, never used by the pipeline), built without a download and
holding the convolutions of our port (the linear layers are checked equal to the package's own elsewhere)."""

from __future__ import annotations

from types import SimpleNamespace

import lpips as lpips_ref
import pytest
from torch import nn


def _tv_features_only(monkeypatch: pytest.MonkeyPatch) -> None:
    """torchvision's constructors without their classifiers, whose random init of ~120M weights takes
    seconds; lpips reads only `.features`."""
    from torchvision.models import vgg
    from torchvision.models.alexnet import AlexNet

    def vgg16(**_):
        return SimpleNamespace(features=vgg.make_layers(vgg.cfgs["D"]))

    def alex(**_):
        return SimpleNamespace(features=AlexNet().features)

    monkeypatch.setattr(lpips_ref.pretrained_networks.tv, "vgg16", vgg16)
    monkeypatch.setattr(lpips_ref.pretrained_networks.tv, "alexnet", alex)


def reference_lpips(ours, net: str, monkeypatch: pytest.MonkeyPatch) -> nn.Module:
    """The lpips package's network for ``net`` ("vgg" / "alex") with the weights of ``ours`` (our LPIPS)."""
    import torch

    _tv_features_only(monkeypatch)
    ref = lpips_ref.LPIPS(pretrained=False, net=net, pnet_rand=True, use_dropout=False, verbose=False)
    ref_convs = [m for m in ref.net.modules() if isinstance(m, nn.Conv2d)]
    our_convs = [m for m in ours.net.features if isinstance(m, nn.Conv2d)]
    assert len(ref_convs) == len(our_convs)
    with torch.no_grad():
        for r, o in zip(ref_convs, our_convs):
            r.weight.copy_(o.weight)
            r.bias.copy_(o.bias)
        for r, o in zip(ref.lins, ours.lins):
            r.model[-1].weight.copy_(o.weight)
    return ref.eval()
