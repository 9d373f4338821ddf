"""The knobs of the splatting maths, shared by every backend."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SplatSettings:
    """How Gaussians are projected and composited (3DGS / gsplat defaults)."""

    near_plane: float = 0.01
    """Gaussians whose camera-space depth is below this are culled, metres (> 0); gsplat's default."""
    far_plane: float = 1e10
    """Gaussians whose camera-space depth is above this are culled, metres (> near_plane)."""
    eps2d: float = 0.3
    """Low-pass dilation added to the 2D covariance's diagonal, pixels squared (>= 0; 3DGS: 0.3)."""
    antialiased: bool = False
    """gsplat's "antialiased" mode: scale opacity by sqrt(det(cov2d) / det(cov2d + eps2d I))."""
    alpha_min: float = 1.0 / 255.0
    """A Gaussian is skipped at a pixel where its alpha is below this (0..1)."""
    alpha_max: float = 0.99
    """Alpha is clamped to this (0..1; 3DGS 0.99, gsplat 0.999)."""
    transmittance_min: float = 1e-4
    """A pixel stops compositing before the Gaussian that would take its transmittance to or below this."""
    extent_sigma: float = 3.33
    """Largest screen radius reported, in standard deviations along each image axis (gsplat 3.33)."""
    tile_size: int = 16
    """Tile edge of the tiled backends, pixels (8 or 16 typical); does not change the image."""

    def __post_init__(self) -> None:
        if not 0.0 < self.near_plane < self.far_plane:
            raise ValueError(f"SplatSettings: need 0 < near_plane < far_plane, got {self.near_plane}, {self.far_plane}")
        if not (0.0 < self.alpha_min < self.alpha_max < 1.0):
            raise ValueError(f"SplatSettings: need 0 < alpha_min < alpha_max < 1, "
                             f"got {self.alpha_min}, {self.alpha_max}")
        if not 0.0 <= self.transmittance_min < 1.0 or self.eps2d < 0.0 or self.extent_sigma <= 0.0:
            raise ValueError("SplatSettings: transmittance_min must be in [0, 1), eps2d >= 0, extent_sigma > 0")
        if self.tile_size < 1:
            raise ValueError(f"SplatSettings: tile_size must be >= 1, got {self.tile_size}")
