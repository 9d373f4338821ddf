"""The empty-rig background and the per-pixel evidence that a frame pixel is not background.

Everything happens in linear light, where the rig composites the subject over the plate
(I = alpha F + (1 - alpha) B) and where a soft shadow only darkens the plate (I = a B, a < 1).
A pixel's difference from the plate is measured in units of the frame's noise, estimated
robustly from the frame itself (most of it is background: JPEG and sensor noise together).
A pixel the plate explains once darkened, within the noise, is shadow and scores low.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

MAD_TO_SIGMA = 1.4826
CLIP = 3.0
CLIPPED_STD = 0.9866
"""Standard deviation of a unit normal truncated at +-CLIP."""


class MatteInputError(ValueError):
    """Plates or frames are not what the matting expects."""


def srgb8_to_linear(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 sRGB -> (H, W, 3) float32 linear light."""
    lut = np.arange(256, dtype=np.float64) / 255.0
    lut = np.where(lut <= 0.04045, lut / 12.92, ((lut + 0.055) / 1.055) ** 2.4).astype(np.float32)
    return lut[image]


@dataclass(frozen=True, eq=False)
class BackgroundModel:
    plate: np.ndarray
    """(H, W, 3) float32 linear mean of the background plates."""

    @classmethod
    def from_plates(cls, plates: Sequence[np.ndarray], where: str) -> BackgroundModel:
        """From (H, W, 3) uint8 sRGB plates of one camera (their mean lowers the plate's noise)."""
        if not plates:
            raise MatteInputError(f"{where}: no background plates")
        shapes = {p.shape for p in plates}
        if len(shapes) != 1 or plates[0].ndim != 3 or plates[0].shape[2] != 3:
            raise MatteInputError(f"{where}: background plates must all be (H, W, 3); got {sorted(shapes)}")
        return cls(np.mean([srgb8_to_linear(p) for p in plates], axis=0).astype(np.float32))


def noise_sigma(frame: np.ndarray, plate: np.ndarray, floor: float, iterations: int = 5) -> np.ndarray:
    """(3,) per-channel noise of frame - plate, at least `floor`.

    Starts from the median absolute residual and re-estimates on the residuals within 3 sigma
    (corrected for the truncation), which converges on the background's noise however much of
    the frame the subject covers, as long as it is under half. Each channel's residuals are sorted
    once, so every re-estimate is a search in them and a lookup in their running sum of squares.
    """
    residual = np.abs((frame - plate).reshape(-1, 3))
    sigma = np.empty(3, dtype=np.float32)
    for c in range(3):
        ordered = np.sort(residual[:, c])
        squares = np.cumsum(ordered.astype(np.float64) ** 2)
        n = ordered.size
        s = max(MAD_TO_SIGMA * 0.5 * (float(ordered[(n - 1) // 2]) + float(ordered[n // 2])), floor)
        for _ in range(iterations):
            inside = int(np.searchsorted(ordered, CLIP * s, side="left"))
            s = max(float(np.sqrt(squares[inside - 1] / inside)) / CLIPPED_STD if inside else 0.0, floor)
        sigma[c] = s
    return sigma


def foreground_score(frame: np.ndarray, plate: np.ndarray, sigma: np.ndarray, shadow_min: float,
                     shadow_chroma_sigma: float) -> np.ndarray:
    """Evidence that pixels are foreground, in noise standard deviations.

    frame, plate: (H, W, 3) float32 linear; sigma: (3,). Returns (H, W) float32: the colour
    difference from the plate, or 0 where a darkened plate (ratio in [shadow_min, 1]) explains
    the pixel within `shadow_chroma_sigma`.
    """
    diff = np.sqrt((((frame - plate) / sigma) ** 2).sum(axis=-1))
    ratio = (frame * plate).sum(-1) / np.maximum((plate * plate).sum(-1), 1e-8)
    chroma = np.sqrt((((frame - ratio[..., None] * plate) / sigma) ** 2).sum(axis=-1))
    shadow = (ratio >= shadow_min) & (ratio <= 1.0) & (chroma < shadow_chroma_sigma)
    return np.where(shadow, 0.0, diff).astype(np.float32)
