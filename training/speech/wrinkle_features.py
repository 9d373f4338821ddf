"""Per-frame wrinkle features: a Hessian ridge filter's response pooled over a grid (Eq. 10's targets).

The paper uses a learned wrinkle detector, which no package ships; the multi-scale Sato ridge filter
(Hessian eigenvalues) answers on the same creases. Features are the mean dark-ridge response in each cell
of a grid x grid tiling of the frame.
"""

from __future__ import annotations

import numpy as np


def wrinkle_features(rgb: np.ndarray, grid: int) -> np.ndarray:
    """(grid * grid,) float32 ridge response of an (H, W, 3) uint8 frame."""
    from skimage.filters import sato

    grey = rgb.astype(np.float32).mean(axis=2) / 255.0
    ridges = sato(grey, sigmas=(1.0, 2.0), black_ridges=True)
    h, w = ridges.shape
    ys = np.linspace(0, h, grid + 1).astype(int)
    xs = np.linspace(0, w, grid + 1).astype(int)
    cells = [ridges[ys[i]:ys[i + 1], xs[j]:xs[j + 1]].mean() for i in range(grid) for j in range(grid)]
    return np.asarray(cells, np.float32)
