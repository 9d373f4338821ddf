"""The synthetic head's triangle mesh: skin with a mouth slit and eye openings, mouth pouch,
eye sockets and eyeballs.

Skin vertices are directions from the head centre (:mod:`synth.head_surface`): a denser
grid over the face laid out in geometric photo coordinates (:mod:`synth.head_layout`),
the feature curves as vertex chains, and a Fibonacci sphere elsewhere. Their convex hull is a
closed triangulation of the sphere; the eye openings are the faces spanned by the lid contour
alone, and the mouth is cut open along the slit chain by giving the faces below it their own
copies of its inner vertices. The holes are closed again from the inside: a dark pouch from
the upper to the lower slit edge, and a cone from each lid contour to a point behind the
eyeball, so the skin stays a closed surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from synth.head_layout import FaceLayout
from synth.head_relief import EYEBALL_RADIUS, Relief
from synth.head_surface import base_points, frontal_direction

GRID_SPACING_PX = 2.6
"""Face grid spacing in photo pixels (about 3.9 mm)."""
BACKGROUND_POINTS = 2000
SLIT_POINTS = 15
"""Inner vertices of the slit chain, between the two mouth corners."""
LIP_RING_POINTS = 15
"""Vertices of each outer lip contour, the lip rings the teeth are built from (FLAME's 15)."""
LID_POINTS_HALF = 10
"""Vertices per lid arc of an eye contour."""
LID_RING_OFFSETS_PX = (1.2, 2.6, 4.4)
EYEBALL_RINGS = 11
EYEBALL_SEGMENTS = 16
POUCH_PROFILE = ((0.004, -0.005), (0.011, -0.013), (0.016, -0.024), (0.0, -0.034),
                 (-0.016, -0.024), (-0.011, -0.013), (-0.004, -0.005))
"""(dy, dz) of the pouch rows behind the slit, from the upper lip round to the lower lip (metres)."""
POUCH_SPREAD = 1.35
"""How much wider than the slit the deep pouch rows are."""


class HeadMeshError(ValueError):
    """The generated triangulation lost a feature edge (the layout is too dense somewhere)."""


@dataclass(frozen=True, eq=False)
class EyeMesh:
    rim: np.ndarray
    """(n,) skin vertex ids of the lid contour, in loop order (corner, upper lid, corner, lower lid)."""
    upper: np.ndarray
    """(n,) bool: rim vertex on the upper lid (corners excluded)."""
    rings: tuple[np.ndarray, ...]
    """Vertex ids of the offset rings around the contour, inner to outer."""
    socket: int
    """Vertex id of the cone apex behind the eyeball."""
    eyeball: np.ndarray
    """Vertex ids of the eyeball sphere."""
    centre: np.ndarray
    """(3,) eyeball centre."""


@dataclass(frozen=True, eq=False)
class HeadMesh:
    """Vertices, faces and the named parts the rig and the texture need."""

    vertices: np.ndarray
    """(V, 3) float64 rest positions."""
    faces: np.ndarray
    """(F, 3) int64, outward winding."""
    directions: np.ndarray
    """(V_skin, 3) unit direction from the head centre of each skin vertex (its chart position)."""
    geometric: np.ndarray
    """(V, 2) geometric photo coordinates of each vertex (frontal projection; see head_layout)."""
    lower: np.ndarray
    """(V,) bool: jaw side of the mouth slit (lower lip copies, lower pouch rows, below the slit)."""
    skin: np.ndarray
    """(V,) bool: vertex of the skin surface (not pouch, socket or eyeball)."""
    slit_upper: np.ndarray
    """(SLIT_POINTS + 2,) ids along the upper slit edge, corner to corner."""
    slit_lower: np.ndarray
    """(SLIT_POINTS + 2,) ids along the lower slit edge (same corners)."""
    lip_upper: np.ndarray
    """(LIP_RING_POINTS,) upper outer lip ring, left to right in the image."""
    lip_lower: np.ndarray
    pouch: np.ndarray
    """(rows, SLIT_POINTS) pouch vertex ids."""
    pouch_faces: np.ndarray
    """Face ids of the pouch."""
    right_eye: EyeMesh
    left_eye: EyeMesh
    eye_faces: np.ndarray
    """Face ids of the eyeballs."""


def _hex_grid(centre: np.ndarray, axes: np.ndarray, spacing: float) -> np.ndarray:
    """Points of a hexagonal grid inside an axis-aligned ellipse -> (N, 2)."""
    rows = np.arange(-axes[1], axes[1] + spacing, spacing * np.sqrt(3) / 2)
    points = []
    for i, y in enumerate(rows):
        xs = np.arange(-axes[0], axes[0] + spacing, spacing) + (spacing / 2 if i % 2 else 0.0)
        points.append(np.column_stack([xs, np.full_like(xs, y)]))
    grid = np.concatenate(points)
    inside = ((grid / axes) ** 2).sum(1) < 1.0
    return grid[inside] + centre


def _fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) near-uniform unit directions."""
    i = np.arange(n) + 0.5
    y = 1 - 2 * i / n
    r = np.sqrt(1 - y * y)
    phi = np.pi * (3 - np.sqrt(5)) * i
    return np.column_stack([r * np.cos(phi), y, r * np.sin(phi)])


def _offset_loop(loop: np.ndarray, distance: float) -> np.ndarray:
    """Move each point of a closed convex 2-D loop (n, 2) outward along its normal."""
    tangent = np.roll(loop, -1, axis=0) - np.roll(loop, 1, axis=0)
    normal = np.column_stack([tangent[:, 1], -tangent[:, 0]])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    outward = np.sign(((loop - loop.mean(0)) * normal).sum(1, keepdims=True))
    return loop + distance * outward * normal


@dataclass(frozen=True, eq=False)
class _Layout2D:
    """Skin sample points before triangulation, with the feature chains as index ranges."""

    geometric: np.ndarray
    directions: np.ndarray
    slit: np.ndarray
    lip_upper: np.ndarray
    lip_lower: np.ndarray
    rims: tuple[np.ndarray, np.ndarray]
    rings: tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]


def _face_zone(layout: FaceLayout) -> tuple[np.ndarray, np.ndarray]:
    p = layout.geometric_landmarks
    top = p[17:27, 1].min() - 34.0
    bottom = layout.chin_v + 6.0
    centre = np.array([(p[0, 0] + p[16, 0]) / 2, (top + bottom) / 2])
    axes = np.array([(p[16, 0] - p[0, 0]) / 2 + 3.0, (bottom - top) / 2])
    return centre, axes


def _sample_skin(layout: FaceLayout) -> _Layout2D:
    portrait = layout.portrait
    features: list[np.ndarray] = []

    def add(points: np.ndarray) -> np.ndarray:
        start = sum(len(f) for f in features)
        features.append(points)
        return np.arange(start, start + len(points))

    slit = add(layout.slit.sample(SLIT_POINTS + 2))
    lip_upper = add(layout.upper_outer.sample(LIP_RING_POINTS, inset=1.0))
    lip_lower = add(layout.lower_outer.sample(LIP_RING_POINTS, inset=1.0))
    for outer in (layout.upper_outer, layout.lower_outer):
        mid = layout.slit.sample(SLIT_POINTS, inset=2.0)
        mid[:, 1] = (mid[:, 1] + outer(mid[:, 0])) / 2
        add(mid)
    rims, rings = [], []
    for eye in (layout.right_eye, layout.left_eye):
        loop = eye.loop(LID_POINTS_HALF)
        rims.append(add(loop))
        rings.append(tuple(add(_offset_loop(loop, off)) for off in LID_RING_OFFSETS_PX))
    feature_points = np.concatenate(features)

    centre, axes = _face_zone(layout)
    grid = _hex_grid(centre, axes, GRID_SPACING_PX)
    near = np.min(np.linalg.norm(grid[:, None] - feature_points[None], axis=2), axis=1) < 0.7 * GRID_SPACING_PX
    in_eye = layout.right_eye.normalised_distance(grid) < 1.6
    in_eye |= layout.left_eye.normalised_distance(grid) < 1.6
    mouth = (np.abs(grid[:, 0] - layout.mouth_x) < (layout.slit.x1 - layout.slit.x0) / 2 + 1.5)
    mouth &= (grid[:, 1] > layout.upper_outer(np.clip(grid[:, 0], layout.upper_outer.x0, layout.upper_outer.x1)) - 1.0)
    mouth &= (grid[:, 1] < layout.lower_outer(np.clip(grid[:, 0], layout.lower_outer.x0, layout.lower_outer.x1)) + 1.0)
    grid = grid[~(near | in_eye | mouth)]
    geometric = np.concatenate([feature_points, grid])
    face_dirs = frontal_direction(portrait.to_head(geometric))

    background = _fibonacci_sphere(BACKGROUND_POINTS)
    bg_geo = portrait.to_photo(base_points(background)[:, :2])
    zone = (((bg_geo - centre) / (axes + 0.8 * GRID_SPACING_PX)) ** 2).sum(1) < 1.0
    background = background[~(zone & (background[:, 2] > 0.2))]
    directions = np.concatenate([face_dirs, background])
    geometric = np.concatenate([geometric, portrait.to_photo(base_points(background)[:, :2])])
    return _Layout2D(geometric, directions, slit, lip_upper, lip_lower, tuple(rims), tuple(rings))


def _outward_hull(directions: np.ndarray) -> np.ndarray:
    """Convex hull triangles of unit directions (N, 3) with outward winding -> (F, 3)."""
    faces = ConvexHull(directions).simplices.astype(np.int64)
    a, b, c = (directions[faces[:, k]] for k in range(3))
    flip = (np.cross(b - a, c - a) * (a + b + c)).sum(1) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return faces


def _require_chain(faces: np.ndarray, chain: np.ndarray, closed: bool, what: str) -> None:
    edges = {tuple(sorted(e)) for f in faces for e in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))}
    pairs = list(zip(chain[:-1], chain[1:], strict=True)) + ([(chain[-1], chain[0])] if closed else [])
    missing = [p for p in pairs if tuple(sorted(p)) not in edges]
    if missing:
        raise HeadMeshError(f"head mesh: {len(missing)} edges of the {what} are not in the triangulation")


def _point_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd test of (N, 2) points against a closed polygon (n, 2) -> (N,) bool."""
    x, y = points[:, 0:1], points[:, 1:2]
    x0, y0 = polygon[:, 0], polygon[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    crosses = (y0 > y) != (y1 > y)
    at = x0 + (y - y0) * (x1 - x0) / np.where(y1 == y0, 1e-12, y1 - y0)
    return (crosses & (x < at)).sum(1) % 2 == 1


def _eye_hole(faces: np.ndarray, rim: np.ndarray, geometric: np.ndarray) -> np.ndarray:
    """(F,) bool: faces spanned by the lid contour alone, inside it."""
    on_rim = np.zeros(len(geometric), dtype=bool)
    on_rim[rim] = True
    candidate = on_rim[faces].all(axis=1)
    centroid = geometric[faces].mean(axis=1)
    return candidate & _point_in_polygon(centroid, geometric[rim])


def _cut_slit(
    faces: np.ndarray, slit: np.ndarray, geometric: np.ndarray, layout: FaceLayout
) -> tuple[np.ndarray, np.ndarray]:
    """Give the faces below the slit copies of its inner vertices.

    Returns the new faces and (SLIT_POINTS,) ids of the copies, numbered after the existing
    vertices in chain order.
    """
    inner = slit[1:-1]
    copy_of = np.full(len(geometric), -1, dtype=np.int64)
    copy_of[inner] = len(geometric) + np.arange(len(inner))
    touches = (copy_of[faces] >= 0).any(axis=1)
    below = layout.is_lower(geometric[faces].mean(axis=1))
    faces = faces.copy()
    cut = touches & below
    replaced = np.where(copy_of[faces[cut]] >= 0, copy_of[faces[cut]], faces[cut])
    faces[cut] = replaced
    return faces, copy_of[inner]


def _sphere(centre: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """UV sphere about +z: (2 + rings * segments, 3) vertices (front pole first, back pole last)
    and outward faces. Rings are symmetric about the equator, so the vertex mean is ``centre``."""
    theta = np.pi * np.arange(1, EYEBALL_RINGS + 1) / (EYEBALL_RINGS + 1)
    phi = 2 * np.pi * np.arange(EYEBALL_SEGMENTS) / EYEBALL_SEGMENTS
    ring = np.stack([np.sin(theta)[:, None] * np.cos(phi), np.sin(theta)[:, None] * np.sin(phi),
                     np.cos(theta)[:, None] * np.ones_like(phi)], axis=-1).reshape(-1, 3)
    unit = np.concatenate([[[0, 0, 1.0]], ring, [[0, 0, -1.0]]])
    n, s = EYEBALL_SEGMENTS, EYEBALL_RINGS
    ids = 1 + np.arange(s * n).reshape(s, n)
    nxt = np.roll(ids, -1, axis=1)
    faces = [np.column_stack([np.zeros(n, dtype=np.int64), nxt[0], ids[0]])]
    for r in range(s - 1):
        faces.append(np.column_stack([ids[r], nxt[r], nxt[r + 1]]))
        faces.append(np.column_stack([ids[r], nxt[r + 1], ids[r + 1]]))
    faces.append(np.column_stack([np.full(n, len(unit) - 1), ids[-1], nxt[-1]]))
    faces = np.concatenate(faces).astype(np.int64)
    a, b, c = (unit[faces[:, k]] for k in range(3))
    flip = (np.cross(b - a, c - a) * (a + b + c)).sum(1) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return centre + radius * unit, faces


def _strip(top: np.ndarray, bottom: np.ndarray) -> np.ndarray:
    """Quads between two rows of vertex ids, as triangles (2 (n - 1), 3)."""
    return np.concatenate([
        np.column_stack([top[:-1], bottom[:-1], bottom[1:]]),
        np.column_stack([top[:-1], bottom[1:], top[1:]]),
    ])


def _orient_outward(faces: np.ndarray, vertices: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """Wind faces so their normals point away from ``inside`` (3,)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    flip = (np.cross(b - a, c - a) * ((a + b + c) / 3 - inside)).sum(1) < 0
    faces = faces.copy()
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return faces


def build_mesh(layout: FaceLayout, relief: Relief) -> HeadMesh:
    """The full mesh for a layout, skin depth and eyeballs placed by ``relief``."""
    sample = _sample_skin(layout)
    faces = _outward_hull(sample.directions)
    _require_chain(faces, sample.slit, closed=False, what="mouth slit")
    for rim in sample.rims:
        _require_chain(faces, rim, closed=True, what="eye contour")
    holes = np.zeros(len(faces), dtype=bool)
    for rim in sample.rims:
        holes |= _eye_hole(faces, rim, sample.geometric)
    faces = faces[~holes]
    faces, copies = _cut_slit(faces, sample.slit, sample.geometric, layout)

    n_skin = len(sample.directions) + len(copies)
    directions = np.concatenate([sample.directions, sample.directions[sample.slit[1:-1]]])
    geometric = np.concatenate([sample.geometric, sample.geometric[sample.slit[1:-1]]])
    lower = layout.is_lower(geometric)
    lower[sample.slit] = False
    lower[copies] = True
    base = base_points(directions)
    eye_centres = relief.eye_centres
    z = relief.skin_z(geometric, base)
    vertices = base.copy()
    vertices[:, 2] = z

    slit_upper = sample.slit
    slit_lower = np.concatenate([[sample.slit[0]], copies, [sample.slit[-1]]])

    # pouch behind the slit: rows of SLIT_POINTS vertices sharing the two mouth corners
    edge = vertices[sample.slit[1:-1]]
    mouth_centre_x = (vertices[sample.slit[0], 0] + vertices[sample.slit[-1], 0]) / 2
    half_width = (vertices[sample.slit[-1], 0] - vertices[sample.slit[0], 0]) / 2
    taper = np.sqrt(np.clip(1 - ((edge[:, 0] - mouth_centre_x) / half_width) ** 2, 0.05, 1.0))
    rows = []
    for r, (dy, dz) in enumerate(POUCH_PROFILE):
        depth = min(r, len(POUCH_PROFILE) - 1 - r)
        spread = 1 + (POUCH_SPREAD - 1) * min(depth / 2, 1.0)
        row = edge.copy()
        row[:, 0] = mouth_centre_x + (edge[:, 0] - mouth_centre_x) * spread
        row[:, 1] += dy * taper
        row[:, 2] += dz * (0.6 + 0.4 * taper)
        rows.append(row)
    pouch_vertices = np.concatenate(rows)
    pouch_ids = n_skin + np.arange(len(pouch_vertices)).reshape(len(POUCH_PROFILE), -1)
    corner_l, corner_r = sample.slit[0], sample.slit[-1]
    chain_rows = [slit_upper[1:-1], *pouch_ids, slit_lower[1:-1]]
    pouch_faces = []
    for top, bottom in zip(chain_rows[:-1], chain_rows[1:], strict=True):
        full_top = np.concatenate([[corner_l], top, [corner_r]])
        full_bottom = np.concatenate([[corner_l], bottom, [corner_r]])
        quads = _strip(full_top[1:-1], full_bottom[1:-1])
        ends = np.array([[corner_l, full_bottom[1], full_top[1]], [corner_r, full_top[-2], full_bottom[-2]]])
        pouch_faces.append(np.concatenate([quads, ends]))
    all_vertices = np.concatenate([vertices, pouch_vertices])
    pouch_inside = np.array([mouth_centre_x, edge[:, 1].mean(), edge[:, 2].mean() - 0.012])
    pouch_faces = _orient_outward(np.concatenate(pouch_faces), all_vertices, pouch_inside)
    # the pouch is seen from inside the mouth: its normals face into the mouth cavity
    pouch_faces = pouch_faces[:, [0, 2, 1]]

    eyes = []
    eye_faces = []
    next_id = len(all_vertices)
    vertex_blocks = [all_vertices]
    face_blocks = [faces, pouch_faces]
    face_count = len(faces) + len(pouch_faces)
    for side, rim in enumerate(sample.rims):
        centre = eye_centres[side]
        socket_point = centre - np.array([0.0, 0.0, 0.3 * EYEBALL_RADIUS])
        socket_id = next_id
        loop = np.concatenate([rim, rim[:1]])
        cone = np.column_stack([loop[:-1], np.full(len(rim), socket_id), loop[1:]])
        vertex_blocks.append(socket_point[None])
        next_id += 1
        cone = _orient_outward(cone, np.concatenate(vertex_blocks), centre + np.array([0.0, 0.0, 0.05]))
        cone = cone[:, [0, 2, 1]]
        ball, ball_faces = _sphere(centre, EYEBALL_RADIUS)
        ball_ids = next_id + np.arange(len(ball))
        vertex_blocks.append(ball)
        next_id += len(ball)
        face_blocks += [cone, ball_faces + ball_ids[0]]
        eye_faces.append(face_count + len(cone) + np.arange(len(ball_faces)))
        face_count += len(cone) + len(ball_faces)
        geo_rim = sample.geometric[rim]
        upper = geo_rim[:, 1] < _rim_mid(geo_rim)
        upper[[0, LID_POINTS_HALF]] = False
        eyes.append(EyeMesh(rim=rim, upper=upper, rings=sample.rings[side], socket=socket_id,
                            eyeball=ball_ids, centre=centre))
    vertices = np.concatenate(vertex_blocks)
    n_extra = len(vertices) - n_skin
    portrait = layout.portrait
    geometric_all = np.concatenate([geometric, portrait.to_photo(vertices[n_skin:, :2])])
    lower_all = np.concatenate([lower, np.zeros(n_extra, dtype=bool)])
    lower_all[pouch_ids[len(POUCH_PROFILE) // 2 + 1:].ravel()] = True
    skin = np.zeros(len(vertices), dtype=bool)
    skin[:n_skin] = True
    pouch_face_ids = len(faces) + np.arange(len(pouch_faces))
    return HeadMesh(
        vertices=vertices, faces=np.concatenate(face_blocks), directions=directions,
        geometric=geometric_all, lower=lower_all, skin=skin,
        slit_upper=slit_upper, slit_lower=slit_lower, lip_upper=sample.lip_upper, lip_lower=sample.lip_lower,
        pouch=pouch_ids, pouch_faces=pouch_face_ids, right_eye=eyes[0], left_eye=eyes[1],
        eye_faces=np.concatenate(eye_faces),
    )


def _rim_mid(geo_rim: np.ndarray) -> np.ndarray:
    """Height of the line between the two eye corners at each rim point's x -> (n,)."""
    a, b = geo_rim[0], geo_rim[LID_POINTS_HALF]
    t = (geo_rim[:, 0] - a[0]) / (b[0] - a[0])
    return a[1] + t * (b[1] - a[1])
