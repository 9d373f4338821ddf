"""Real photographs (scikit-image's data) at small sizes for the perceptual-network tests."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from skimage import data, transform


def photo(name: str, size: tuple[int, int]) -> torch.Tensor:
    """(1,3,H,W) float64 in [0,1] of skimage.data.<name>() resized to size (H, W)."""
    image = getattr(data, name)()
    image = transform.resize(image, size, anti_aliasing=True)
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))[None]


@pytest.fixture(scope="session")
def photos() -> torch.Tensor:
    """(3,3,48,64) float32: astronaut, chelsea (a cat) and coffee."""
    return torch.cat([photo(n, (48, 64)) for n in ("astronaut", "chelsea", "coffee")]).float()
