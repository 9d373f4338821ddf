"""Adaptive density control for bound Gaussians: clone / split by accumulated screen-space gradient,
then pruning, volume-based (paper Eq. 1) or by opacity (GaussianAvatars).

Gradients are accumulated as 3DGS does: the norm of d loss / d mean2d in NDC units (the pixel gradient
times half the image size) of each visible Gaussian, averaged over the views it was visible in. A
Gaussian above the threshold is cloned when its largest world scale is small (<= percent_dense x scene
extent), else split into two children sampled from it (in its face's frame), scales / 1.6. Children keep
their parent's face. Pruning never takes a face's last Gaussian. The Adam moments follow every edit
(copied for kept Gaussians, zero for new ones), as 3DGS edits its optimiser.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from training.avatar.model import AvatarModel
from training.config import DensifyConfig
from training.splat.reference import quat_to_rotmat
from training.splat.result import SplatRender

SPLIT_CHILDREN = 2


@dataclass
class DensifyStats:
    """Per-Gaussian gradient sums and visibility counts since the last densification."""

    grad_sum: torch.Tensor
    count: torch.Tensor

    @classmethod
    def zeros(cls, n: int) -> DensifyStats:
        return cls(grad_sum=torch.zeros(n), count=torch.zeros(n))

    def add(self, render: SplatRender, width: int, height: int) -> None:
        grad = render.means2d_grad()
        if grad is None:
            return
        ndc = grad.detach().float() * torch.tensor([width / 2.0, height / 2.0])
        seen = render.visible
        self.grad_sum[seen] += ndc[seen].norm(dim=-1)
        self.count[seen] += 1

    def state(self) -> dict[str, torch.Tensor]:
        return {"grad_sum": self.grad_sum.clone(), "count": self.count.clone()}


def _edit(model: AvatarModel, optimizer: torch.optim.Optimizer, index: torch.Tensor,
          extra: dict[str, torch.Tensor] | None, extra_binding: torch.Tensor | None) -> None:
    """Keep the Gaussians ``index`` (in that order), append ``extra``, and carry the Adam state along."""
    old = model.per_gaussian()
    new = {name: torch.cat([value.detach()[index]] + ([extra[name]] if extra else [])) for name, value in old.items()}
    binding = torch.cat([model.binding[index]] + ([extra_binding] if extra_binding is not None else []))
    n_extra = 0 if extra is None else len(extra_binding)
    states = {}
    for name, param in old.items():
        state = optimizer.state.pop(param, None)
        if state:
            states[name] = {k: (torch.cat([v[index], v.new_zeros((n_extra,) + v.shape[1:])]) if torch.is_tensor(v)
                                and v.dim() > 0 and v.shape[0] == len(param) else v) for k, v in state.items()}
    model.replace_gaussians(new, binding)
    for group in optimizer.param_groups:
        name = group.get("name")
        if name in new:
            param = getattr(model, name)
            group["params"] = [param]
            if name in states:
                optimizer.state[param] = states[name]


def densify(model: AvatarModel, optimizer: torch.optim.Optimizer, stats: DensifyStats, face_scale: torch.Tensor,
            extent: float, config: DensifyConfig, generator: torch.Generator) -> tuple[int, int]:
    """Clone and split where the mean gradient is high; returns (cloned, split). ``face_scale`` (F,): the
    faces' sizes k on a recent frame, to judge world scales."""
    grads = stats.grad_sum / stats.count.clamp(min=1)
    high = grads >= config.grad_threshold
    world_max = torch.exp(model.log_scales.detach()).max(dim=1).values * face_scale[model.binding]
    small = world_max <= config.percent_dense * extent
    clone, split = high & small, high & ~small
    params = {name: value.detach() for name, value in model.per_gaussian().items()}
    extra = {name: [value[clone]] for name, value in params.items()}
    binding = [model.binding[clone]]
    if split.any():
        scales = torch.exp(params["log_scales"][split]).repeat(SPLIT_CHILDREN, 1)
        rot = quat_to_rotmat(params["quats"][split]).repeat(SPLIT_CHILDREN, 1, 1)
        sample = torch.randn(scales.shape, generator=generator) * scales
        for name, value in params.items():
            extra[name].append(value[split].repeat(SPLIT_CHILDREN, *([1] * (value.dim() - 1))))
        extra["means"][-1] = extra["means"][-1] + (rot @ sample[..., None]).squeeze(-1)
        extra["log_scales"][-1] = torch.log(scales / (0.8 * SPLIT_CHILDREN))
        binding.append(model.binding[split].repeat(SPLIT_CHILDREN))
    keep = torch.nonzero(~split).squeeze(1)
    _edit(model, optimizer, keep, {k: torch.cat(v) for k, v in extra.items()}, torch.cat(binding))
    return int(clone.sum()), int(split.sum())


def keep_mask(model: AvatarModel, face_scale: torch.Tensor, config: DensifyConfig) -> torch.Tensor:
    """(N,) bool: the Gaussians that survive pruning (module docstring)."""
    opacity = torch.sigmoid(model.opacity_logits.detach())
    if config.volume_pruning:
        volume = torch.exp(model.log_scales.detach().sum(dim=1)) * face_scale[model.binding] ** 3
        score = opacity * volume
        keep = torch.zeros(len(model), dtype=torch.bool)
        keep[torch.topk(score, min(config.max_gaussians, len(model)), sorted=False).indices] = True
    else:
        score = opacity
        keep = opacity >= config.min_opacity
    n_faces = len(model.faces)
    binding = model.binding
    best = torch.full((n_faces,), -torch.inf).scatter_reduce(0, binding, score, "amax")
    index = torch.arange(len(model))
    first = torch.full((n_faces,), len(model)).scatter_reduce(
        0, binding, torch.where(score == best[binding], index, len(model)), "amin")
    orphaned = torch.ones(n_faces, dtype=torch.bool)
    orphaned[binding[keep]] = False
    rescue = first[orphaned & (first < len(model))]
    keep[rescue] = True
    return keep


def prune(model: AvatarModel, optimizer: torch.optim.Optimizer, face_scale: torch.Tensor,
          config: DensifyConfig) -> int:
    """Apply `keep_mask`; returns the number pruned."""
    keep = keep_mask(model, face_scale, config)
    if keep.all():
        return 0
    _edit(model, optimizer, torch.nonzero(keep).squeeze(1), None, None)
    return int((~keep).sum())

