"""The avatar's losses: photometric (L1 + D-SSIM), GaussianAvatars' position / scaling regularisers, PSNR.

SSIM is 3DGS's: an 11x11 Gaussian window (sigma 1.5), C1 = 0.01^2, C2 = 0.03^2, zero padding, mean over
pixels and channels. The perceptual terms (Eq. 3-7) come from training/perceptual when it is merged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from training.config import LossConfig

WINDOW, SIGMA = 11, 1.5


def _kernel(dtype: torch.dtype) -> torch.Tensor:
    x = torch.arange(WINDOW, dtype=dtype) - WINDOW // 2
    g = torch.exp(-x * x / (2 * SIGMA * SIGMA))
    return g / g.sum()


def _blur(maps: torch.Tensor) -> torch.Tensor:
    """The Gaussian window over (1,C,H,W) maps, as two 1-D passes (the window is separable: same result,
    several times faster than the 11x11 convolution on CPU)."""
    c = maps.shape[1]
    g = _kernel(maps.dtype)
    rows = F.conv2d(maps, g.view(1, 1, WINDOW, 1).repeat(c, 1, 1, 1), padding=(WINDOW // 2, 0), groups=c)
    return F.conv2d(rows, g.view(1, 1, 1, WINDOW).repeat(c, 1, 1, 1), padding=(0, WINDOW // 2), groups=c)


def ssim(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Mean SSIM of two (H,W,3) images in 0..1."""
    x, y = a.permute(2, 0, 1)[None], b.permute(2, 0, 1)[None]
    # contiguous: the permuted images are channels-last, where grouped convolution is slow on CPU
    mx, my, xx, yy, xy = _blur(torch.cat([x, y, x * x, y * y, x * y], 1).contiguous()).split(3, dim=1)
    sxx, syy, sxy = xx - mx * mx, yy - my * my, xy - mx * my
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    value = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return value.mean()


def psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    """PSNR in dB of two images in 0..1 (inf when equal)."""
    mse = float(((a - b) ** 2).mean())
    return math.inf if mse == 0 else -10.0 * math.log10(mse)


@dataclass(frozen=True)
class LossTerms:
    total: torch.Tensor
    l1: float
    dssim: float
    position: float
    scaling: float


def avatar_loss(rendered: torch.Tensor, target: torch.Tensor, local_means: torch.Tensor,
                local_log_scales: torch.Tensor, config: LossConfig) -> LossTerms:
    """Eq. 8 without the perceptual terms: (1-w) L1 + w D-SSIM + lambda_pos L_pos + lambda_s L_s."""
    l1 = (rendered - target).abs().mean()
    dssim = 1.0 - ssim(rendered, target)
    position = F.relu(local_means.norm(dim=-1) - config.threshold_position).mean()
    scaling = F.relu(torch.exp(local_log_scales) - config.threshold_scaling).mean()
    total = ((1 - config.ssim_weight) * l1 + config.ssim_weight * dssim + config.lambda_position * position
             + config.lambda_scaling * scaling)
    return LossTerms(total=total, l1=float(l1.detach()), dssim=float(dssim.detach()),
                     position=float(position.detach()), scaling=float(scaling.detach()))
