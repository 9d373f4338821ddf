"""The matte stage's config (`gsdata matte` flags and the [matte] config section)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from gsdata.config import runtime_field


@dataclass(frozen=True)
class MatteConfig:
    """How alpha mattes are pulled from the frames and the empty-rig background plates."""

    backend: Literal["background-difference", "robust-video-matting", "background-matting-v2"] = \
        "background-difference"
    """The difference model with pymatting refinement, or a learned model (needs `weights`)."""
    weights: Path | None = None
    """TorchScript weights of the learned backend (RobustVideoMatting or BackgroundMattingV2 exports).
    A TorchScript file is a program: torch.jit.load runs the code it holds with this process's
    rights, and gsdata cannot sandbox it, so give only files you trust (the projects' own releases)."""
    device: str = "cpu"
    """Torch device of the learned backend."""
    high_sigma: float = 8.0
    """Colour difference (in noise standard deviations) that makes a pixel certainly foreground."""
    low_sigma: float = 4.0
    """Colour difference a pixel needs to join the foreground next to certain foreground."""
    noise_floor: float = 0.004
    """Smallest noise standard deviation (linear RGB) the difference is measured in."""
    shadow_min: float = 0.45
    """A pixel as dark as this fraction of the plate, with the plate's colour, is shadow, not foreground."""
    shadow_chroma_sigma: float = 6.0
    """Colour change (noise standard deviations) beyond the darkening that a shadow pixel may show."""
    min_area_fraction: float = 0.002
    """Foreground blobs smaller than this fraction of the image are noise."""
    band_px: int = 3
    """Half-width of the trimap's unknown band, in pixels at 640 px image width (scaled with the width)."""
    temporal_blend: float = 0.5
    """Weight of the previous frame's alpha at boundary pixels whose colour did not change."""
    threads: int = runtime_field(0)
    """OpenCV and numba threads per item; 0 = the item's share of the cores."""
