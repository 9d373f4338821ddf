"""Tests for tracking.render.differentiable: soft silhouette, its gradients, attributes, backends."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from tracking.render import (
    BackendUnavailableError,
    RenderInputError,
    clip_from_camera,
    nearest_edge,
    nvdiffrast_missing,
    rasterize,
    render,
    zbuffer,
)

SIGMA, BAND = 0.7, 3.0
NVDIFFRAST_MISSING = nvdiffrast_missing()


def curve(signed: torch.Tensor, sigma: float = SIGMA, band: float = BAND) -> torch.Tensor:
    """The documented alpha of a band pixel at signed distance `signed` (pixels, + inside)."""
    floor = 1.0 / (1.0 + math.exp(band / sigma))
    return ((torch.sigmoid(signed / sigma) - floor) / (1.0 - 2.0 * floor)).clamp(0.0, 1.0)


def intrinsics(f: float, width: int, height: int, dtype=torch.float64) -> torch.Tensor:
    return torch.tensor([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]], dtype=dtype)


def uv_sphere(n_lat: int = 16, n_lon: int = 24, dtype=torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit sphere, (V, 3) vertices and (F, 3) faces wound outwards (right-hand rule)."""
    theta = torch.arange(1, n_lat, dtype=dtype) * math.pi / n_lat
    phi = torch.arange(n_lon, dtype=dtype) * 2 * math.pi / n_lon
    t, p = torch.meshgrid(theta, phi, indexing="ij")
    ring = torch.stack([t.sin() * p.cos(), t.sin() * p.sin(), t.cos()], -1).reshape(-1, 3)
    poles = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]], dtype=dtype)
    verts = torch.cat([poles[:1], ring, poles[1:]])
    south = verts.shape[0] - 1
    faces = []
    for j in range(n_lon):
        k = (j + 1) % n_lon
        faces.append([0, 1 + j, 1 + k])
        for i in range(n_lat - 2):
            a, b = 1 + i * n_lon + j, 1 + i * n_lon + k
            c, d = a + n_lon, b + n_lon
            faces += [[a, c, d], [a, d, b]]
        last = 1 + (n_lat - 2) * n_lon
        faces.append([last + j, south, last + k])
    return verts, torch.tensor(faces)


def sphere_in_view(radius_px: float, width: int, height: int, dtype=torch.float64):
    """A sphere of about `radius_px` pixels' radius in the image centre, camera f = 100 px."""
    verts, faces = uv_sphere(dtype=dtype)
    depth = 3.0
    scale = radius_px * depth / 100.0
    verts_cam = verts * scale + torch.tensor([0.013, -0.021, depth], dtype=dtype)
    return verts_cam, faces, intrinsics(100.0, width, height, dtype)


def shift_px(verts_cam: torch.Tensor, K: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    """Translate so the mesh centre moves by `shift` (2,) pixels in the image (fronto-parallel)."""
    depth = verts_cam[:, 2].mean().detach()
    offset = torch.cat([shift * depth / K[0, 0], shift.new_zeros(1)])
    return verts_cam + offset


def pixels_within(mask: torch.Tensor, radius: int) -> torch.Tensor:
    """(H, W) bool: a pixel of `mask` lies within `radius` rows / columns."""
    image = mask.to(torch.float32)[None, None]
    return F.max_pool2d(image, 2 * radius + 1, stride=1, padding=radius)[0, 0] > 0.5


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Run on one thread: on a shared two-core machine a second OpenMP thread waiting for a busy
    core makes each of the renderer's many small ops stall, which says nothing about the code."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def head_mesh() -> tuple[torch.Tensor, torch.Tensor]:
    """The synthetic head seen from the front at 0.6 m, OpenCV camera space (float32)."""
    from synth.head import build_head

    assets = build_head(0).assets
    v = torch.tensor(assets.v_template, dtype=torch.float32)
    # FLAME axes (y up, z out of the face) to a camera looking at the face: diag(1, -1, -1)
    verts_cam = torch.stack([v[:, 0], -v[:, 1], 0.6 - v[:, 2]], 1)
    return verts_cam, torch.tensor(assets.f, dtype=torch.int64)


# ----------------------------------------------------------------------------- torch backend: alpha


def test_alpha_equals_hard_mask_beyond_the_band_and_is_soft_on_it():
    verts, faces, K = sphere_in_view(14.0, 48, 40)
    out = render(verts, faces, K, 40, 48, backend="torch")
    hard = rasterize(verts, faces, K, 40, 48, pixel_center=0.0)
    assert torch.equal(out.mask, hard.mask)
    assert torch.equal(out.face, hard.face_id)
    reach = math.ceil(BAND) + 1
    far = ~(pixels_within(out.mask, reach) & pixels_within(~out.mask, reach))
    assert torch.equal(out.alpha[far], out.mask[far].to(out.alpha.dtype))
    # the sign of the distance follows the hard coverage, so alpha sides with the mask
    assert bool((out.alpha[out.mask] >= 0.5).all()) and bool((out.alpha[~out.mask] <= 0.5).all())
    soft = (out.alpha > 0.02) & (out.alpha < 0.98)
    assert int(soft.sum()) > 2 * math.pi * 14 * 2  # a ring several pixels wide around the disc
    assert float(out.alpha.min()) >= 0.0 and float(out.alpha.max()) <= 1.0


def test_alpha_is_the_curve_of_the_signed_distance_to_a_square():
    # K = I and z = 1 put vertices at image coordinates; the diagonal is an interior edge
    lo, hi = torch.tensor([6.3, 5.8], dtype=torch.float64), torch.tensor([25.6, 21.2], dtype=torch.float64)
    corners = torch.stack([lo, torch.stack([hi[0], lo[1]]), hi, torch.stack([lo[0], hi[1]])])
    verts = torch.cat([corners, torch.ones(4, 1, dtype=torch.float64)], 1)
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
    out = render(verts, faces, torch.eye(3, dtype=torch.float64), 28, 32, backend="torch")
    rows, cols = torch.meshgrid(torch.arange(28.0), torch.arange(32.0), indexing="ij")
    p = torch.stack([cols, rows], -1).to(torch.float64)
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    q = (p - centre).abs() - half
    outside = q.clamp(min=0).norm(dim=-1)
    inside = (-q.max(-1).values).clamp(min=0)
    expected = curve(torch.where(outside > 0, -outside, inside))
    assert torch.allclose(out.alpha, expected, atol=1e-9)
    assert bool((out.alpha[10:18, 12:20] == 1).all())  # along the diagonal, far from the sides


def test_alpha_is_continuous_under_sub_pixel_motion():
    verts, faces, K = sphere_in_view(12.0, 40, 40)
    step = 0.05
    bound = step / (4 * SIGMA * (1 - 2 / (1 + math.exp(BAND / SIGMA)))) + 1e-2
    previous = render(verts, faces, K, 40, 40, backend="torch").alpha
    worst = 0.0
    for i in range(1, 21):
        moved = shift_px(verts, K, torch.tensor([step * i, 0.6 * step * i], dtype=torch.float64))
        alpha = render(moved, faces, K, 40, 40, backend="torch").alpha
        worst = max(worst, float((alpha - previous).abs().max()))
        previous = alpha
    # a hard pixel flip would change alpha by about 1; the curve's slope bounds a smooth change
    assert worst <= bound


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_translation_gradient_matches_finite_difference(axis):
    verts, faces, K = sphere_in_view(11.0, 36, 34)
    rows, cols = torch.meshgrid(torch.arange(34.0), torch.arange(36.0), indexing="ij")
    weight = (1.0 + 0.5 * torch.cos(cols / 5.0) * torch.sin(rows / 7.0)).to(torch.float64)

    def objective(t: torch.Tensor) -> torch.Tensor:
        offset = torch.zeros(3, dtype=torch.float64).index_put((torch.tensor([axis]),), t)
        return (render(verts + offset, faces, K, 34, 36, backend="torch").alpha * weight).sum()

    t = torch.zeros(1, dtype=torch.float64, requires_grad=True)
    objective(t).backward()
    # 0.02 px of motion (x, y: 0.02 * z / f; z: a 0.02 px change of the radius)
    h = 0.02 * 3.0 / 100.0 if axis < 2 else 0.02 * 3.0 / 11.0
    with torch.no_grad():
        step = torch.tensor([h], dtype=torch.float64)
        numeric = (objective(step) - objective(-step)) / (2 * h)
    assert abs(float(numeric)) > 1.0
    assert float(t.grad) == pytest.approx(float(numeric), rel=0.02)


def test_silhouette_fit_moves_an_offset_sphere_back_to_the_target():
    verts, faces, K = sphere_in_view(9.0, 32, 32, dtype=torch.float32)
    target = render(verts, faces, K, 32, 32, backend="torch").alpha
    start = torch.tensor([2.5, -1.8])
    shift = start.clone().requires_grad_(True)
    # normalised gradient steps of a decaying length (0.5 px, then x 0.9 per step: 5 px in all)
    step = 0.5
    for _ in range(40):
        alpha = render(shift_px(verts, K, shift), faces, K, 32, 32, backend="torch").alpha
        (grad,) = torch.autograd.grad((alpha - target).abs().sum(), shift)
        with torch.no_grad():
            shift -= step * grad / grad.norm().clamp(min=1e-12)
        step *= 0.9
    assert float(start.norm()) > 3.0
    assert float(shift.detach().norm()) < 0.2


def test_a_view_that_loses_the_mesh_still_backpropagates_zeros():
    verts, faces, K = sphere_in_view(8.0, 24, 24)
    away = (verts + torch.tensor([5.0, 0.0, 0.0], dtype=torch.float64)).requires_grad_(True)
    out = render(away, faces, K, 24, 24, backend="torch")
    assert not bool(out.mask.any()) and float(out.alpha.detach().abs().sum()) == 0.0
    out.alpha.sum().backward()
    assert float(away.grad.abs().sum()) == 0.0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_a_collapsed_face_keeps_every_gradient_finite(dtype):
    """A face whose vertices coincide on screen (a closed mouth slit) covers no pixel; its plane's 1 / area
    must not turn the zero gradient it receives into NaN for the whole mesh (0 * inf)."""
    verts, faces, K = sphere_in_view(8.0, 32, 32, dtype)
    v = verts.clone()
    v = torch.cat([v, v[faces[5, 0]][None].repeat(2, 1)])  # two more copies of one vertex
    n = verts.shape[0]
    collapsed = torch.tensor([[faces[5, 0].item(), n, n + 1]])
    v = v.requires_grad_(True)
    attributes = torch.ones(v.shape[0], 1, dtype=dtype)
    out = render(v, torch.cat([faces, collapsed]), K, 32, 32, attributes=attributes, backend="torch")
    (out.alpha.sum() + out.attributes.sum()).backward()
    assert bool(torch.isfinite(v.grad).all()) and float(v.grad.abs().sum()) > 0.0


def test_no_grey_seam_inside_the_head_where_the_jaw_meets_the_neck(head_mesh):
    verts, faces = head_mesh
    K = intrinsics(450.0, 320, 220, torch.float32)
    out = render(verts, faces, K, 220, 320, backend="torch")
    deep = out.mask & ~pixels_within(~out.mask, 2)
    # 3+ rows / columns from any uncovered pixel is well over a pixel from the coverage's edge; a
    # contour seen over the neck would put alpha near 0.5 there
    assert float(out.alpha[deep].min()) >= float(curve(torch.tensor(1.0)))
    reach = math.ceil(BAND) + 1
    far = ~(pixels_within(out.mask, reach) & pixels_within(~out.mask, reach))
    assert torch.equal(out.alpha[far], out.mask[far].to(out.alpha.dtype))


@pytest.mark.skipif(not nearest_edge.available() or not zbuffer.available(), reason="numba is not installed")
@pytest.mark.parametrize("turn_deg", [0.0, 35.0, 80.0])
def test_compiled_searches_give_the_tensor_codes_alpha_and_gradients(head_mesh, monkeypatch, turn_deg):
    """The head turned until the jaw, an ear and the neck make contours over the surface behind them, at a
    sub-pixel offset: the numba searches (visibility, nearest edge) change neither alpha nor its gradient."""
    verts, faces = head_mesh
    a = math.radians(turn_deg)
    centre = torch.tensor([0.0, 0.0, 0.6])
    R = torch.tensor([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])
    turned = (verts - centre) @ R.T + centre + torch.tensor([0.0013, -0.0007, 0.0])
    K = intrinsics(450.0, 320, 220, torch.float32)

    def alpha_and_grad() -> tuple[torch.Tensor, torch.Tensor]:
        v = turned.clone().requires_grad_(True)
        out = render(v, faces, K, 220, 320, backend="torch")
        (out.alpha * torch.linspace(0.0, 1.0, 320)).sum().backward()
        return out.alpha.detach(), v.grad

    fast = alpha_and_grad()
    monkeypatch.setattr(nearest_edge, "available", lambda: False)
    monkeypatch.setattr(zbuffer, "available", lambda: False)
    reference = alpha_and_grad()
    soft = (reference[0] > 0.02) & (reference[0] < 0.98)
    assert int(soft.sum()) > 500
    assert torch.equal(fast[0], reference[0]) and torch.equal(fast[1], reference[1])


# ----------------------------------------------------------------------------- attributes, depth


def test_attributes_reproduce_a_linear_function_of_position_exactly():
    verts, faces, K = sphere_in_view(15.0, 44, 40)
    M = torch.tensor(
        [[0.3, -1.2, 2.0, 0.1], [1.1, 0.4, -0.7, 0.9], [-0.5, 0.8, 0.2, 1.7]], dtype=torch.float64
    )
    offset = torch.tensor([0.2, -0.4, 1.0, 0.05], dtype=torch.float64)
    out = render(verts, faces, K, 40, 44, attributes=verts @ M + offset, backend="torch")
    rows, cols = out.mask.nonzero(as_tuple=True)
    # the surface point at a pixel centre (u, v) = (column, row) is depth * K^-1 (u, v, 1)
    rays = torch.stack([cols, rows, torch.ones_like(cols)], 1).to(torch.float64) @ torch.linalg.inv(K).T
    points = rays * out.depth[rows, cols][:, None]
    assert torch.allclose(out.attributes[rows, cols], points @ M + offset, atol=1e-10)
    assert bool((out.attributes[~out.mask] == 0).all())
    assert bool(torch.isinf(out.depth[~out.mask]).all()) and bool((out.face[~out.mask] == -1).all())


def test_attribute_gradients_reach_vertices_and_attribute_values():
    verts = torch.tensor([[-0.31, -0.27, 1.0], [0.36, -0.22, 1.3], [-0.05, 0.33, 0.9]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2]])
    K = torch.tensor([[40.0, 0.0, 15.3], [0.0, 40.0, 14.1], [0.0, 0.0, 1.0]], dtype=torch.float64)
    colours = torch.tensor([[1.0, 0.2], [0.3, 0.8], [0.5, -0.4]], dtype=torch.float64)

    def image(v: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        return render(v, faces, K, 30, 32, attributes=c, backend="torch").attributes

    assert torch.autograd.gradcheck(
        image, (verts.requires_grad_(), colours.requires_grad_()), eps=1e-7, atol=1e-6, fast_mode=True
    )


# ----------------------------------------------------------------------------- speed


def test_head_forward_backward_at_640x440_reaches_every_visible_vertex(head_mesh):
    """The tracker's unit of work at full rig resolution (its speed is in `make bench`, bench_render)."""
    verts, faces = head_mesh
    K = intrinsics(900.0, 640, 440, torch.float32)
    colours = torch.rand(verts.shape[0], 3, generator=torch.Generator().manual_seed(0))
    x = verts.clone().requires_grad_(True)
    out = render(x, faces, K, 440, 640, attributes=colours, backend="torch")
    (out.alpha.sum() + out.attributes.sum()).backward()
    assert bool(torch.isfinite(x.grad).all())
    seen = torch.unique(faces[out.face[out.mask]])
    moved = x.grad.abs().sum(1) > 0
    assert bool(moved[seen].float().mean() > 0.99) and int(out.mask.sum()) > 20000


# ----------------------------------------------------------------------------- inputs and backends


def _triangle():
    verts = torch.tensor([[0.0, 0.0, 1.0], [0.2, 0.0, 1.0], [0.0, 0.2, 1.0]])
    return verts, torch.tensor([[0, 1, 2]]), intrinsics(50.0, 16, 16, torch.float32)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda v, f, K: (v[:, :2], f, K, {}), r"verts_cam has shape \(3, 2\), expected \(\*, 3\)"),
        (lambda v, f, K: (v.long(), f, K, {}), "verts_cam has dtype torch.int64"),
        (lambda v, f, K: (v, f[:, :2], K, {}), r"faces has shape \(1, 2\), expected \(\*, 3\)"),
        (lambda v, f, K: (v, f.int(), K, {}), "faces has dtype torch.int32"),
        (lambda v, f, K: (v, f + 5, K, {}), "outside"),
        (lambda v, f, K: (v, f, K[:2], {}), r"K has shape \(2, 3\), expected \(3, 3\)"),
        (lambda v, f, K: (v, f, torch.ones(3, 4), {}), r"K has shape \(3, 4\)"),
        (lambda v, f, K: (v, f, K * 2, {}), "K last row"),
        (
            lambda v, f, K: (v, f, K, {"attributes": torch.ones(4, 2)}),
            r"attributes has shape \(4, 2\), expected \(3, \*\)",
        ),
        (lambda v, f, K: (v, f, K, {"attributes": torch.ones(3)}), "attributes has shape"),
        (lambda v, f, K: (v, f, K, {"sigma_px": 0.0}), "sigma_px must be a number > 0"),
        (lambda v, f, K: (v, f, K, {"band_px": -1}), "band_px must be a number > 0"),
        (lambda v, f, K: (v, f, K, {"backend": "opengl"}), "backend is 'opengl', expected one of"),
    ],
)
def test_bad_input_is_rejected_with_a_clear_message(change, message):
    verts, faces, K, kwargs = change(*_triangle())
    with pytest.raises(RenderInputError, match=message):
        render(verts, faces, K, 16, 16, **kwargs)


def test_bad_image_size_is_rejected():
    verts, faces, K = _triangle()
    with pytest.raises(RenderInputError, match="height must be an integer >= 1"):
        render(verts, faces, K, 0, 16)


@pytest.mark.skipif(NVDIFFRAST_MISSING is None, reason="nvdiffrast and CUDA are available here")
def test_asking_for_missing_nvdiffrast_says_what_is_missing():
    verts, faces, K = _triangle()
    with pytest.raises(BackendUnavailableError, match="backend 'nvdiffrast' cannot run: .*(nvdiffrast|CUDA)"):
        render(verts, faces, K, 16, 16, backend="nvdiffrast")
    auto = render(verts, faces, K, 16, 16, backend="auto")
    explicit = render(verts, faces, K, 16, 16, backend="torch")
    assert torch.equal(auto.alpha, explicit.alpha) and torch.equal(auto.face, explicit.face)


def test_clip_matrix_maps_pixel_centres_to_nvdiffrast_ndc():
    K = torch.tensor([[420.0, 1.5, 151.2], [0.0, 410.0, 103.7], [0.0, 0.0, 1.0]], dtype=torch.float64)
    width, height, near, far = 320, 220, 0.01, 5.0
    clip = clip_from_camera(K, height, width, near, far)
    gen = torch.Generator().manual_seed(3)
    unit = torch.rand(50, 3, generator=gen, dtype=torch.float64)
    points = unit * torch.tensor([0.4, 0.3, 2.0]) + torch.tensor([-0.2, -0.15, 0.5])
    projected = torch.cat([points, torch.ones(50, 1, dtype=torch.float64)], 1) @ clip.T
    ndc = projected[:, :3] / projected[:, 3:]
    uv = points @ K.T
    uv = uv[:, :2] / uv[:, 2:]
    # nvdiffrast's pixel (row r, column c) is centred on NDC ((2c+1)/W - 1, (2r+1)/H - 1), row 0 first
    assert torch.allclose((ndc[:, 0] + 1) * width / 2 - 0.5, uv[:, 0], atol=1e-9)
    assert torch.allclose((ndc[:, 1] + 1) * height / 2 - 0.5, uv[:, 1], atol=1e-9)
    assert torch.allclose(projected[:, 3], points[:, 2])
    ends = torch.tensor([[0.0, 0.0, near, 1.0], [0.0, 0.0, far, 1.0]], dtype=torch.float64) @ clip.T
    assert torch.allclose(ends[:, 2] / ends[:, 3], torch.tensor([-1.0, 1.0], dtype=torch.float64))


@pytest.mark.skipif(
    NVDIFFRAST_MISSING is not None, reason=f"nvdiffrast backend unavailable: {NVDIFFRAST_MISSING}"
)
def test_nvdiffrast_and_torch_backends_agree(head_mesh):
    verts, faces = head_mesh
    K = intrinsics(450.0, 320, 220, torch.float32)
    colours = torch.rand(verts.shape[0], 3, generator=torch.Generator().manual_seed(1))
    attributes = torch.cat([verts, colours], 1)
    mine = verts.clone().requires_grad_(True)
    ours = render(mine, faces, K, 220, 320, attributes=attributes, backend="torch")
    x = verts.cuda().requires_grad_(True)
    theirs = render(x, faces.cuda(), K.cuda(), 220, 320, attributes=attributes.cuda(), backend="nvdiffrast")
    mask = theirs.mask.cpu()
    iou = float((mask & ours.mask).sum()) / float((mask | ours.mask).sum())
    assert iou > 0.995
    # both alphas leave the mask only near the silhouette (theirs in the straddling pixel pairs,
    # ours over the band) and both keep the covered area, since sigmoid(d) - 1/2 is odd in d
    alpha, our_alpha = theirs.alpha.detach().cpu(), ours.alpha.detach()
    assert float((alpha - our_alpha).abs().mean()) < 0.015
    assert float(alpha.sum()) == pytest.approx(float(our_alpha.sum()), rel=0.01)
    same = (theirs.face.cpu() == ours.face) & ours.mask
    assert float(same.sum()) / float(ours.mask.sum()) > 0.97
    assert torch.allclose(theirs.attributes.detach().cpu()[same], ours.attributes.detach()[same], atol=2e-4)
    assert torch.allclose(theirs.depth.detach().cpu()[same], ours.depth.detach()[same], atol=1e-4)
    assert bool(torch.isinf(theirs.depth.detach().cpu()[~mask]).all())
    # a weighted silhouette loss moves the whole head the same way through either backend
    rows, cols = torch.meshgrid(torch.arange(220.0), torch.arange(320.0), indexing="ij")
    weight = 1.0 + cols / 320.0 + 2.0 * rows / 220.0
    (ours.alpha * weight).sum().backward()
    (theirs.alpha * weight.cuda()).sum().backward()
    assert bool(torch.isfinite(x.grad).all())
    translation_ours, translation_theirs = mine.grad.sum(0), x.grad.cpu().sum(0)
    assert torch.allclose(translation_theirs[:2], translation_ours[:2], rtol=0.15)
