"""Differentiable mesh rendering for fitting: soft silhouette, hard coverage, interpolated attributes.

FLAME tracking compares a rendered head with masks and images every optimisation step, so it needs
an alpha whose value moves smoothly when the silhouette moves, and attributes (colour, position,
normals) whose gradients reach the vertices. :func:`render` gives both, through one of two backends.

Conventions are those of tracking.render with OpenCV's pixel centres (pixel_center = 0.0): camera
space x right, y down, z forward, metres; pixel (row r, column c) is centred on image coordinate
(u, v) = (c, r). Faces with a vertex at z <= NEAR are dropped, as the hard rasterizer does.

torch backend (CPU, any float dtype)
- Coverage, face ids, depth and perspective-correct barycentrics come from :func:`rasterize`; the
  barycentrics are recomputed with tensor ops, so attributes carry gradients to verts_cam and to
  the attribute values.
- Silhouette edges are the mesh edges whose adjacent faces face opposite ways in this view (by the
  sign of their projected area) and the boundary edges used by one face; interior edges between
  two faces facing the same way are not.
- Only pixels within band_px of a projected silhouette edge do any soft work. For such a pixel, d
  is the 2D distance from its centre to the nearest projected silhouette edge, signed positive
  where the pixel is covered. Edge-pixel candidate pairs are enumerated per edge row by row inside
  the capsule of radius band_px around the segment, so the work is proportional to the
  silhouette's length, not to pixels x edges; the nearest edge is chosen without autograd and only
  that pixel's distance is recomputed with autograd from the projected vertices. The band follows
  the geometry, not the hard mask, so a thin part that covers no pixel centre still softens the
  pixels around it, and alpha does not jump when it starts to cover one.
- alpha = clamp((sigmoid(d / sigma_px) - s) / (1 - 2 s), 0, 1) with s = sigmoid(-band_px / sigma_px):
  the logistic curve the tracker wants, stretched by 1 / (1 - 2 s) (about 1.4 % at the defaults) so
  that it reaches exactly 0 and 1 at |d| = band_px. alpha is then continuous in the vertices, also
  where a pixel enters or leaves the band, and equals the hard mask everywhere beyond the band.
- Uncovered pixels measure to every silhouette edge, which is exact: the nearest point of the
  projected mesh lies on one. Covered pixels measure only to edges that bound the coverage (see
  :func:`_nearest_edges`): an occluding contour seen over the surface behind it (the jaw over the
  neck, an ear's rim) does not, and measuring to it would put a grey seam inside the mask. That
  choice is discrete, so a covered pixel's alpha can step slightly where a contour starts or stops
  bounding the coverage (at junctions of contours, not along a smooth outline).
- A mesh with no silhouette edge within band_px of the image has alpha = hard mask and no alpha
  gradient (alpha stays in the autograd graph, so backward still runs).

nvdiffrast backend (CUDA, float32)
- Same outputs through nvdiffrast's CUDA rasterizer: rasterize, interpolate for attributes and
  depth, antialias of the hard coverage for alpha. Its alpha is nvdiffrast's analytic edge
  antialiasing (non-zero gradient only in the pixel pair straddling a silhouette edge), not the
  sigmoid band above; the two agree in mask and attributes, and in alpha up to that band shape.
- The projection to clip space is :func:`clip_from_camera`; see its docstring for the derivation.
- Inputs may be on the CPU or a GPU; the work runs on the GPU and the outputs come back to
  verts_cam's device. nvdiffrast clips faces at NEAR where the torch backend drops them whole;
  the two differ only for a mesh reaching within NEAR of the camera plane.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import cache

import torch

from tracking.render import nearest_edge
from tracking.render.checks import RenderInputError, require_positive_int, require_shape
from tracking.render.gather import take
from tracking.render.rasterize import Fragments, check_intrinsics, check_mesh, rasterize, to_raster
from tracking.render.shade import interpolate
from tracking.render.snapping import GUARD_BAND_PX

PIXEL_CENTER = 0.0
"""OpenCV's convention: integer image coordinates are pixel centres (a K from cv2.calibrateCamera)."""
NEAR = 0.01
"""Metres; faces with a vertex this close to the camera plane or behind it are dropped."""
BACKENDS = ("auto", "torch", "nvdiffrast")
PAIR_CHUNK = 1 << 20
"""Edge-pixel candidate pairs held at once by the torch backend."""

_NO_EDGE = torch.iinfo(torch.int64).max
_EDGE_MASK = (1 << 32) - 1
_TINY = 1e-20


class BackendUnavailableError(RuntimeError):
    """The requested rendering backend cannot run in this process (a package or a GPU is missing)."""


@dataclass(frozen=True)
class DiffRender:
    """One differentiable render of a mesh, all images (H, W[, C]) on verts_cam's device.

    alpha: (H, W) soft silhouette in [0, 1], differentiable in verts_cam.
    mask: (H, W) bool hard coverage of pixel centres.
    face: (H, W) int64 index of the visible face, -1 on background.
    attributes: (H, W, C) perspective-correct interpolation of the per-vertex attributes, zero on
        background, differentiable in verts_cam and the attributes; None when none were given.
        In the attributes' dtype from the torch backend, float32 from nvdiffrast.
    depth: (H, W) camera-space z of the visible surface, inf on background.
    """

    alpha: torch.Tensor
    mask: torch.Tensor
    face: torch.Tensor
    attributes: torch.Tensor | None
    depth: torch.Tensor


def render(
    verts_cam: torch.Tensor,
    faces: torch.Tensor,
    K: torch.Tensor,
    height: int,
    width: int,
    *,
    attributes: torch.Tensor | None = None,
    sigma_px: float = 0.7,
    band_px: float = 3,
    backend: str = "auto",
) -> DiffRender:
    """Render a mesh with a differentiable soft silhouette and interpolated attributes.

    verts_cam: (V, 3) float OpenCV camera-space vertices (metres), may require grad; faces: (F, 3)
    int64; K: (3, 3) intrinsics with integer coordinates at pixel centres; height, width: image
    size. attributes: optional (V, C) float per-vertex values to interpolate. sigma_px: width of
    the soft edge in pixels; band_px: half-width in pixels of the band around the silhouette edges
    where alpha is soft (torch backend; see the module docstring). backend: "torch" (CPU
    tensors), "nvdiffrast" (needs the package and CUDA; raises BackendUnavailableError naming
    what is missing), or "auto" (nvdiffrast when it can run, else torch).
    """
    _check_inputs(verts_cam, faces, K, height, width, attributes, sigma_px, band_px, backend)
    if backend == "auto":
        backend = "nvdiffrast" if nvdiffrast_missing() is None else "torch"
    if backend == "nvdiffrast":
        missing = nvdiffrast_missing()
        if missing is not None:
            raise BackendUnavailableError(f"render: backend 'nvdiffrast' cannot run: {missing}")
        return _render_nvdiffrast(verts_cam, faces, K, height, width, attributes)
    for name, tensor in (("verts_cam", verts_cam), ("faces", faces), ("K", K), ("attributes", attributes)):
        if tensor is not None and tensor.device.type != "cpu":
            raise RenderInputError(
                f"render: the torch backend runs on the CPU, but {name} is on {tensor.device} "
                "(use backend='nvdiffrast' for GPU tensors, or move them to the CPU)"
            )
    return _render_torch(verts_cam, faces, K, height, width, attributes, float(sigma_px), float(band_px))


def _check_inputs(
    verts_cam: torch.Tensor,
    faces: torch.Tensor,
    K: torch.Tensor,
    height: int,
    width: int,
    attributes: torch.Tensor | None,
    sigma_px: float,
    band_px: float,
    backend: str,
) -> None:
    where = "render"
    check_mesh(where, verts_cam, faces)
    require_shape(where, "K", K, (3, 3))
    check_intrinsics(where, K.detach().cpu())
    require_positive_int(where, "height", height)
    require_positive_int(where, "width", width)
    if attributes is not None:
        require_shape(where, "attributes", attributes, (verts_cam.shape[0], None))
        if not attributes.is_floating_point():
            raise RenderInputError(
                f"{where}: attributes has dtype {attributes.dtype}, expected a float dtype"
            )
    for name, value in (("sigma_px", sigma_px), ("band_px", band_px)):
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not value > 0:
            raise RenderInputError(f"{where}: {name} must be a number > 0, got {value!r}")
    if backend not in BACKENDS:
        raise RenderInputError(f"{where}: backend is {backend!r}, expected one of {', '.join(BACKENDS)}")


# ----------------------------------------------------------------------------- torch backend


def _render_torch(
    verts_cam: torch.Tensor,
    faces: torch.Tensor,
    K: torch.Tensor,
    height: int,
    width: int,
    attributes: torch.Tensor | None,
    sigma_px: float,
    band_px: float,
) -> DiffRender:
    K = K.to(verts_cam)
    fragments = rasterize(verts_cam, faces, K, height, width, NEAR, pixel_center=PIXEL_CENTER)
    xy = to_raster(verts_cam, K, PIXEL_CENTER)
    alpha = soft_silhouette(xy, verts_cam[:, 2].detach(), faces, fragments, sigma_px, band_px)
    return DiffRender(
        alpha=alpha,
        mask=fragments.mask,
        face=fragments.face_id,
        attributes=None if attributes is None else interpolate(attributes, faces, fragments),
        depth=fragments.scatter(fragments.pixel_depth, fill=math.inf),
    )


def silhouette_edges(xy: torch.Tensor, faces: torch.Tensor, kept: torch.Tensor) -> torch.Tensor:
    """Mesh edges on the silhouette of this view.

    xy: (V, 2) projected vertices; faces: (F, 3) int64; kept: (F,) bool faces taking part (the
    others are treated as absent). Returns (S, 3) int64: the two vertices of each edge of kept
    faces whose kept faces do not all face the same way (by projected signed area) or that only
    one kept face uses, then the third vertex of one of those faces. On a fold of a consistently
    wound mesh both faces project to the same side of the edge, so that vertex marks the covered
    side; the other side is the one the edge may bound.
    """
    faces = faces[kept]
    tri = take(xy.detach(), faces)
    d1, d2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    front = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) > 0
    ends = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    third = faces[:, [2, 0, 1]].reshape(-1)
    lo, hi = ends.min(1).values, ends.max(1).values
    n_verts = xy.shape[0]
    unique, inverse = torch.unique(lo * n_verts + hi, return_inverse=True)
    uses = torch.bincount(inverse, minlength=unique.numel())
    front_uses = torch.bincount(
        inverse, weights=front.repeat_interleave(3).double(), minlength=unique.numel()
    )
    opposite = torch.zeros_like(unique).scatter_(0, inverse, third)
    on_silhouette = (uses == 1) | ((front_uses > 0) & (front_uses < uses))
    edge = unique[on_silhouette]
    return torch.stack(
        [torch.div(edge, n_verts, rounding_mode="floor"), edge % n_verts, opposite[on_silhouette]], 1
    )


def open_normals(corners: torch.Tensor) -> torch.Tensor:
    """Unit normal of each silhouette edge pointing to the side its faces do not cover.

    corners: (S, 3, 2) raster coordinates of each edge's two vertices and its third vertex from
    :func:`silhouette_edges`. Returns (S, 2); zero where the third vertex projects onto the edge.
    """
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    e = b - a
    left = torch.stack([-e[:, 1], e[:, 0]], 1)
    covered_side = torch.sign((left * (c - a)).sum(1))
    return -covered_side[:, None] * left * (e * e).sum(1, keepdim=True).clamp(min=_TINY).rsqrt()


OPEN_SIDE_PX = 1.0
"""How far past an edge point, on the open side, a covered pixel looks for an uncovered pixel centre."""


def _uncovered_past(foot: torch.Tensor, normal: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Whether the pixel OPEN_SIDE_PX past each edge point on its open side is uncovered.

    foot: (N, 2) raster-coordinate points on silhouette edges; normal: (N, 2) their open normals;
    mask: (H, W) bool. Returns (N,) bool; points beyond the image count as uncovered, since the
    silhouette goes on out of view.
    """
    height, width = mask.shape
    point = foot + OPEN_SIDE_PX * normal
    col, row = torch.floor(point[:, 0]), torch.floor(point[:, 1])
    in_image = (col >= 0) & (col < width) & (row >= 0) & (row < height)
    flat = torch.where(in_image, row * width + col, 0.0).to(torch.int64)
    return ~in_image | ~take(mask.reshape(-1), flat)


@dataclass(frozen=True)
class _Crop:
    """The image window that the silhouette edges can reach, where all soft work happens.

    row0, col0: its origin in the image; rows, cols: its size. covered: (rows * cols,) bool hard
    coverage of its pixels, row-major.
    """

    row0: int
    col0: int
    rows: int
    cols: int
    covered: torch.Tensor

    def centres(self, local: torch.Tensor) -> torch.Tensor:
        """Crop-flat pixel indices (N,) -> (N, 2) float64 raster coordinates of their centres."""
        row = torch.div(local, self.cols, rounding_mode="floor") + self.row0
        return torch.stack([local % self.cols + self.col0, row], 1).to(torch.float64) + 0.5

    def to_image(self, local: torch.Tensor, width: int) -> torch.Tensor:
        """Crop-flat pixel indices (N,) -> flat indices (N,) into an image `width` pixels wide."""
        row = torch.div(local, self.cols, rounding_mode="floor") + self.row0
        return row * width + local % self.cols + self.col0


def _crop(a: torch.Tensor, b: torch.Tensor, reach: float, mask: torch.Tensor) -> _Crop | None:
    """The pixels within `reach` of the edges' bounding box, clipped to the image; None if none.

    a, b: (S, 2) float64 raster-coordinate edge endpoints; mask: (H, W) bool hard coverage.
    """
    height, width = mask.shape
    points = torch.cat([a, b])
    low, high = points.min(0).values, points.max(0).values
    col0 = max(math.ceil(float(low[0]) - reach - 0.5), 0)
    row0 = max(math.ceil(float(low[1]) - reach - 0.5), 0)
    col1 = min(math.floor(float(high[0]) + reach - 0.5), width - 1)
    row1 = min(math.floor(float(high[1]) + reach - 0.5), height - 1)
    if col0 > col1 or row0 > row1:
        return None
    covered = mask[row0 : row1 + 1, col0 : col1 + 1].reshape(-1)
    return _Crop(row0, col0, row1 - row0 + 1, col1 - col0 + 1, covered)


@dataclass(frozen=True)
class _EdgeSpans:
    """Candidate pixels of each silhouette edge, one column run per (edge, crop row) (R of them).

    edge: (R,) int64 silhouette edge index. base: (R,) int64 crop-flat index of the first pixel.
    count: (R,) int64 run length.
    """

    edge: torch.Tensor
    base: torch.Tensor
    count: torch.Tensor


def _edge_spans(a: torch.Tensor, b: torch.Tensor, reach: float, crop: _Crop) -> _EdgeSpans:
    """Runs of crop pixels whose centres may lie within `reach` of segment a-b.

    a, b: (S, 2) float64 raster-coordinate endpoints (pixel centres at integer + 0.5). A row's
    run spans the part of the segment within `reach` rows of the row centre, widened by `reach`:
    a superset of the capsule, with about (length + 2 reach) * (2 reach + slope) pixels per edge.
    """
    # crop-relative; kept faces lie inside the rasterizer's guard band, so the int64 casts are safe
    origin = torch.tensor([crop.col0, crop.row0], dtype=torch.float64)
    a, b = a - origin, b - origin
    y_min, y_max = torch.minimum(a[:, 1], b[:, 1]), torch.maximum(a[:, 1], b[:, 1])
    r0 = torch.ceil(y_min - reach - 0.5).to(torch.int64).clamp(min=0)
    r1 = torch.floor(y_max + reach - 0.5).to(torch.int64).clamp(max=crop.rows - 1)
    n_rows = (r1 - r0 + 1).clamp(min=0)
    owner = torch.repeat_interleave(torch.arange(a.shape[0]), n_rows)
    first = torch.cumsum(n_rows, 0) - n_rows
    row = take(r0, owner) + torch.arange(owner.numel()) - take(first, owner)

    a, b = take(a, owner), take(b, owner)
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    centre = row.to(torch.float64) + 0.5
    flat = dy.abs() < 1e-9
    safe_dy = torch.where(flat, 1.0, dy)
    t0 = torch.where(flat, 0.0, (centre - reach - a[:, 1]) / safe_dy)
    t1 = torch.where(flat, 1.0, (centre + reach - a[:, 1]) / safe_dy)
    t_lo = torch.minimum(t0, t1).clamp(0.0, 1.0)
    t_hi = torch.maximum(t0, t1).clamp(0.0, 1.0)
    x_lo, x_hi = a[:, 0] + t_lo * dx, a[:, 0] + t_hi * dx
    c0 = torch.ceil(torch.minimum(x_lo, x_hi) - reach - 0.5).to(torch.int64).clamp(min=0)
    c1 = torch.floor(torch.maximum(x_lo, x_hi) + reach - 0.5).to(torch.int64).clamp(max=crop.cols - 1)
    count = (c1 - c0 + 1).clamp(min=0)
    live = (count > 0).nonzero().squeeze(1)
    return _EdgeSpans(
        edge=take(owner, live), base=take(row * crop.cols + c0, live), count=take(count, live)
    )


@dataclass(frozen=True)
class _Pairs:
    """Candidate (pixel, silhouette edge) pairs. pixel: (N,) int64 crop-flat pixel index.
    centre: (N, 2) float64 raster coordinates of its centre. edge: (N,) int64 edge index."""

    pixel: torch.Tensor
    centre: torch.Tensor
    edge: torch.Tensor


def _candidate_pairs(spans: _EdgeSpans, crop: _Crop) -> Iterator[_Pairs]:
    """Expand the edge runs into pairs, whole runs at a time, about PAIR_CHUNK pairs per chunk."""
    end = torch.cumsum(spans.count, 0)
    n_spans = spans.count.numel()
    s0 = 0
    while s0 < n_spans:
        limit = int(end[s0] - spans.count[s0]) + PAIR_CHUNK
        s1 = max(int(torch.searchsorted(end, limit, right=True)), s0 + 1)
        count = spans.count[s0:s1]
        local = torch.repeat_interleave(torch.arange(s1 - s0), count)
        first = take(torch.cumsum(count, 0) - count, local)
        pixel = take(spans.base[s0:s1], local) + torch.arange(local.numel()) - first
        yield _Pairs(pixel=pixel, centre=crop.centres(pixel), edge=take(spans.edge[s0:s1], local))
        s0 = s1


def _foot(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Nearest point of each segment a-b to p, no autograd needed. p, a, b: (N, 2) -> (N, 2)."""
    e = b - a
    t = (((p - a) * e).sum(1) / (e * e).sum(1).clamp(min=_TINY)).clamp(0.0, 1.0)
    return a + t[:, None] * e


def _nearest_of(
    spans: _EdgeSpans,
    crop: _Crop,
    a: torch.Tensor,
    b: torch.Tensor,
    accept: Callable[[_Pairs, torch.Tensor], torch.Tensor],
) -> torch.Tensor:
    """Per crop pixel the nearest edge among the pairs that `accept(pairs, foot)` keeps, -1 if none.

    a, b: (S, 2) edge endpoints; foot: (N, 2) each pair's nearest point on its edge.
    Returns (rows * cols,) int64.
    """
    best = torch.full((crop.rows * crop.cols,), _NO_EDGE, dtype=torch.int64)
    for pairs in _candidate_pairs(spans, crop):
        foot = _foot(pairs.centre, take(a, pairs.edge), take(b, pairs.edge))
        offset = pairs.centre - foot
        d2 = (offset * offset).sum(1).to(torch.float32)
        # non-negative float32 bit patterns order like the floats; the edge index breaks ties
        key = d2.view(torch.int32).to(torch.int64).bitwise_left_shift_(32).bitwise_or_(pairs.edge)
        best.scatter_reduce_(0, pairs.pixel, torch.where(accept(pairs, foot), key, _NO_EDGE), reduce="amin")
    return torch.where(best == _NO_EDGE, -1, best & _EDGE_MASK)


def _nearest_edges(
    corners: torch.Tensor, normal: torch.Tensor, mask: torch.Tensor, crop: _Crop, reach: float,
    compiled: bool | None = None,
) -> torch.Tensor:
    """Per crop pixel the index of the nearest silhouette edge within about `reach`, -1 if none.

    corners: (S, 3, 2) float64 raster coordinates from :func:`silhouette_edges`, no grad;
    normal: (S, 2) from :func:`open_normals`; mask: (H, W) bool hard coverage.
    Returns (rows * cols,) int64. compiled: the numba search of tracking/render/nearest_edge.py (the same
    edges, several times faster); None = when numba is installed, False = the tensor code below.

    An uncovered pixel measures to every edge: the nearest point of the projected mesh lies on
    one. A covered pixel measures only to points that bound the coverage. An occluding contour
    seen over the surface behind it (the jaw over the neck, an ear's rim, a hidden contour) does
    not, and measuring to it would leave a grey seam inside the mask, so a covered pixel's edge
    must be the nearest edge of some uncovered pixel (true of the outline, not of a contour
    running just inside it), and its nearest point must have an uncovered pixel just past it on
    the open side (:func:`_uncovered_past`; false along the part of a contour over the surface).
    """
    a, b = corners[:, 0], corners[:, 1]
    if compiled is None:
        compiled = nearest_edge.available()
    if compiled:
        found = nearest_edge.nearest_edges(a.numpy(), b.numpy(), normal.numpy(), mask.numpy(), crop.row0, crop.col0,
                                           crop.rows, crop.cols, crop.covered.numpy(), reach, _TINY,
                                           OPEN_SIDE_PX)
        return torch.from_numpy(found)
    spans = _edge_spans(a, b, reach, crop)

    def uncovered(pairs: _Pairs, foot: torch.Tensor) -> torch.Tensor:
        return ~take(crop.covered, pairs.pixel)

    outside = _nearest_of(spans, crop, a, b, uncovered)
    bounding = torch.zeros(a.shape[0], dtype=torch.bool)
    bounding[outside[outside >= 0]] = True

    def bounds_coverage(pairs: _Pairs, foot: torch.Tensor) -> torch.Tensor:
        return (
            take(crop.covered, pairs.pixel)
            & take(bounding, pairs.edge)
            & _uncovered_past(foot, take(normal, pairs.edge), mask)
        )

    inside = _nearest_of(spans, crop, a, b, bounds_coverage)
    return torch.where(crop.covered, inside, outside)


def segment_distance(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Distance from points to segments with finite gradients everywhere. p, a, b: (N, 2) -> (N,).

    Where the foot of the perpendicular falls inside the segment the distance is |cross| / length,
    which stays differentiable through zero (a point on the edge); elsewhere it is the distance to
    the nearer endpoint. Both branches are evaluated on safe values so torch.where passes no NaN.
    """
    e, w = b - a, p - a
    length2 = (e * e).sum(1)
    t = (w * e).sum(1) / length2.clamp(min=_TINY)
    interior = (t > 0) & (t < 1) & (length2 > _TINY)
    line = (e[:, 0] * w[:, 1] - e[:, 1] * w[:, 0]).abs() * torch.where(interior, length2, 1.0).rsqrt()
    to_end = torch.where((t >= 1)[:, None], p - b, w)
    end2 = torch.where(interior, 1.0, (to_end * to_end).sum(1))
    return torch.where(interior, line, end2.clamp(min=_TINY).sqrt())


def soft_silhouette(
    xy: torch.Tensor,
    depth: torch.Tensor,
    faces: torch.Tensor,
    fragments: Fragments,
    sigma_px: float,
    band_px: float,
) -> torch.Tensor:
    """Soft alpha (H, W) from hard coverage and the distance to the nearest silhouette edge.

    xy: (V, 2) raster coordinates of the vertices (differentiable); depth: (V,) camera z; both
    are used to drop the faces the rasterizer drops (too near, or beyond its guard band); faces:
    (F, 3) int64; fragments: the hard raster of the same mesh. See the module docstring for the
    band and the curve.
    """
    height, width = fragments.height, fragments.width
    mask = fragments.mask
    # an empty slice's sum is an exact zero that keeps alpha in the autograd graph when no pixel is
    # soft, so a loss summed over views can call backward even when a view loses the mesh
    hard = mask.to(xy.dtype).reshape(-1) + xy[:0].sum()
    near_enough = (take(depth, faces) > NEAR).all(1)
    kept = near_enough & (take(xy.detach().abs(), faces) < GUARD_BAND_PX).reshape(-1, 6).all(1)
    edges = silhouette_edges(xy, faces, kept)
    corners = take(xy.detach().to(torch.float64), edges)
    crop = _crop(corners[:, 0], corners[:, 1], band_px, mask) if edges.shape[0] else None
    if crop is None:
        return hard.reshape(height, width)
    nearest = _nearest_edges(corners, open_normals(corners), mask, crop, band_px)
    local = (nearest >= 0).nonzero().squeeze(1)
    edge = take(nearest, local)
    centre = crop.centres(local).to(xy.dtype)
    distance = segment_distance(centre, take(xy, take(edges[:, 0], edge)), take(xy, take(edges[:, 1], edge)))
    signed = torch.where(take(crop.covered, local), distance, -distance)
    floor = 1.0 / (1.0 + math.exp(band_px / sigma_px))
    soft = ((torch.sigmoid(signed / sigma_px) - floor) / (1.0 - 2.0 * floor)).clamp(0.0, 1.0)
    return hard.index_put((crop.to_image(local, width),), soft).reshape(height, width)


# ----------------------------------------------------------------------------- nvdiffrast backend


def nvdiffrast_missing() -> str | None:
    """None when the nvdiffrast backend can run here, else what is missing, in words."""
    try:
        importlib.import_module("nvdiffrast.torch")
    except (ImportError, OSError) as error:
        return f"the nvdiffrast package is not importable ({error}); install it from NVlabs/nvdiffrast"
    if not torch.cuda.is_available():
        return "CUDA is not available to torch (nvdiffrast's rasterizer needs an NVIDIA GPU)"
    return None


def clip_from_camera(K: torch.Tensor, height: int, width: int, near: float, far: float) -> torch.Tensor:
    """The 4 x 4 matrix taking OpenCV camera-space points [x, y, z, 1] to nvdiffrast clip space.

    nvdiffrast follows OpenGL: NDC = clip.xyz / clip.w, pixel (row r, column c) of its output is
    centred on NDC ((2 c + 1) / W - 1, (2 r + 1) / H - 1), and row 0 of its output tensor is NDC
    y = -1 (bottom-up memory order). With OpenCV's integer pixel centres, image coordinate u lies
    on NDC x = (2 u + 1) / W - 1, and image row v on NDC y = (2 v + 1) / H - 1. Because nvdiffrast's
    row 0 is NDC y = -1, a y-down image maps onto its rows with no flip: output row r is image row
    r. With u = (fx x + s y) / z + cx and v = fy y / z + cy and clip.w = z:
        clip.x = (2 fx / W) x + (2 s / W) y + ((2 cx + 1) / W - 1) z
        clip.y = (2 fy / H) y + ((2 cy + 1) / H - 1) z
        clip.z = (far + near) / (far - near) z - 2 far near / (far - near)
        clip.w = z
    clip.z / clip.w runs from -1 at z = near to 1 at z = far (OpenGL's depth range; nearer wins),
    and nvdiffrast clips triangles to it. The y-down image flips the on-screen winding, which does
    not matter: nvdiffrast does not cull. K: (3, 3) -> (4, 4) in K's dtype.
    """
    fx, s, cx = K[0, 0], K[0, 1], K[0, 2]
    fy, cy = K[1, 1], K[1, 2]
    zero = torch.zeros((), dtype=K.dtype, device=K.device)
    one = torch.ones((), dtype=K.dtype, device=K.device)
    depth_scale = (far + near) / (far - near) * one
    depth_shift = -2.0 * far * near / (far - near) * one
    return torch.stack([
        torch.stack([2 * fx / width, 2 * s / width, (2 * cx + 1) / width - 1, zero]),
        torch.stack([zero, 2 * fy / height, (2 * cy + 1) / height - 1, zero]),
        torch.stack([zero, zero, depth_scale, depth_shift]),
        torch.stack([zero, zero, one, zero]),
    ])


@cache
def _cuda_context(device: torch.device):  # -> nvdiffrast.torch.RasterizeCudaContext
    """One rasterizer context per GPU: creating one allocates its buffers, too slow per call."""
    dr = importlib.import_module("nvdiffrast.torch")
    return dr.RasterizeCudaContext(device=device)


def _render_nvdiffrast(
    verts_cam: torch.Tensor,
    faces: torch.Tensor,
    K: torch.Tensor,
    height: int,
    width: int,
    attributes: torch.Tensor | None,
) -> DiffRender:
    dr = importlib.import_module("nvdiffrast.torch")
    device = verts_cam.device if verts_cam.is_cuda else torch.device("cuda", torch.cuda.current_device())
    verts = verts_cam.to(device=device, dtype=torch.float32)
    far = max(2.0 * float(verts[:, 2].detach().max()), 2.0 * NEAR) + 1.0
    clip = clip_from_camera(K.detach().to(device=device, dtype=torch.float32), height, width, NEAR, far)
    pos = (torch.cat([verts, torch.ones_like(verts[:, :1])], 1) @ clip.T)[None].contiguous()
    tri = faces.to(device=device, dtype=torch.int32).contiguous()
    rast, _ = dr.rasterize(_cuda_context(device), pos, tri, (height, width), grad_db=False)
    # the triangle id channel holds id + 1 as float32, exact below 2**24 faces
    face = rast[0, ..., 3].to(torch.int64) - 1
    mask = face >= 0
    coverage = mask.to(torch.float32)[None, ..., None].contiguous()
    alpha = dr.antialias(coverage, rast, pos, tri)[0, ..., 0]
    z, _ = dr.interpolate(verts[None, :, 2:3].contiguous(), rast, tri)
    depth = torch.where(mask, z[0, ..., 0], math.inf)
    interpolated = None
    if attributes is not None:
        values = attributes.to(device=device, dtype=torch.float32)[None].contiguous()
        interpolated = dr.interpolate(values, rast, tri)[0][0].to(verts_cam.device)
    back = verts_cam.device
    return DiffRender(
        alpha=alpha.to(back), mask=mask.to(back), face=face.to(back), attributes=interpolated,
        depth=depth.to(back),
    )
