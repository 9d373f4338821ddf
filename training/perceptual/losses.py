"""The paper's perceptual losses (Eq. 3-7) as pure functions of images, masks and frozen networks.

Every ||.||_1 is the mean absolute difference over a layer's elements (batch included), so a loss weight
does not depend on the resolution or the number of channels; layers are summed as in the equations.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import torch

from training.perceptual.vgg import VGG16Features, check_images

Features = Sequence[torch.Tensor]


def _pairs(feats_a: Features, feats_b: Features, who: str) -> list[tuple[torch.Tensor, torch.Tensor]]:
    if len(feats_a) != len(feats_b) or not feats_a:
        raise ValueError(f"{who}: expected two equally long, non-empty lists of feature maps, "
                         f"got {len(feats_a)} and {len(feats_b)}")
    for k, (a, b) in enumerate(zip(feats_a, feats_b)):
        if a.shape != b.shape:
            raise ValueError(f"{who}: layer {k} shapes differ: {tuple(a.shape)} vs {tuple(b.shape)}")
    return list(zip(feats_a, feats_b))


def content_loss(feats_a: Features, feats_b: Features) -> torch.Tensor:
    """Eq. 3: sum over layers k of ||phi_k(a) - phi_k(b)||_1."""
    return sum((a - b).abs().mean() for a, b in _pairs(feats_a, feats_b, "content_loss"))


def gram(feat: torch.Tensor) -> torch.Tensor:
    """(B,C,H,W) -> (B,C,C) Gram matrix F F^T / (C H W) (Johnson et al. 2016)."""
    if feat.ndim != 4:
        raise ValueError(f"gram: expected a (B,C,H,W) feature map, got {tuple(feat.shape)}")
    b, c, h, w = feat.shape
    flat = feat.reshape(b, c, h * w)
    return flat @ flat.transpose(1, 2) / (c * h * w)


def style_loss(feats_a: Features, feats_b: Features) -> torch.Tensor:
    """Eq. 4: sum over layers k of ||G_k(a) - G_k(b)||_1."""
    return sum((gram(a) - gram(b)).abs().mean() for a, b in _pairs(feats_a, feats_b, "style_loss"))


def global_loss(net: Callable[[torch.Tensor], Features], pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Eq. 5: content + style loss of a backbone's feature maps (`feature_maps` of the face network)."""
    feats_pred, feats_target = net(pred), net(target)
    return content_loss(feats_pred, feats_target) + style_loss(feats_pred, feats_target)


def sample_patches(mask: torch.Tensor, n_patches: int, size: int, generator: torch.Generator) -> torch.Tensor:
    """(n,2) top-left (row, col) corners of size x size patches inside a (H,W) image, centred on pixels
    drawn uniformly from the mask (> 0.5: the face by its alpha matte), shifted inward at the borders.
    An empty mask draws from the whole image."""
    if mask.ndim != 2:
        raise ValueError(f"sample_patches: expected a (H,W) mask, got {tuple(mask.shape)}")
    h, w = mask.shape
    if size > h or size > w or size < 1 or n_patches < 1:
        raise ValueError(f"sample_patches: {n_patches} patches of {size}x{size} do not fit a {h}x{w} image")
    pixels = torch.nonzero(mask > 0.5)
    if len(pixels) == 0:
        pixels = torch.nonzero(torch.ones_like(mask, dtype=torch.bool))
    pick = torch.randint(len(pixels), (n_patches,), generator=generator, device=generator.device)
    centres = pixels[pick.to(pixels.device)]
    limit = torch.tensor([h - size, w - size], device=centres.device)
    return (centres - size // 2).clamp(min=torch.zeros_like(limit), max=limit)


def _crop(images: torch.Tensor, corners: torch.Tensor, size: int) -> torch.Tensor:
    return torch.stack([images[:, r : r + size, c : c + size] for r, c in corners.tolist()])


@functools.lru_cache(maxsize=1)
def default_patch_features() -> VGG16Features:
    """The paper's patch backbone: ImageNet VGG16 (loaded once per process)."""
    return VGG16Features()


def patch_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, n_patches: int, size: int,
               generator: torch.Generator, features: Callable[[torch.Tensor], Features] | None = None
               ) -> torch.Tensor:
    """Eq. 6: mean over J = B x n_patches random face patches of the content loss of their features
    (VGG16 relu1_2 .. relu5_3 unless `features` is given). pred / target (B,3,H,W) in [0,1]; mask (B,H,W)
    or (B,1,H,W). The same patches are cut from pred and target."""
    check_images(pred, "patch_loss")
    if pred.shape != target.shape:
        raise ValueError(f"patch_loss: pred {tuple(pred.shape)} and target {tuple(target.shape)} differ")
    masks = mask[:, 0] if mask.ndim == 4 else mask
    if masks.shape != (pred.shape[0], *pred.shape[2:]):
        raise ValueError(f"patch_loss: mask {tuple(mask.shape)} does not fit images {tuple(pred.shape)}")
    net = features if features is not None else default_patch_features()
    crops_pred, crops_target = [], []
    for b in range(pred.shape[0]):
        corners = sample_patches(masks[b], n_patches, size, generator)
        crops_pred.append(_crop(pred[b], corners, size))
        crops_target.append(_crop(target[b], corners, size))
    return content_loss(net(torch.cat(crops_pred)), net(torch.cat(crops_target)))


def wrinkle_loss(pred: torch.Tensor, target: torch.Tensor, backbone: Callable[[torch.Tensor], torch.Tensor]
                 ) -> torch.Tensor:
    """Eq. 7: ||Psi(pred) - Psi(target)||_1 of the wrinkle backbone's (B,C,h,w) features (a list of maps
    from a multi-layer detector is summed over layers, as Eq. 7's k)."""
    check_images(pred, "wrinkle_loss")
    fp, ft = backbone(pred), backbone(target)
    if isinstance(fp, torch.Tensor):
        fp, ft = [fp], [ft]
    return content_loss(fp, ft)
