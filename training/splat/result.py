"""What a render returns, whichever backend made it."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True, eq=False)
class SplatRender:
    """One rendered view and the per-Gaussian screen quantities densification needs."""

    rgb: torch.Tensor
    """(H,W,3) colour, background blended by the final transmittance."""
    alpha: torch.Tensor
    """(H,W) accumulated opacity, 1 - final transmittance."""
    depth: torch.Tensor
    """(H,W) expected camera-space depth of the composited Gaussians, metres (0 where alpha is 0)."""
    radii: torch.Tensor
    """(N,2) int32 screen radii along x and y, pixels (0: culled)."""
    visible: torch.Tensor
    """(N,) bool: the Gaussian survived culling (3DGS's visibility_filter is radii > 0, the same)."""
    means2d: torch.Tensor
    """(N,2) projected means, OpenCV pixels."""
    backend: str
    """The backend that drew it ("torch", "cpu" or "gsplat")."""
    means2d_source: torch.Tensor | None = None
    """The tensor the screen-space gradient lands on (None: `means2d` itself; gsplat: its (1,N,2))."""

    def means2d_grad(self) -> torch.Tensor | None:
        """(N,2) d loss / d means2d after loss.backward(), pixels: the screen-space mean gradient 3DGS
        densification accumulates (None when the inputs did not require grad)."""
        source = self.means2d if self.means2d_source is None else self.means2d_source
        return None if source.grad is None else source.grad.reshape(-1, 2)
