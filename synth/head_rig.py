"""The synthetic head's rig: FLAME joints and their regressor, skinning weights, the shape and
expression bases and the region masks, all computed from the rest mesh.

Every field is a smooth function of a vertex's rest position (and, for the mouth, of its side
of the slit), so the two copies of a slit vertex move together under every shape component
and part only where the expressions and the jaw say so. Eyeballs move rigidly with the field
at their centre.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.optimize import nnls

from synth.expressions import N_EXPR, N_SHAPE, Expr
from synth.head_layout import EyeContour, FaceLayout, _smoothstep
from synth.head_mesh import EyeMesh, HeadMesh
from synth.head_relief import EYEBALL_RADIUS, LID_CLEARANCE, Relief
from synth.head_surface import NECK_BOTTOM
from synth.head_texture import hair_height

ROOT, NECK, JAW, LEFT_EYE, RIGHT_EYE = range(5)
KINTREE = np.array([[2**32 - 1, 0, 1, 1, 1], [0, 1, 2, 3, 4]], dtype=np.int64)
"""FLAME's kinematic tree: root -> neck -> (jaw, left eye, right eye)."""
ROOT_JOINT = np.array([0.0, -0.14, -0.015])
NECK_JOINT = np.array([0.0, -0.045, -0.012])
JAW_JOINT = np.array([0.0, -0.018, -0.008])
SHAPE_SEED = 20230
"""Fixed seed of the random smooth shape components (identity, not the texture seed)."""
BLINK_MEET = 0.2
"""Where closed lids meet, as a fraction of the opening above the lower lid."""


class RigError(ValueError):
    """A joint cannot be reproduced from the mesh vertices."""


def _gauss(x: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(-0.5 * (x / sigma) ** 2)


def convex_weights(points: np.ndarray, target: np.ndarray, what: str) -> np.ndarray:
    """Non-negative weights (N,) summing to 1 with weights @ points == target (3,)."""
    stiffness = 10.0
    a = np.vstack([points.T, stiffness * np.ones(len(points))])
    b = np.concatenate([target, [stiffness]])
    w, residual = nnls(a, b, maxiter=50 * len(points))
    if residual > 1e-7:
        raise RigError(
            f"head rig: the {what} joint {target.tolist()} is outside its vertices' hull (residual {residual:.2e})"
        )
    return w / w.sum()


def joint_regressor(mesh: HeadMesh, joints: np.ndarray) -> np.ndarray:
    """(5, V) regressor: skin rings around the root, neck and jaw joints; eyeball means for the eyes."""
    v = mesh.vertices
    skin = np.flatnonzero(mesh.skin)
    regressor = np.zeros((5, len(v)))
    for joint, band, what in ((ROOT, 0.012, "root"), (NECK, 0.012, "neck"), (JAW, 0.015, "jaw")):
        near = skin[np.abs(v[skin, 1] - joints[joint, 1]) < band]
        if joint == JAW:
            near = near[np.abs(v[near, 2] - joints[joint, 2]) < 0.03]
        regressor[joint, near] = convex_weights(v[near], joints[joint], what)
    for joint, eye in ((LEFT_EYE, mesh.left_eye), (RIGHT_EYE, mesh.right_eye)):
        regressor[joint, eye.eyeball] = 1.0 / len(eye.eyeball)
    return regressor


def rest_joints(mesh: HeadMesh) -> np.ndarray:
    """(5, 3) joints in FLAME order."""
    return np.array([ROOT_JOINT, NECK_JOINT, JAW_JOINT, mesh.left_eye.centre, mesh.right_eye.centre])


class _Mouth:
    """Metric mouth coordinates of the vertices: distance to the slit, side, corner taper."""

    def __init__(self, layout: FaceLayout, xy: np.ndarray, lower: np.ndarray) -> None:
        portrait = layout.portrait
        x_px = np.linspace(layout.slit.x0, layout.slit.x1, 64)
        line = portrait.to_head(np.column_stack([x_px, layout.slit(x_px)]))
        self.mx = float(line[:, 0].mean())
        self.half = float((line[-1, 0] - line[0, 0]) / 2)
        self.corner_y = float((line[0, 1] + line[-1, 1]) / 2)
        self.x = xy[:, 0] - self.mx
        slit_y = np.interp(np.clip(xy[:, 0], line[0, 0], line[-1, 0]), line[:, 0], line[:, 1])
        self.above = xy[:, 1] - slit_y
        self.lower = lower
        self.beyond = np.maximum(np.abs(self.x) - self.half, 0.0)
        self.taper = _smoothstep(self.half, self.half - 0.005, np.abs(self.x))

    def upper_falloff(self, sigma: float) -> np.ndarray:
        dist = np.hypot(np.maximum(self.above, 0.0), self.beyond)
        return np.where(self.lower, 0.0, _gauss(dist, sigma)) * self.taper

    def lower_falloff(self, sigma: float) -> np.ndarray:
        dist = np.hypot(np.maximum(-self.above, 0.0), self.beyond)
        return np.where(self.lower, _gauss(dist, sigma), 0.0) * self.taper

    def around(self, sigma_x: float, sigma_y: float) -> np.ndarray:
        return _gauss(self.x, sigma_x) * _gauss(self.above, sigma_y)


def jaw_weights(mesh: HeadMesh, layout: FaceLayout, relief: Relief) -> np.ndarray:
    """(V,) weight of the jaw joint: the lower lip and chin fully, fading over the cheeks
    beyond the mouth corners, towards the ears and down the throat."""
    v = mesh.vertices
    mouth = _Mouth(layout, v[:, :2], mesh.lower)
    band = 0.004 + 0.6 * mouth.beyond
    beside = _smoothstep(1.0, -1.0, mouth.above / band)
    between = mouth.beyond <= 0.0
    vertical = np.where(between & (np.abs(mouth.above) < 0.02), mesh.lower.astype(float), beside)
    vertical = np.where(between & (np.abs(mouth.above) >= 0.02), (mouth.above < 0).astype(float), vertical)
    chin_y = relief.landmarks[8, 1]
    back = _smoothstep(-0.025, 0.015, v[:, 2])
    throat = _smoothstep(chin_y - 0.04, chin_y - 0.01, v[:, 1])
    return vertical * back * throat


def skinning_weights(mesh: HeadMesh, layout: FaceLayout, relief: Relief) -> np.ndarray:
    """(V, 5) LBS weights (rows sum to 1)."""
    v = mesh.vertices
    weights = np.zeros((len(v), 5))
    jaw = jaw_weights(mesh, layout, relief)
    root = _smoothstep(-0.09, -0.17, v[:, 1])
    jaw = np.minimum(jaw, 1.0 - root)
    weights[:, JAW] = jaw
    weights[:, ROOT] = root
    weights[:, NECK] = 1.0 - jaw - root
    rows = mesh.pouch.shape[0]
    for r in range(rows):
        share = 0.0 if r < rows // 2 else (0.5 if r == rows // 2 else 1.0)
        weights[mesh.pouch[r]] = 0.0
        weights[mesh.pouch[r], NECK] = 1.0 - share
        weights[mesh.pouch[r], JAW] = share
    for eye, joint in ((mesh.left_eye, LEFT_EYE), (mesh.right_eye, RIGHT_EYE)):
        weights[eye.eyeball] = 0.0
        weights[eye.eyeball, joint] = 1.0
        weights[eye.socket] = 0.0
        weights[eye.socket, NECK] = 1.0
    return weights


Field = Callable[[np.ndarray], np.ndarray]


def _shape_fields(relief: Relief) -> list[Field]:
    """N_SHAPE smooth displacement fields (N, 3) -> (N, 3), each a few millimetres at weight 1."""
    lm = relief.landmarks
    nose_c = np.array([lm[30, 0], (lm[27, 1] + lm[30, 1]) / 2, 0.1])
    chin = np.array([lm[8, 0], lm[8, 1] + 0.01, 0.085])
    mouth = np.array([(lm[48, 0] + lm[54, 0]) / 2, lm[62, 1], 0.095])
    eyes = relief.eye_centres

    def vec(dx: np.ndarray, dy: np.ndarray, dz: np.ndarray) -> np.ndarray:
        return np.stack(np.broadcast_arrays(dx, dy, dz), axis=-1).astype(np.float64)

    def g3(p: np.ndarray, c: np.ndarray, sigma: float) -> np.ndarray:
        return _gauss(np.linalg.norm(p - c, axis=1), sigma)

    def lower(p: np.ndarray) -> np.ndarray:
        return _smoothstep(0.0, -0.07, p[:, 1])

    def cheeks(p: np.ndarray) -> np.ndarray:
        return sum(g3(p, np.array([side * 0.038, lm[30, 1], 0.07]), 0.018) for side in (-1.0, 1.0))

    def eye_bumps(p: np.ndarray) -> np.ndarray:
        return g3(p, eyes[0], 0.015) + g3(p, eyes[1], 0.015)

    fields: list[Field] = [
        lambda p: vec(0.004 * p[:, 0] / 0.08, 0.0, 0.0),
        lambda p: vec(0.0, 0.004 * (p[:, 1] + 0.01) / 0.12, 0.0),
        lambda p: vec(0.0, 0.0, 0.004 * p[:, 2] / 0.1),
        lambda p: vec(0.003 * p[:, 0] / 0.06 * lower(p), 0.0, 0.0),
        lambda p: vec(0.0, -0.004 * lower(p), 0.0),
        lambda p: 0.2 * (p - nose_c) * g3(p, nose_c, 0.015)[:, None] + vec(0.0, 0.0, 0.003 * g3(p, nose_c, 0.015)),
        lambda p: vec(0.0, 0.0, 0.003 * _gauss(p[:, 0] - lm[27, 0], 0.007) * _gauss(p[:, 1] - lm[28, 1], 0.012)),
        lambda p: vec(0.0, -0.001, 0.004) * g3(p, chin, 0.015)[:, None],
        lambda p: vec(0.002 * np.sign(p[:, 0]), 0.0, 0.003) * cheeks(p)[:, None],
        lambda p: vec(0.0, 0.0, 0.004 * _smoothstep(0.04, 0.12, p[:, 1]) * _smoothstep(0.0, 0.06, p[:, 2])),
        lambda p: vec(0.15 * (p[:, 0] - mouth[0]) * g3(p, mouth, 0.015), 0.0, 0.0),
        lambda p: vec(0.0, 0.0, 0.002 * _gauss(p[:, 0] - mouth[0], 0.02) * _gauss(p[:, 1] - mouth[1], 0.009)
                      * _smoothstep(0.06, 0.09, p[:, 2])),
        lambda p: vec(0.003 * np.sign(p[:, 0]) * eye_bumps(p), 0.0, 0.0),
        lambda p: vec(0.0, 0.003 * eye_bumps(p), 0.0),
        lambda p: (vec(0.004 * p[:, 0] / 0.05, 0.0, 0.004 * (p[:, 2] + 0.015) / 0.05)
                   * _smoothstep(-0.08, -0.12, p[:, 1])[:, None]),
        lambda p: vec(0.0, 0.0, -0.005 * _smoothstep(0.0, -0.1, p[:, 2])),
    ]
    rng = np.random.default_rng(SHAPE_SEED)
    for _ in range(N_SHAPE - len(fields)):
        centres = rng.uniform([-0.08, -0.12, -0.1], [0.08, 0.12, 0.1], size=(5, 3))
        vectors = rng.normal(size=(5, 3))

        def random_field(p: np.ndarray, centres: np.ndarray = centres, vectors: np.ndarray = vectors) -> np.ndarray:
            weights = _gauss(np.linalg.norm(p[:, None] - centres[None], axis=2), 0.05)
            field = weights @ vectors
            return 0.003 * field / np.abs(vectors).sum(0).max()

        fields.append(random_field)
    return fields


def shape_basis(mesh: HeadMesh, relief: Relief) -> np.ndarray:
    """(V, 3, N_SHAPE) identity blendshapes; eyeballs translate with their centre."""
    v = mesh.vertices
    basis = np.zeros((len(v), 3, N_SHAPE))
    for k, field in enumerate(_shape_fields(relief)):
        basis[:, :, k] = field(v)
        for eye in (mesh.left_eye, mesh.right_eye):
            basis[eye.eyeball, :, k] = field(eye.centre[None])[0]
    return basis


def _brow_offset(relief: Relief, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Height above the brow line (N,) and the brows' lateral span weight (N,)."""
    lm = relief.landmarks
    brow_x, brow_y = lm[17:27, 0], lm[17:27, 1]
    above = xy[:, 1] - np.interp(xy[:, 0], brow_x, brow_y)
    span = _smoothstep(brow_x[0] - 0.012, brow_x[0], xy[:, 0]) * _smoothstep(brow_x[-1] + 0.012, brow_x[-1], xy[:, 0])
    return above, span


def _blink(mesh: HeadMesh, eye_mesh: EyeMesh, contour: EyeContour, layout: FaceLayout) -> np.ndarray:
    """(V, 3) upper lid down to meet the lower lid, lids kept outside the eyeball."""
    portrait = layout.portrait
    v = mesh.vertices
    g = mesh.geometric
    x_px = np.clip(g[:, 0], contour.upper.x0, contour.upper.x1)
    y_up = portrait.to_head(np.column_stack([x_px, contour.upper(x_px)]))[:, 1]
    y_low = portrait.to_head(np.column_stack([x_px, contour.lower(x_px)]))[:, 1]
    meet = y_low + BLINK_MEET * (y_up - y_low)
    ends = np.array([contour.upper.x0, contour.upper.x1])
    corner_line = np.interp(g[:, 0], ends, contour.upper(ends))
    upper_side = g[:, 1] < corner_line
    upper_side[eye_mesh.rim] = False
    upper_side[eye_mesh.rim[eye_mesh.upper]] = True
    q = contour.normalised_distance(g)
    fade_up = 1.0 - _smoothstep(1.0, 2.4, q)
    fade_low = 1.0 - _smoothstep(1.0, 1.8, q)
    dy = np.where(upper_side, (meet - y_up) * fade_up, (meet - y_low) * fade_low)
    dy = np.where(mesh.skin, dy, 0.0)
    moved = v.copy()
    moved[:, 1] += dy
    centre = eye_mesh.centre
    rho2 = ((moved[:, :2] - centre[:2]) ** 2).sum(1)
    clearance = EYEBALL_RADIUS + LID_CLEARANCE + 0.0012 * np.maximum(fade_up * upper_side, fade_low * ~upper_side)
    shell = centre[2] + np.sqrt(np.clip(clearance ** 2 - rho2, 0.0, None))
    moves = (np.abs(dy) > 0) & (rho2 < clearance ** 2)
    moved[:, 2] = np.where(moves, np.maximum(moved[:, 2], shell), moved[:, 2])
    return moved - v


def expression_basis(mesh: HeadMesh, layout: FaceLayout, relief: Relief) -> np.ndarray:
    """(V, 3, N_EXPR) expression blendshapes in :class:`Expr` order (zero on eyeballs)."""
    v = mesh.vertices
    xy = v[:, :2]
    mouth = _Mouth(layout, xy, mesh.lower)
    basis = np.zeros((len(v), 3, N_EXPR))

    def put(expr: Expr, dx: np.ndarray | float, dy: np.ndarray | float, dz: np.ndarray | float) -> None:
        basis[:, :, expr] += np.stack(np.broadcast_arrays(dx, dy, dz), axis=-1)

    put(Expr.LIPS_OPEN, 0.0, 0.003 * mouth.upper_falloff(0.007) - 0.004 * mouth.lower_falloff(0.009), 0.0)
    lips = mouth.around(0.022, 0.012)
    put(Expr.LIPS_ROUND, -0.35 * mouth.x * lips, 0.0, 0.005 * lips)
    thin = -0.001 * mouth.upper_falloff(0.006) + 0.001 * mouth.lower_falloff(0.006)
    put(Expr.LIPS_SPREAD, 0.3 * mouth.x * lips, thin, -0.0015 * lips)
    put(Expr.LIPS_PRESS, 0.0, -0.004 * mouth.upper_falloff(0.006) + 0.006 * mouth.lower_falloff(0.007),
        -0.0015 * mouth.lower_falloff(0.007))
    lm = relief.landmarks
    corners = sum(_gauss(np.hypot(xy[:, 0] - c[0], xy[:, 1] - c[1]), 0.01) for c in (lm[48], lm[54]))
    cheeks = sum(_gauss(np.hypot(xy[:, 0] - cx, xy[:, 1] - lm[30, 1] - 0.005), 0.014) for cx in (-0.036, 0.036))
    facing = _smoothstep(0.03, 0.06, v[:, 2])
    put(Expr.SMILE, 0.003 * np.sign(mouth.x) * corners * facing, (0.005 * corners + 0.003 * cheeks) * facing,
        (-0.002 * corners + 0.002 * cheeks) * facing)
    above, span = _brow_offset(relief, xy)
    raise_profile = np.where(above > 0, _gauss(above, 0.02), _gauss(above, 0.006)) * span * facing
    put(Expr.BROW_RAISE, 0.0, 0.007 * raise_profile, 0.0)
    put(Expr.BLINK_LEFT, *_blink(mesh, mesh.left_eye, layout.left_eye, layout).T)
    put(Expr.BLINK_RIGHT, *_blink(mesh, mesh.right_eye, layout.right_eye, layout).T)
    put(Expr.LOWER_LIP_TUCK, 0.0, 0.004 * mouth.lower_falloff(0.007), -0.006 * mouth.lower_falloff(0.007))
    lower_profile = _gauss(above, 0.008) * span * facing
    inner = _gauss(np.abs(xy[:, 0] - lm[27, 0]) - 0.01, 0.012)
    put(Expr.BROW_LOWER, -0.003 * np.sign(xy[:, 0] - lm[27, 0]) * inner * lower_profile, -0.004 * lower_profile,
        0.001 * lower_profile)

    not_skin = ~mesh.skin
    basis[not_skin] = 0.0
    edge_rows = (0, mesh.pouch.shape[0] - 1)
    for row, chain in zip(edge_rows, (mesh.slit_upper[1:-1], mesh.slit_lower[1:-1]), strict=True):
        basis[mesh.pouch[row]] = 0.5 * basis[chain]
    return basis


def region_masks(mesh: HeadMesh, layout: FaceLayout, relief: Relief) -> dict[str, np.ndarray]:
    """FLAME region name -> vertex ids (plus 'mouth_interior' for the pouch)."""
    v = mesh.vertices
    skin = mesh.skin
    d = np.zeros((len(v), 3))
    d[: len(mesh.directions)] = mesh.directions
    lm = relief.landmarks
    g = mesh.geometric
    face = skin & (d[:, 2] > 0.35) & (v[:, 1] > lm[8, 1] - 0.01) & (v[:, 1] < lm[17:27, 1].max() + 0.05)
    above, _ = _brow_offset(relief, v[:, :2])
    forehead = face & (above > 0.005)
    nose = face & (np.abs(v[:, 0] - lm[30, 0]) < 0.02) & (v[:, 1] > lm[33, 1] - 0.004) & (v[:, 1] < lm[27, 1] + 0.005)
    gx = np.clip(g[:, 0], layout.upper_outer.x0, layout.upper_outer.x1)
    within_x = (g[:, 0] >= layout.upper_outer.x0) & (g[:, 0] <= layout.upper_outer.x1)
    lips = skin & within_x & (g[:, 1] >= layout.upper_outer(gx) - 0.5) & (g[:, 1] <= layout.lower_outer(gx) + 0.5)
    lips[mesh.slit_upper] = True
    lips[mesh.slit_lower] = True
    eye_regions = {}
    for name, contour, eye in (("right", layout.right_eye, mesh.right_eye), ("left", layout.left_eye, mesh.left_eye)):
        region = skin & (contour.normalised_distance(g) < 2.8)
        region[eye.socket] = True
        eye_regions[name] = region
    scalp = skin & (v[:, 1] > hair_height(d)) & ~face
    neck = skin & (v[:, 1] < -0.085) & ~face
    boundary = skin & (v[:, 1] < NECK_BOTTOM + 0.003)
    ears = {side: skin & (np.abs(v[:, 0]) > 0.06) & (np.hypot(v[:, 1] - 0.0, v[:, 2] + 0.005) < 0.025)
            & (np.sign(v[:, 0]) == s) for side, s in (("right", -1.0), ("left", 1.0))}
    masks = {
        "face": face, "neck": neck, "scalp": scalp, "boundary": boundary,
        "right_ear": ears["right"], "left_ear": ears["left"], "forehead": forehead,
        "eye_region": eye_regions["right"] | eye_regions["left"], "nose": nose, "lips": lips,
        "right_eye_region": eye_regions["right"], "left_eye_region": eye_regions["left"],
    }
    out = {name: np.flatnonzero(mask) for name, mask in masks.items()}
    out["right_eyeball"] = np.asarray(mesh.right_eye.eyeball)
    out["left_eyeball"] = np.asarray(mesh.left_eye.eyeball)
    out["mouth_interior"] = mesh.pouch.ravel()
    return out
