"""The Gaussians a splat renderer draws: one typed record of per-Gaussian tensors."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass(frozen=True, eq=False)
class Gaussians:
    """N Gaussians in world space, stored as 3DGS optimises them (pre-activation).

    Colour is either ``rgb`` (N,3), used as is, or ``sh`` (N,K,3) spherical-harmonics coefficients,
    K = (degree+1)^2 with degree 0..3, 3DGS layout (DC first), evaluated towards the camera + 0.5.
    """

    means: torch.Tensor
    """(N,3) world positions, metres."""
    log_scales: torch.Tensor
    """(N,3) natural log of the standard deviations along the Gaussian's axes, log metres."""
    quats: torch.Tensor
    """(N,4) rotations as quaternions (w, x, y, z); normalised before use (3DGS does the same)."""
    opacity_logits: torch.Tensor
    """(N,) logit of the opacity in (0,1)."""
    rgb: torch.Tensor | None = None
    """(N,3) colour, linear 0..1 (or None when ``sh`` is given)."""
    sh: torch.Tensor | None = None
    """(N,K,3) SH coefficients (or None when ``rgb`` is given)."""
    binding: torch.Tensor | None = None
    """(N,) int face index each Gaussian is bound to (GaussianAvatars), or None. Rendering ignores it:
    the positions given here must already be world positions."""

    def __post_init__(self) -> None:
        n = self.means.shape[0] if self.means.dim() == 2 else -1
        expected = {"means": (n, 3), "log_scales": (n, 3), "quats": (n, 4), "opacity_logits": (n,)}
        for name, shape in expected.items():
            value = getattr(self, name)
            if n < 0 or tuple(value.shape) != shape:
                raise ValueError(f"Gaussians: {name} must have shape {shape} (N = len(means)), "
                                 f"got {tuple(value.shape)}")
        if (self.rgb is None) == (self.sh is None):
            raise ValueError("Gaussians: give exactly one of rgb (N,3) or sh (N,K,3)")
        if self.rgb is not None and tuple(self.rgb.shape) != (n, 3):
            raise ValueError(f"Gaussians: rgb must have shape ({n}, 3), got {tuple(self.rgb.shape)}")
        if self.sh is not None:
            k = self.sh.shape[1] if self.sh.dim() == 3 else 0
            if self.sh.dim() != 3 or self.sh.shape[0] != n or self.sh.shape[2] != 3 or k not in (1, 4, 9, 16):
                raise ValueError(f"Gaussians: sh must have shape ({n}, K, 3) with K in 1, 4, 9, 16, "
                                 f"got {tuple(self.sh.shape)}")
        if self.binding is not None and tuple(self.binding.shape) != (n,):
            raise ValueError(f"Gaussians: binding must have shape ({n},), got {tuple(self.binding.shape)}")

    def __len__(self) -> int:
        return self.means.shape[0]

    @property
    def sh_degree(self) -> int | None:
        """SH degree (0..3), or None for plain RGB."""
        return None if self.sh is None else math.isqrt(self.sh.shape[1]) - 1

    def tensors(self) -> dict[str, torch.Tensor]:
        """The differentiable fields that are set, by name."""
        names = ("means", "log_scales", "quats", "opacity_logits", "rgb", "sh")
        return {name: getattr(self, name) for name in names if getattr(self, name) is not None}
