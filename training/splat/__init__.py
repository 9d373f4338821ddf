"""Differentiable Gaussian splatting (3DGS maths): torch reference, numba cpu and gsplat backends."""

from training.splat.camera import SplatCamera
from training.splat.gaussians import Gaussians
from training.splat.render import SplatRender, render
from training.splat.settings import SplatSettings

__all__ = ["Gaussians", "SplatCamera", "SplatRender", "SplatSettings", "render"]
