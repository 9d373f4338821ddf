"""Tests for tracking.render.rasterize: coverage, fill rule, depth, barycentrics, conventions."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from tracking.render import RenderInputError, covered_pixels, rasterize, zbuffer
from tracking.render.rasterize import barycentrics, visible_faces
from tracking.render.reference import rasterize_reference

EYE = torch.eye(3, dtype=torch.float64)


def on_screen(xy: torch.Tensor, z: torch.Tensor | float = 1.0) -> torch.Tensor:
    """Camera-space points that project through K = I to raster coords xy (N, 2) at depth z."""
    z = torch.as_tensor(z, dtype=torch.float64).expand(xy.shape[0])
    return torch.stack([xy[:, 0] * z, xy[:, 1] * z, z], 1)


def coverage_count(verts, faces, height, width, K=EYE, **kw) -> torch.Tensor:
    cov = covered_pixels(verts, faces, K, height, width, **kw)
    return torch.bincount(cov.pixel, minlength=height * width).reshape(height, width)


def tri_area(p: torch.Tensor) -> float:
    d1, d2 = p[1] - p[0], p[2] - p[0]
    return abs(float(d1[0] * d2[1] - d1[1] * d2[0])) / 2


def grid_mesh(n: int, spacing: float, origin: float, jitter: float, gen: torch.Generator):
    """(n+1)^2 vertices on a jittered grid, 2 n^2 faces with mixed diagonals and windings."""
    ij = torch.stack(torch.meshgrid(torch.arange(n + 1), torch.arange(n + 1), indexing="ij"), -1)
    xy = origin + spacing * ij.reshape(-1, 2).to(torch.float64)
    inner = ((ij[..., 0] > 0) & (ij[..., 0] < n) & (ij[..., 1] > 0) & (ij[..., 1] < n)).reshape(-1)
    xy[inner] += (torch.rand(int(inner.sum()), 2, generator=gen, dtype=torch.float64) - 0.5) * jitter
    faces = []
    for i in range(n):
        for j in range(n):
            a, b, c, d = (
                i * (n + 1) + j,
                i * (n + 1) + j + 1,
                (i + 1) * (n + 1) + j,
                (i + 1) * (n + 1) + j + 1,
            )
            quad = [[a, b, d], [a, d, c]] if (i + j) % 2 else [[a, b, c], [b, d, c]]
            faces += [t if (i * n + j) % 3 else t[::-1] for t in quad]
    return xy, torch.tensor(faces)


def test_single_triangle_count_matches_area():
    gen = torch.Generator().manual_seed(1)
    errors = []
    for _ in range(30):
        p = torch.rand(3, 2, generator=gen, dtype=torch.float64) * 90 + 5
        count = int(coverage_count(on_screen(p), torch.tensor([[0, 1, 2]]), 100, 100).sum())
        perimeter = float((p - p.roll(1, 0)).norm(dim=1).sum())
        assert abs(count - tri_area(p)) <= 0.25 * perimeter + 1
        errors.append(count - tri_area(p))
    assert abs(sum(errors) / len(errors)) < 1.0


def test_quad_split_through_pixel_centres_covers_each_pixel_once():
    # corners and the diagonal pass exactly through pixel centres: only the fill rule decides
    p = torch.tensor([[2.5, 3.5], [12.5, 3.5], [12.5, 13.5], [2.5, 13.5]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
    count = coverage_count(on_screen(p), faces, 20, 20)
    assert int(count.max()) == 1
    assert int(count.sum()) == 100  # a 10 x 10 square of pixel centres, half-open on two sides
    only_first = coverage_count(on_screen(p), faces[:1], 20, 20)
    only_second = coverage_count(on_screen(p), faces[1:], 20, 20)
    assert torch.equal(only_first + only_second, count)


@pytest.mark.parametrize("snap_to_centres", [False, True])
def test_shared_edges_have_no_cracks_or_double_coverage(snap_to_centres):
    gen = torch.Generator().manual_seed(7)
    xy, faces = grid_mesh(8, 8.0, 4.0, 3.0, gen)
    if snap_to_centres:
        xy = torch.floor(xy) + 0.5
    assert sum(tri_area(xy[f]) for f in faces) == pytest.approx(64.0**2)  # no folded faces
    count = coverage_count(on_screen(xy), faces, 72, 72)
    assert int(count.max()) == 1
    # every pixel centre strictly inside the outer square [4, 68] is covered
    centres = torch.arange(72, dtype=torch.float64) + 0.5
    inside = ((centres > 4) & (centres < 68))[:, None] & ((centres > 4) & (centres < 68))[None, :]
    assert bool((count[inside] == 1).all())


def test_fan_around_vertex_on_pixel_centre_covers_it_once():
    centre = torch.tensor([[10.5, 10.5]], dtype=torch.float64)
    angles = torch.arange(7, dtype=torch.float64) * (2 * math.pi / 7)
    ring = centre + 6 * torch.stack([angles.cos(), angles.sin()], 1)
    xy = torch.cat([centre, ring])
    faces = torch.tensor([[0, 1 + i, 1 + (i + 1) % 7] for i in range(7)])
    count = coverage_count(on_screen(xy), faces, 21, 21)
    assert int(count[10, 10]) == 1
    assert int(count.max()) == 1


def cube_mesh() -> tuple[np.ndarray, torch.Tensor]:
    corners = (
        np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64) * 0.05
    )
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    faces = torch.tensor([t for q in quads for t in ([q[0], q[1], q[2]], [q[0], q[2], q[3]])])
    return corners, faces


@pytest.mark.parametrize("pixel_center", [0.5, 0.0])
def test_cube_silhouette_bbox_matches_cv2_project_points(pixel_center):
    corners, faces = cube_mesh()
    rvec = np.array([0.3, -0.6, 0.2])
    tvec = np.array([0.01, -0.02, 0.4])
    K = np.array([[500.0, 0, 161.3], [0, 480.0, 118.7], [0, 0, 1]])
    projected = cv2.projectPoints(corners, rvec, tvec, K, None)[0].reshape(-1, 2)
    R = cv2.Rodrigues(rvec)[0]
    verts = torch.from_numpy(corners @ R.T + tvec)
    frags = rasterize(verts, faces, torch.from_numpy(K), 240, 320, pixel_center=pixel_center)
    rows, cols = frags.mask.nonzero(as_tuple=True)
    # pixel c has its centre at image coordinate c + pixel_center; a pixel centre can miss a
    # sharp silhouette corner by a little over a pixel
    assert abs(float(cols.min()) + pixel_center - projected[:, 0].min()) <= 1.5
    assert abs(float(cols.max()) + pixel_center - projected[:, 0].max()) <= 1.5
    assert abs(float(rows.min()) + pixel_center - projected[:, 1].min()) <= 1.5
    assert abs(float(rows.max()) + pixel_center - projected[:, 1].max()) <= 1.5
    hull = cv2.convexHull(projected.astype(np.float32))
    for r in range(0, 240, 7):
        for c in range(0, 320, 7):
            distance = cv2.pointPolygonTest(hull, (c + pixel_center, r + pixel_center), True)
            if abs(distance) > 1.0:
                assert bool(frags.mask[r, c]) == (distance > 0)


def test_cube_back_face_culling_keeps_silhouette_and_front_faces():
    corners, faces = cube_mesh()
    R = cv2.Rodrigues(np.array([0.4, 0.5, 0.1]))[0]
    verts = torch.from_numpy(corners @ R.T + np.array([0.0, 0.0, 0.3]))
    K = torch.tensor([[400.0, 0, 80], [0, 400.0, 60], [0, 0, 1]], dtype=torch.float64)
    full = rasterize(verts, faces, K, 120, 160)
    culled = rasterize(verts, faces, K, 120, 160, cull_backfaces=True)
    assert torch.equal(full.face_id, culled.face_id)
    tri = verts[faces]
    normals = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    front = (normals * tri[:, 0]).sum(1) < 0
    assert bool(front[culled.face].all())
    back_only = rasterize(verts, faces[~front], K, 120, 160, cull_backfaces=True)
    assert back_only.pixel.numel() == 0


@pytest.mark.parametrize("near_first", [True, False])
def test_nearer_face_wins_regardless_of_order(near_first):
    big = torch.tensor([[2.0, 2.0], [30.0, 3.0], [4.0, 29.0]], dtype=torch.float64)
    small = torch.tensor([[8.0, 8.0], [20.0, 9.0], [9.0, 20.0]], dtype=torch.float64)
    far, near = on_screen(big, 2.0), on_screen(small, 1.0)
    verts = torch.cat([near, far] if near_first else [far, near])
    near_face = 0 if near_first else 1
    frags = rasterize(verts, torch.tensor([[0, 1, 2], [3, 4, 5]]), EYE, 32, 32)
    assert int(frags.face_id[12, 12]) == near_face
    assert float(frags.depth[12, 12]) == pytest.approx(1.0)
    assert int(frags.face_id[4, 4]) == 1 - near_face
    assert float(frags.depth[4, 4]) == pytest.approx(2.0)


def test_interpenetrating_faces_split_at_their_intersection():
    xy = torch.tensor([[0.0, 0.0], [40.0, 0.0], [0.0, 40.0], [40.0, 40.0]], dtype=torch.float64)
    # face 0 gets deeper to the right (z 1 -> 3), face 1 shallower (z 3 -> 1): they cross at x=20
    a = on_screen(xy[[0, 1, 2]], torch.tensor([1.0, 3.0, 1.0]))
    b = on_screen(xy[[0, 1, 2]], torch.tensor([3.0, 1.0, 3.0]))
    frags = rasterize(torch.cat([a, b]), torch.tensor([[0, 1, 2], [3, 4, 5]]), EYE, 40, 40)
    assert int(frags.face_id[2, 5]) == 0
    assert int(frags.face_id[2, 30]) == 1


def test_perspective_correct_barycentrics_reproduce_3d_points():
    tri = torch.tensor([[-0.2, -0.1, 0.5], [0.3, -0.15, 2.0], [-0.05, 0.25, 1.0]], dtype=torch.float64)
    K = torch.tensor([[300.0, 0, 100], [0, 300.0, 80], [0, 0, 1]], dtype=torch.float64)
    frags = rasterize(tri, torch.tensor([[0, 1, 2]]), K, 160, 200)
    normal = torch.linalg.cross(tri[1] - tri[0], tri[2] - tri[0])
    rows, cols = frags.mask.nonzero(as_tuple=True)
    worst_affine = 0.0
    for r, c in zip(rows[::97].tolist(), cols[::97].tolist(), strict=True):
        ray = torch.linalg.solve(K, torch.tensor([c + 0.5, r + 0.5, 1.0], dtype=torch.float64))
        point = ray * torch.dot(normal, tri[0]) / torch.dot(normal, ray)
        weights = torch.linalg.solve(tri.T, point)  # exact 3D barycentrics of the ray hit
        assert torch.allclose(frags.bary[r, c], weights, atol=1e-9)
        assert float(frags.depth[r, c]) == pytest.approx(float(point[2]), rel=1e-9)
        assert torch.allclose(frags.bary[r, c] @ tri, point, atol=1e-9)
        screen = torch.tensor([c + 0.5, r + 0.5], dtype=torch.float64)
        proj = (tri @ K[:2].T) / tri[:, 2:]
        affine = torch.linalg.solve(
            torch.cat([proj.T, torch.ones(1, 3, dtype=torch.float64)]),
            torch.cat([screen, torch.ones(1, dtype=torch.float64)]),
        )
        worst_affine = max(worst_affine, float((affine - weights).abs().max()))
    assert worst_affine > 0.05  # the test would catch affine (non-perspective) interpolation


def random_soup(n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    centres = torch.rand(n, 1, 2, generator=gen, dtype=torch.float64) * 60 - 5
    xy = (centres + torch.randn(n, 3, 2, generator=gen, dtype=torch.float64) * 8).reshape(-1, 2)
    depth = torch.arange(n, dtype=torch.float64)[torch.randperm(n, generator=gen)] * 0.05 + 1.0
    z = depth.repeat_interleave(3) + torch.rand(3 * n, generator=gen, dtype=torch.float64) * 0.01
    return on_screen(xy, z), torch.arange(3 * n).reshape(n, 3)


@pytest.mark.parametrize("cull, pixel_center", [(False, 0.5), (True, 0.5), (False, 0.0)])
def test_fast_rasterizer_matches_reference(cull, pixel_center):
    gen = torch.Generator().manual_seed(3)
    verts, faces = random_soup(40, gen)
    verts = verts.to(torch.float32)
    fast = rasterize(verts, faces, EYE, 48, 56, cull_backfaces=cull, pixel_center=pixel_center)
    slow = rasterize_reference(verts, faces, EYE, 48, 56, cull_backfaces=cull, pixel_center=pixel_center)
    assert fast.pixel.numel() > 500
    assert torch.equal(fast.face_id, slow.face_id)
    assert torch.allclose(fast.bary, slow.bary)
    assert torch.allclose(fast.depth, slow.depth)


def test_result_does_not_depend_on_chunk_size():
    gen = torch.Generator().manual_seed(5)
    verts, faces = random_soup(60, gen)
    whole = visible_faces("test", verts, faces, EYE, 50, 50, 0.01, False, 0.5, compiled=False)
    chunked = visible_faces("test", verts, faces, EYE, 50, 50, 0.01, False, 0.5, chunk_pixels=37, compiled=False)
    assert whole[0].numel() > 500
    assert torch.equal(whole[0], chunked[0]) and torch.equal(whole[1], chunked[1])


def _awkward_mesh(gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """A soup plus a grid with shared edges, a third of its vertices half a subpixel off (a rounding tie
    before the projection's own float error), a face across the near plane and one beyond the guard band.
    (A tie rounded the other way moves a vertex by 1/256 px, which rarely changes any pixel's coverage:
    numba's rounding being numpy's half-to-even is what the two paths share, not what this mesh proves.)"""
    soup, soup_faces = random_soup(50, gen)
    grid = torch.stack(torch.meshgrid(torch.arange(7.0), torch.arange(6.0), indexing="ij"), -1).reshape(-1, 2)
    grid = grid.to(torch.float64) * 6.0 + 3.5
    grid[::3] += 0.5 / 256  # exactly half a subpixel: a rounding tie
    ij = torch.arange(42).reshape(7, 6)
    quads = torch.stack([ij[:-1, :-1], ij[1:, :-1], ij[1:, 1:], ij[:-1, 1:]], -1).reshape(-1, 4)
    grid_faces = torch.cat([quads[:, [0, 1, 2]], quads[:, [0, 3, 2]]])  # both windings
    z = torch.full((42,), 1.5, dtype=torch.float64)
    z[5] = 0.004  # behind the near plane
    far = on_screen(torch.tensor([[3e6, 1.0], [3e6, 9.0], [3e6 + 5, 4.0]], dtype=torch.float64))
    verts = torch.cat([soup, on_screen(grid, z), far])
    faces = torch.cat([soup_faces, grid_faces + soup.shape[0], torch.tensor([[0, 1, 2]]) + soup.shape[0] + 42])
    return verts, faces


@pytest.mark.skipif(not zbuffer.available(), reason="numba is not installed")
@pytest.mark.parametrize("dtype, cull, pixel_center", [(torch.float64, False, 0.5), (torch.float32, True, 0.5),
                                                       (torch.float32, False, 0.0)])
def test_compiled_visibility_matches_the_tensor_code(dtype, cull, pixel_center):
    gen = torch.Generator().manual_seed(11)
    verts, faces = _awkward_mesh(gen)
    verts = verts.to(dtype)
    K = torch.tensor([[1.0, 0, 0.25], [0, 1.0, -0.5], [0, 0, 1]], dtype=torch.float64)
    args = ("test", verts, faces, K, 48, 56, 0.01, cull, pixel_center)
    tensor_pixel, tensor_face = visible_faces(*args, compiled=False)
    pixel, face = visible_faces(*args, compiled=True)
    assert tensor_pixel.numel() > 500
    assert torch.equal(pixel, tensor_pixel) and torch.equal(face, tensor_face)


def test_faces_crossing_the_near_plane_are_dropped():
    xy = torch.tensor([[2.0, 2.0], [30.0, 3.0], [4.0, 29.0]], dtype=torch.float64)
    crossing = on_screen(xy, torch.tensor([0.5, 0.005, 0.5]))
    frags = rasterize(crossing, torch.tensor([[0, 1, 2]]), EYE, 32, 32, near=0.01)
    assert frags.pixel.numel() == 0
    kept = rasterize(crossing, torch.tensor([[0, 1, 2]]), EYE, 32, 32, near=0.001)
    assert kept.pixel.numel() > 0


def test_offscreen_and_behind_camera_faces_give_background():
    xy = torch.tensor([[-50.0, -50.0], [-40.0, -50.0], [-50.0, -40.0]], dtype=torch.float64)
    behind = on_screen(torch.tensor([[2.0, 2.0], [30.0, 3.0], [4.0, 29.0]], dtype=torch.float64), -1.0)
    frags = rasterize(torch.cat([on_screen(xy), behind]), torch.tensor([[0, 1, 2], [3, 4, 5]]), EYE, 32, 32)
    assert bool((frags.face_id == -1).all())
    assert frags.bary.shape == (32, 32, 3) and float(frags.bary.abs().sum()) == 0.0


def test_barycentrics_are_differentiable_in_vertices():
    tri = torch.tensor([[-0.2, -0.1, 0.5], [0.3, -0.15, 2.0], [-0.05, 0.25, 1.0]], dtype=torch.float64)
    K = torch.tensor([[300.0, 0, 100], [0, 300.0, 80], [0, 0, 1]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2]])
    frags = rasterize(tri, faces, K, 160, 200)
    pixel, face = frags.pixel[::300], frags.face[::300]
    tri = tri.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda v: barycentrics(v, faces, K, pixel, face, 200), (tri,), eps=1e-7, atol=1e-5
    )


def test_bad_inputs_raise_clear_errors():
    verts = torch.zeros(4, 3)
    faces = torch.tensor([[0, 1, 2]])
    with pytest.raises(RenderInputError, match="verts_cam has shape"):
        rasterize(torch.zeros(4, 2), faces, EYE, 8, 8)
    with pytest.raises(RenderInputError, match="faces index range"):
        rasterize(verts, torch.tensor([[0, 1, 4]]), EYE, 8, 8)
    with pytest.raises(RenderInputError, match="faces has dtype"):
        rasterize(verts, faces.to(torch.int32), EYE, 8, 8)
    with pytest.raises(RenderInputError, match="K last row"):
        rasterize(verts, faces, torch.ones(3, 3), 8, 8)
    with pytest.raises(RenderInputError, match="height must be"):
        rasterize(verts, faces, EYE, 0, 8)
