"""Differentiable Gaussian splatting (3DGS maths): torch reference, numba cpu and gsplat backends.

The names below load on first use: the CLI imports `training.splat.settings` to build `--help`, and
that must not pull in torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {"Gaussians": "training.splat.gaussians", "SplatCamera": "training.splat.camera",
            "SplatRender": "training.splat.result", "SplatSettings": "training.splat.settings",
            "render": "training.splat.dispatch"}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'training.splat' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value
