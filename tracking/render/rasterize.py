"""Hard triangle rasterizer: per pixel the nearest face, its perspective-correct barycentrics and depth.

Conventions
- Camera space is OpenCV: x right, y down, z forward, metres. ``K`` maps a camera-space point to the
  image as u = K[0] . X / z, v = K[1] . X / z (last row of K must be (0, 0, 1)).
- ``pixel_center`` is the image coordinate of the centre of pixel (0, 0). The default 0.5 means pixel
  (row r, column c) covers [c, c+1) x [r, r+1) and a point projecting to u = 0.5 lies on the centre of
  column 0. Pass 0.0 for the convention of OpenCV's calibration and remap, where integer coordinates
  are pixel centres (a K from cv2.calibrateCamera).
- "Raster coordinates" below are image coordinates shifted so pixel centres sit at integer + 0.5
  whatever ``pixel_center`` is.

How coverage is decided
- Projected vertices are snapped to 1/256 pixel and edge functions are evaluated exactly in int64 with
  a top-left fill rule (for the winding that is clockwise on the y-down screen, an edge going up or
  going right along a row owns the pixel centres lying on it). Two faces sharing an edge therefore
  cover every pixel centre along it exactly once: no cracks, no double coverage.
- Each face's rows are intersected with its three edge half-planes analytically (integer floor
  division), so only covered pixels are enumerated; they are processed in chunks of at most
  ``chunk_pixels`` to bound memory, and the z-buffer is a scatter-amax of a 64-bit key holding
  float32 1/z (high word) and the face index (low word, smaller index wins ties), so surfaces
  closer in depth than about 1e-7 relative may resolve either way.

Faces that are dropped, not clipped
- A face with any vertex at z <= near is dropped whole (no near-plane clipping: a tracked head never
  crosses the near plane, and dropping keeps every kept face's projection well defined).
- A face with a vertex projecting farther than GUARD_BAND_PX pixels from the image origin is dropped
  (it keeps the fixed-point edge functions inside int64).
- Faces whose snapped projection has zero area, and back faces when ``cull_backfaces`` is set.

tracking/render/zbuffer.py runs the same search (same snapping, fill rule, dropping rules, float32 1/z and
tie rule) as compiled loops when numba is installed; the tensor code here is its reference.

Barycentrics are recomputed from the winning face id by :func:`barycentrics`, with plain tensor ops
in the vertices' dtype, so they carry autograd to ``verts_cam`` (and on through any attribute
interpolation); the integer coverage search itself is not differentiable.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property

import torch

from tracking.render import zbuffer
from tracking.render.checks import RenderInputError, require_positive_int, require_shape
from tracking.render.gather import take
from tracking.render.snapping import GUARD_BAND_PX, HALF_SUBPIXEL, SUBPIXEL

DEFAULT_CHUNK_PIXELS = 1 << 18
_BARY_CHUNK = 1 << 18

_FACE_MASK = (1 << 31) - 1
_I64_MAX = torch.iinfo(torch.int64).max
_I64_MIN = torch.iinfo(torch.int64).min


@dataclass(frozen=True)
class Fragments:
    """What the rasterizer found at each pixel centre, stored compactly for the M covered pixels.

    height, width: image size. pixel: (M,) int64 flat index row * width + column of each covered
    pixel, ascending. face: (M,) int64 nearest face covering it. pixel_bary: (M, 3)
    perspective-correct barycentric weights of that face's three vertices (in the order of
    faces[face]); carries autograd to verts_cam. pixel_depth: (M,) camera-space z there.
    The image-shaped views (face_id, bary, depth, mask) are built on first use; scatter() places
    any other per-covered-pixel values into an image the same way.
    """

    height: int
    width: int
    pixel: torch.Tensor
    face: torch.Tensor
    pixel_bary: torch.Tensor
    pixel_depth: torch.Tensor

    def scatter(self, values: torch.Tensor, fill: float = 0.0) -> torch.Tensor:
        """Place per-covered-pixel values (M, *C) into an image (H, W, *C), `fill` elsewhere."""
        image = values.new_full((self.height * self.width, *values.shape[1:]), fill)
        return image.index_put((self.pixel,), values).reshape(self.height, self.width, *values.shape[1:])

    @cached_property
    def face_id(self) -> torch.Tensor:
        """(H, W) int64 nearest face index, -1 for background."""
        return self.scatter(self.face, fill=-1)

    @cached_property
    def bary(self) -> torch.Tensor:
        """(H, W, 3) perspective-correct barycentrics, zero on background."""
        return self.scatter(self.pixel_bary)

    @cached_property
    def depth(self) -> torch.Tensor:
        """(H, W) camera-space z, zero on background."""
        return self.scatter(self.pixel_depth)

    @property
    def mask(self) -> torch.Tensor:
        """(H, W) bool, True where a face covers the pixel centre."""
        return self.face_id >= 0


@dataclass(frozen=True)
class Coverage:
    """Every (pixel, face) pair whose face covers the pixel centre, before depth testing.

    pixel: (N,) int64 flat pixel index row * width + column.
    face: (N,) int64 face index.
    inv_depth: (N,) float32 1/z of that face at that pixel centre.
    """

    pixel: torch.Tensor
    face: torch.Tensor
    inv_depth: torch.Tensor


@dataclass(frozen=True)
class _FaceSetup:
    """Per kept face (F' of them), vertices reordered so the snapped signed area is positive.

    face: (F',) original face index. a, b, c: (F', 3) int64 edge functions, edge i from vertex i
    to vertex i+1, E_i(col, row) = a*col + b*row + c, covering where all three are >= 0 (the
    top-left bias is folded into c). col0, col1, row0, row1: (F',) clipped pixel bounding box.
    x0, y0, w0, gx, gy: (F',) float64 plane 1/z = w0 + gx (x - x0) + gy (y - y0) in raster coords.
    """

    face: torch.Tensor
    a: torch.Tensor
    b: torch.Tensor
    c: torch.Tensor
    col0: torch.Tensor
    col1: torch.Tensor
    row0: torch.Tensor
    row1: torch.Tensor
    x0: torch.Tensor
    y0: torch.Tensor
    w0: torch.Tensor
    gx: torch.Tensor
    gy: torch.Tensor


@dataclass(frozen=True)
class _RowSpans:
    """Covered column runs, one per (face, row) with at least one pixel (R of them).

    face: (R,) original face index. base: (R,) flat index of the run's first pixel.
    count: (R,) run length. inv_start: (R,) float32 1/z at the first pixel. inv_step: (R,)
    float32 change of 1/z per column.
    """

    face: torch.Tensor
    base: torch.Tensor
    count: torch.Tensor
    inv_start: torch.Tensor
    inv_step: torch.Tensor


def check_intrinsics(where: str, K: torch.Tensor) -> None:
    """Raise RenderInputError unless K is (3, 3) with last row (0, 0, 1)."""
    require_shape(where, "K", K, (3, 3))
    last = K[2].detach().to(torch.float64)
    if not torch.allclose(last, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)):
        raise RenderInputError(f"{where}: K last row is {last.tolist()}, expected [0, 0, 1]")


def check_mesh(where: str, verts_cam: torch.Tensor, faces: torch.Tensor) -> None:
    require_shape(where, "verts_cam", verts_cam, (None, 3))
    require_shape(where, "faces", faces, (None, 3))
    if not verts_cam.is_floating_point():
        raise RenderInputError(f"{where}: verts_cam has dtype {verts_cam.dtype}, expected a float dtype")
    if faces.dtype != torch.int64:
        raise RenderInputError(f"{where}: faces has dtype {faces.dtype}, expected torch.int64")
    if faces.numel() and (int(faces.min()) < 0 or int(faces.max()) >= verts_cam.shape[0]):
        raise RenderInputError(
            f"{where}: faces index range [{int(faces.min())}, {int(faces.max())}] is outside "
            f"[0, {verts_cam.shape[0] - 1}] (the vertex count)"
        )


def to_raster(verts_cam: torch.Tensor, K: torch.Tensor, pixel_center: float = 0.5) -> torch.Tensor:
    """Project camera-space points to raster coordinates (pixel (r, c) spans [c, c+1) x [r, r+1)).

    verts_cam: (V, 3); K: (3, 3). Returns (V, 2) float in verts_cam's dtype, differentiable.
    Points at z <= 0 give meaningless values; callers drop the faces that use them.
    """
    K = K.to(verts_cam)
    z = verts_cam[:, 2:3]
    uv = (verts_cam @ K[:2].T) / z
    return uv + (0.5 - pixel_center)


def _floor_div(n: torch.Tensor, d: torch.Tensor | int) -> torch.Tensor:
    return torch.div(n, d, rounding_mode="floor")


# Reductions over a length-3 last axis as two elementwise ops: amin/amax/all over such a short
# axis are several times slower on CPU than the elementwise kernels.
def _min3(t: torch.Tensor) -> torch.Tensor:
    return torch.minimum(torch.minimum(t[:, 0], t[:, 1]), t[:, 2])


def _max3(t: torch.Tensor) -> torch.Tensor:
    return torch.maximum(torch.maximum(t[:, 0], t[:, 1]), t[:, 2])


def _setup_faces(
    xy: torch.Tensor,
    verts_cam: torch.Tensor,
    faces: torch.Tensor,
    height: int,
    width: int,
    near: float,
    cull_backfaces: bool,
) -> _FaceSetup:
    """xy: (V, 2) raster coords (no grad); verts_cam: (V, 3); faces: (F, 3)."""
    z = verts_cam[:, 2].to(torch.float64)
    fz = take(z, faces)
    fxy = take(xy.to(torch.float64), faces)
    keep = (_min3(fz) > near) & (_max3(torch.maximum(fxy[..., 0].abs(), fxy[..., 1].abs())) < GUARD_BAND_PX)
    fixed = torch.round(torch.where(keep[:, None, None], fxy, 0.0) * SUBPIXEL).to(torch.int64)
    x, y = fixed[..., 0], fixed[..., 1]
    area2 = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (y[:, 1] - y[:, 0]) * (x[:, 2] - x[:, 0])
    keep &= area2 != 0
    if cull_backfaces:
        tri = take(verts_cam.to(torch.float64), faces)
        normal = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        keep &= (normal * tri[:, 0]).sum(1) < 0

    row0 = -_floor_div(HALF_SUBPIXEL - _min3(y), SUBPIXEL)
    row1 = _floor_div(_max3(y) - HALF_SUBPIXEL, SUBPIXEL)
    col0 = -_floor_div(HALF_SUBPIXEL - _min3(x), SUBPIXEL)
    col1 = _floor_div(_max3(x) - HALF_SUBPIXEL, SUBPIXEL)
    row0, row1 = row0.clamp(min=0), row1.clamp(max=height - 1)
    col0, col1 = col0.clamp(min=0), col1.clamp(max=width - 1)
    keep &= (row0 <= row1) & (col0 <= col1)

    kept = keep.nonzero().squeeze(1)
    order = torch.where((take(area2, kept) < 0)[:, None], torch.tensor([0, 2, 1]), torch.tensor([0, 1, 2]))
    x, y = take(x, kept).gather(1, order), take(y, kept).gather(1, order)
    w = (1.0 / take(fz, kept)).gather(1, order)

    dx = x.roll(-1, 1) - x
    dy = y.roll(-1, 1) - y
    top_left = (dy < 0) | ((dy == 0) & (dx > 0))
    # E_i at pixel centre (SUBPIXEL*col + HALF, SUBPIXEL*row + HALF) in fixed point
    a = -SUBPIXEL * dy
    b = SUBPIXEL * dx
    c = dx * (HALF_SUBPIXEL - y) - dy * (HALF_SUBPIXEL - x) - (~top_left).to(torch.int64)

    xf, yf = x.to(torch.float64) / SUBPIXEL, y.to(torch.float64) / SUBPIXEL
    e1x, e1y = xf[:, 1] - xf[:, 0], yf[:, 1] - yf[:, 0]
    e2x, e2y = xf[:, 2] - xf[:, 0], yf[:, 2] - yf[:, 0]
    det = e1x * e2y - e1y * e2x
    dw1, dw2 = w[:, 1] - w[:, 0], w[:, 2] - w[:, 0]
    return _FaceSetup(
        face=kept,
        a=a,
        b=b,
        c=c,
        col0=take(col0, kept),
        col1=take(col1, kept),
        row0=take(row0, kept),
        row1=take(row1, kept),
        x0=xf[:, 0],
        y0=yf[:, 0],
        w0=w[:, 0],
        gx=(dw1 * e2y - dw2 * e1y) / det,
        gy=(dw2 * e1x - dw1 * e2x) / det,
    )


def _row_spans(setup: _FaceSetup, width: int) -> _RowSpans:
    """Intersect every bounding-box row of every face with its three edge half-planes."""
    n_rows = setup.row1 - setup.row0 + 1
    owner = torch.repeat_interleave(torch.arange(setup.face.numel()), n_rows)
    first = torch.cumsum(n_rows, 0) - n_rows
    row = take(setup.row0, owner) + torch.arange(owner.numel()) - take(first, owner)

    a = take(setup.a, owner)
    rest = take(setup.b, owner) * row[:, None] + take(setup.c, owner)
    positive, negative = a > 0, a < 0
    # a*col + rest >= 0  <=>  col >= ceil(-rest/a) for a > 0, col <= floor(rest/-a) for a < 0
    q = _floor_div(rest, torch.where(a == 0, 1, a.abs()))
    lows = torch.where(positive, -q, _I64_MIN)
    highs = torch.where(negative, q, _I64_MAX)
    lo = _max3(lows).maximum(take(setup.col0, owner))
    hi = _min3(highs).minimum(take(setup.col1, owner))
    blocked = _max3((a == 0) & (rest < 0))
    count = torch.where(blocked, 0, (hi - lo + 1).clamp(min=0))

    live = (count > 0).nonzero().squeeze(1)
    owner, row, lo, count = take(owner, live), take(row, live), take(lo, live), take(count, live)
    gx = take(setup.gx, owner)
    inv_start = (
        take(setup.w0, owner)
        + gx * (lo.to(torch.float64) + 0.5 - take(setup.x0, owner))
        + take(setup.gy, owner) * (row.to(torch.float64) + 0.5 - take(setup.y0, owner))
    )
    return _RowSpans(
        face=take(setup.face, owner),
        base=row * width + lo,
        count=count,
        inv_start=inv_start.to(torch.float32),
        inv_step=gx.to(torch.float32),
    )


def _expand(spans: _RowSpans, r0: int, r1: int) -> Coverage:
    """Expand runs r0..r1-1 into (pixel, face, 1/z) triples."""
    count = spans.count[r0:r1]
    total = int(count.sum())
    local = torch.repeat_interleave(torch.arange(r1 - r0), count, output_size=total)
    # in-place updates: these are the largest tensors of a render, and fresh ones cost page faults
    k = torch.arange(total).sub_(take(torch.cumsum(count, 0) - count, local))
    pixel = take(spans.base[r0:r1], local).add_(k)
    inv = take(spans.inv_step[r0:r1], local).mul_(k).add_(take(spans.inv_start[r0:r1], local))
    return Coverage(pixel=pixel, face=take(spans.face[r0:r1], local), inv_depth=inv)


def _coverage_chunks(spans: _RowSpans, chunk_pixels: int) -> Iterator[Coverage]:
    """Whole runs at a time, at most chunk_pixels pairs per chunk unless one run is longer."""
    end = torch.cumsum(spans.count, 0)
    n_spans = spans.count.numel()
    r0 = 0
    while r0 < n_spans:
        limit = int(end[r0] - spans.count[r0]) + chunk_pixels
        r1 = max(int(torch.searchsorted(end, limit, right=True)), r0 + 1)
        yield _expand(spans, r0, r1)
        r0 = r1


def _check_inputs(where: str, verts_cam: torch.Tensor, faces: torch.Tensor, K: torch.Tensor, height: int,
                  width: int, near: float) -> None:
    check_mesh(where, verts_cam, faces)
    check_intrinsics(where, K)
    require_positive_int(where, "height", height)
    require_positive_int(where, "width", width)
    if not near > 0:
        raise RenderInputError(f"{where}: near must be > 0, got {near!r}")


def _spans_for(
    where: str,
    verts_cam: torch.Tensor,
    faces: torch.Tensor,
    K: torch.Tensor,
    height: int,
    width: int,
    near: float,
    cull_backfaces: bool,
    pixel_center: float,
) -> _RowSpans:
    _check_inputs(where, verts_cam, faces, K, height, width, near)
    with torch.no_grad():
        verts = verts_cam.detach()
        xy = to_raster(verts.to(torch.float64), K.detach().to(torch.float64), pixel_center)
        setup = _setup_faces(xy, verts, faces, height, width, near, cull_backfaces)
        return _row_spans(setup, width)


def covered_pixels(
    verts_cam: torch.Tensor,
    faces: torch.Tensor,
    K: torch.Tensor,
    height: int,
    width: int,
    near: float = 0.01,
    *,
    cull_backfaces: bool = False,
    pixel_center: float = 0.5,
) -> Coverage:
    """All (pixel, face) coverage pairs, every depth layer: the rasterizer before its z-test.

    verts_cam: (V, 3); faces: (F, 3) int64; K: (3, 3). Same rules as :func:`rasterize`.
    """
    spans = _spans_for(
        "covered_pixels", verts_cam, faces, K, height, width, near, cull_backfaces, pixel_center
    )
    return _expand(spans, 0, spans.count.numel())


def _nearest_face(
    spans: _RowSpans, height: int, width: int, chunk_pixels: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Z-buffer. Returns pixel (M,) flat indices of covered pixels, ascending, and face (M,)."""
    zbuf = torch.full((height * width,), -1, dtype=torch.int64)
    for chunk in _coverage_chunks(spans, chunk_pixels):
        # positive float32 bit patterns order like the floats: larger 1/z = nearer = larger key
        inv = chunk.inv_depth.clamp_(min=torch.finfo(torch.float32).tiny)
        key = (
            inv.view(torch.int32).to(torch.int64).bitwise_left_shift_(32).bitwise_or_(_FACE_MASK - chunk.face)
        )
        zbuf.scatter_reduce_(0, chunk.pixel, key, reduce="amax")
    pixel = (zbuf >= 0).nonzero().squeeze(1)
    return pixel, _FACE_MASK - (take(zbuf, pixel) & 0xFFFFFFFF)


def visible_faces(
    where: str,
    verts_cam: torch.Tensor,
    faces: torch.Tensor,
    K: torch.Tensor,
    height: int,
    width: int,
    near: float,
    cull_backfaces: bool,
    pixel_center: float,
    chunk_pixels: int = DEFAULT_CHUNK_PIXELS,
    compiled: bool | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The rasterizer without its barycentrics: covered pixels (M,) ascending and their nearest face (M,).

    Arguments as in :func:`rasterize`; `where` names the caller in error messages. compiled: use the
    numba search of tracking/render/zbuffer.py (identical results, several times faster); None = when
    numba is installed, False = this module's tensor code (the reference).
    """
    require_positive_int(where, "chunk_pixels", chunk_pixels)
    if compiled is None:
        compiled = zbuffer.available()
    if not compiled:
        spans = _spans_for(where, verts_cam, faces, K, height, width, near, cull_backfaces, pixel_center)
        return _nearest_face(spans, height, width, chunk_pixels)
    _check_inputs(where, verts_cam, faces, K, height, width, near)
    with torch.no_grad():
        verts = verts_cam.detach().to(torch.float64)
        xy = to_raster(verts, K.detach().to(torch.float64), pixel_center)
        pixel, face = zbuffer.nearest_face(xy.numpy(), verts.numpy(), faces.numpy(), height, width, near,
                                           cull_backfaces)
    return torch.from_numpy(pixel), torch.from_numpy(face)


def perspective_planes(
    verts_cam: torch.Tensor, faces: torch.Tensor, K: torch.Tensor, pixel_center: float
) -> torch.Tensor:
    """Per face, the affine functions q_i = lambda_i / z_i of raster position p - v0.

    lambda_i are the screen-space barycentrics. Returns (F, 11): x0, y0, then for i = 0..2 the
    constant, x and y coefficients of q_i. sum_i q_i = 1/z, and q_i / sum q are the
    perspective-correct barycentrics.
    """
    xy = take(to_raster(verts_cam, K, pixel_center), faces)
    rel = xy - xy[:, :1]
    a, b = rel.roll(-1, 1), rel.roll(-2, 1)
    # cross(a - p, b - p) = cross(a, b) + p.x (a.y - b.y) + p.y (b.x - a.x): twice the area of
    # (p, v_{i+1}, v_{i+2}), the unnormalised screen weight of vertex i
    const = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    denom = const.sum(1, keepdim=True) * take(verts_cam[:, 2], faces)
    # A face of zero screen area (collapsed, e.g. a closed mouth slit, or seen exactly edge-on) covers no
    # pixel centre, but the backward pass still multiplies its zero gradient by 1 / denom, and 0 * inf is
    # NaN for every vertex of the mesh: such faces get a zero plane instead.
    usable = denom != 0
    scale = torch.where(usable, 1.0 / torch.where(usable, denom, torch.ones_like(denom)), torch.zeros_like(denom))
    coef = torch.stack([const, a[..., 1] - b[..., 1], b[..., 0] - a[..., 0]], 2) * scale[..., None]
    return torch.cat([xy[:, 0], coef.reshape(-1, 9)], 1)


def barycentrics(
    verts_cam: torch.Tensor,
    faces: torch.Tensor,
    K: torch.Tensor,
    pixel: torch.Tensor,
    face: torch.Tensor,
    width: int,
    pixel_center: float = 0.5,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Perspective-correct barycentrics and depth of pixel centres on given faces.

    verts_cam: (V, 3); faces: (F, 3) int64; K: (3, 3); pixel: (M,) int64 flat pixel indices
    row * width + column; face: (M,) int64 face index per pixel. Returns bary (M, 3) and
    depth (M,) in verts_cam's dtype, differentiable in verts_cam (and K) with the faces fixed.
    """
    require_shape("barycentrics", "pixel", pixel, (None,))
    require_shape("barycentrics", "face", face, (pixel.shape[0],))
    planes = perspective_planes(verts_cam, faces, K, pixel_center)
    # chunks bound the (chunk, 11) gathered plane table, the largest temporary here
    parts = [
        _barycentrics_chunk(
            planes, pixel[start : start + _BARY_CHUNK], face[start : start + _BARY_CHUNK], width
        )
        for start in range(0, max(pixel.numel(), 1), _BARY_CHUNK)
    ]
    return torch.cat([b for b, _ in parts]), torch.cat([d for _, d in parts])


def _barycentrics_chunk(
    planes: torch.Tensor, pixel: torch.Tensor, face: torch.Tensor, width: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """planes: (F, 11) from perspective_planes; pixel, face: (N,). Returns (N, 3), (N,)."""
    plane = take(planes, face)
    px = (pixel % width).to(planes.dtype) + 0.5 - plane[:, 0]
    py = torch.div(pixel, width, rounding_mode="floor").to(planes.dtype) + 0.5 - plane[:, 1]
    coef = plane[:, 2:].reshape(-1, 3, 3)
    q = coef[..., 0] + coef[..., 1] * px[:, None] + coef[..., 2] * py[:, None]
    inv_depth = q[:, 0] + q[:, 1] + q[:, 2]
    return q / inv_depth[:, None], 1.0 / inv_depth


def rasterize(
    verts_cam: torch.Tensor,
    faces: torch.Tensor,
    K: torch.Tensor,
    height: int,
    width: int,
    near: float = 0.01,
    *,
    cull_backfaces: bool = False,
    pixel_center: float = 0.5,
    chunk_pixels: int = DEFAULT_CHUNK_PIXELS,
) -> Fragments:
    """Rasterize a triangle mesh: nearest face, perspective-correct barycentrics and depth per pixel.

    verts_cam: (V, 3) float camera-space vertices (OpenCV, metres); faces: (F, 3) int64;
    K: (3, 3) intrinsics; height, width: image size in pixels. near: faces with a vertex at
    z <= near are dropped. cull_backfaces: drop faces whose right-hand-rule normal
    (v1 - v0) x (v2 - v0) points away from the camera. pixel_center: image coordinate of pixel
    (0, 0)'s centre (see the module docstring). chunk_pixels: coverage pairs held at once.
    """
    pixel, face = visible_faces(
        "rasterize", verts_cam, faces, K, height, width, near, cull_backfaces, pixel_center, chunk_pixels
    )
    bary, depth = barycentrics(verts_cam, faces, K, pixel, face, width, pixel_center)
    return Fragments(height, width, pixel, face, bary, depth)
