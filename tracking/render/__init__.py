"""CPU triangle-mesh renderer: exact hard rasterization, attribute shading, supersampled RGBA."""

from __future__ import annotations

from tracking.render.antialias import RenderOutput, downsample_box, render_rgba, supersample_intrinsics
from tracking.render.checks import RenderInputError
from tracking.render.differentiable import (
    BackendUnavailableError,
    DiffRender,
    clip_from_camera,
    nvdiffrast_missing,
    render,
)
from tracking.render.rasterize import (
    Coverage,
    Fragments,
    barycentrics,
    covered_pixels,
    rasterize,
    to_raster,
)
from tracking.render.shade import (
    Lambert,
    Material,
    Texture,
    VertexColors,
    interpolate,
    interpolate_at,
    interpolate_pixels,
    sample_texture,
    shade_lambert,
    vertex_normals,
)

__all__ = [
    "BackendUnavailableError",
    "Coverage",
    "DiffRender",
    "Fragments",
    "Lambert",
    "Material",
    "RenderInputError",
    "RenderOutput",
    "Texture",
    "VertexColors",
    "barycentrics",
    "clip_from_camera",
    "covered_pixels",
    "downsample_box",
    "interpolate",
    "interpolate_at",
    "interpolate_pixels",
    "nvdiffrast_missing",
    "rasterize",
    "render",
    "render_rgba",
    "sample_texture",
    "shade_lambert",
    "supersample_intrinsics",
    "to_raster",
    "vertex_normals",
]
