"""Image metrics of a trained avatar on a set of views (no ground truth beyond the captured frames)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from training.avatar.dataset import AvatarView
from training.avatar.losses import psnr, ssim
from training.avatar.model import AvatarModel
from training.avatar.train import Frames


@dataclass(frozen=True)
class ViewScore:
    view: AvatarView
    psnr: float
    ssim: float


@dataclass(frozen=True)
class Scores:
    views: tuple[ViewScore, ...]

    @property
    def psnr(self) -> float:
        """Mean PSNR over the views, dB (NaN without views)."""
        return float(np.mean([v.psnr for v in self.views])) if self.views else float("nan")

    @property
    def ssim(self) -> float:
        return float(np.mean([v.ssim for v in self.views])) if self.views else float("nan")


def render_view(model: AvatarModel, frames: Frames, view: AvatarView, backend: str, settings) -> torch.Tensor:
    """(H,W,3) render of ``view`` in 0..1."""
    with torch.no_grad():
        out, _ = frames.draw(model, view, backend, settings)
    return out.rgb.clamp(0, 1)


def score_views(model: AvatarModel, frames: Frames, views: tuple[AvatarView, ...], backend: str,
                settings) -> Scores:
    scores = []
    for view in views:
        rendered = render_view(model, frames, view, backend, settings)
        target, _ = frames.image(view)
        scores.append(ViewScore(view=view, psnr=psnr(rendered, target), ssim=float(ssim(rendered, target))))
    return Scores(views=tuple(scores))
