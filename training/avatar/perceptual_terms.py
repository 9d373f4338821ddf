"""The paper's perceptual terms of Eq. 8 for one rendered view, with training/perceptual's frozen networks.

Global (Eq. 3-5): content + Gram style of the face network on the image shrunk by `global_downscale`;
patch (Eq. 6): VGG16 content on `patches` random face patches (centres drawn from the matte); wrinkle
(Eq. 7): the wrinkle backbone's features (the Hessian ridge bank unless a learned detector is configured).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F

from training.config import LossConfig

log = logging.getLogger(__name__)
MIN_PATCH = 16
MIN_GLOBAL = 32


def _frozen(net: torch.nn.Module) -> torch.nn.Module:
    net.eval()
    for p in net.parameters():
        p.requires_grad_(False)
    return net


@dataclass(eq=False)
class PerceptualTerms:
    config: LossConfig
    global_net: torch.nn.Module
    global_name: str
    patch_net: torch.nn.Module
    wrinkle_net: torch.nn.Module

    @classmethod
    def build(cls, config: LossConfig) -> PerceptualTerms:
        from training.perceptual.backbones import global_backbone
        from training.perceptual.losses import default_patch_features
        from training.perceptual.wrinkle import load_wrinkle_backbone

        try:
            net, name = global_backbone(config.global_backbone)
        except (ImportError, FileNotFoundError, ValueError) as error:
            net, name = global_backbone("vgg")
            name = f"{name} (stand-in: {config.global_backbone} unavailable: {error})"
            log.warning("global perceptual loss: %s", name)
        detector = Path(config.wrinkle_detector) if config.wrinkle_detector else None
        return cls(config=config, global_net=_frozen(net), global_name=name,
                   patch_net=_frozen(default_patch_features()), wrinkle_net=_frozen(load_wrinkle_backbone(detector)))

    def __call__(self, rendered: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
                 generator: torch.Generator) -> dict[str, torch.Tensor]:
        """Weighted terms for (H,W,3) images in 0..1 and their (H,W) matte; a term weighted 0 is not computed
        (the ablation rows switch a term off by its lambda)."""
        from training.perceptual.losses import global_loss, patch_loss, wrinkle_loss

        c = self.config
        pred, gt = rendered.clamp(0, 1).permute(2, 0, 1)[None], target.permute(2, 0, 1)[None]
        terms = {}
        if c.lambda_global > 0:
            # VGG16's relu5_3 is at stride 16: the shrunk image keeps at least MIN_GLOBAL pixels a side
            size = tuple(min(n, max(MIN_GLOBAL, n // c.global_downscale)) for n in pred.shape[2:])
            small = [F.interpolate(x, size=size, mode="area") for x in (pred, gt)]
            terms["global"] = c.lambda_global * global_loss(self.global_net, *small)
        if c.lambda_patch > 0:
            edge = min(max(MIN_PATCH, round(c.patch_fraction * pred.shape[3])), pred.shape[2], pred.shape[3])
            terms["patch"] = c.lambda_patch * patch_loss(pred, gt, mask[None], c.patches, edge, generator,
                                                         features=self.patch_net)
        if c.lambda_wrinkle > 0:
            terms["wrinkle"] = c.lambda_wrinkle * wrinkle_loss(pred, gt, self.wrinkle_net)
        return terms
