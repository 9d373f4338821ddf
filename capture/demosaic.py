"""Bayer raw -> linear RGB (OpenCV's edge-aware demosaic)."""

from __future__ import annotations

import cv2
import numpy as np

from gsdata.media.srgb import linear_to_srgb

# OpenCV names Bayer codes after the 2x2 block starting at pixel (1, 1), not (0, 0): data whose
# top-left photosite is red (RGGB) is COLOR_BayerBG in OpenCV's terms.
_CODES = {
    "RGGB": cv2.COLOR_BayerBG2RGB_EA,
    "BGGR": cv2.COLOR_BayerRG2RGB_EA,
    "GRBG": cv2.COLOR_BayerGB2RGB_EA,
    "GBRG": cv2.COLOR_BayerGR2RGB_EA,
}


def demosaic(bayer: np.ndarray, pattern: str, black_level: int, white_level: int) -> np.ndarray:
    """(H, W) uint16 photosites -> (H, W, 3) float32 linear RGB in [0, 1]."""
    if pattern not in _CODES:
        raise ValueError(f"unknown Bayer pattern {pattern!r}; expected one of {', '.join(_CODES)}")
    rgb = cv2.cvtColor(np.ascontiguousarray(bayer, dtype=np.uint16), _CODES[pattern])
    scale = 1.0 / float(white_level - black_level)
    return np.clip((rgb.astype(np.float32) - black_level) * scale, 0.0, 1.0)


# 8-bit sRGB codes for linear values quantised to 1/65535: a lookup instead of a power per pixel.
# The encoding's slope is at most 12.92 * 255 / 65535 = 0.05 codes per step, so rounding matches
# the exact formula except where a value sits within 0.05 of a code boundary.
_LUT_SIZE = 65536
_SRGB8_LUT = np.round(linear_to_srgb(np.arange(_LUT_SIZE) / (_LUT_SIZE - 1)) * 255.0).astype(np.uint8)


def linear_to_srgb8(linear: np.ndarray) -> np.ndarray:
    """Linear RGB in [0, 1] -> 8-bit sRGB (for files and previews)."""
    index = np.clip(np.asarray(linear, np.float32) * np.float32(_LUT_SIZE - 1) + np.float32(0.5), 0, _LUT_SIZE - 1)
    return _SRGB8_LUT[index.astype(np.uint16)]
