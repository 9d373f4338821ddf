"""The synthetic rig's head: a small FLAME-format morphable head wearing a real portrait.

``build_head`` lays the astronaut photo (scikit-image) onto a closed head with neck, mouth slit,
mouth pouch, teeth (GaussianAvatars style, subdivided) and eyeballs, and rigs it with FLAME's
five joints, N_SHAPE identity and N_EXPR expression components (:mod:`synth.expressions`).
The 68 landmarks dlib finds on the photo are embedded where the photo shows them on the mesh,
so a detector run on a render of the head finds them at the embedded points.

Files written by :func:`write_head`: ``flame2023.pkl``, ``FLAME_masks.pkl`` and
``landmark_embedding.npy`` (:func:`tracking.flame.save_flame_dir`), ``texture.png`` (16-bit,
sRGB-encoded albedo), ``wrinkles.npz`` (``wrinkles``: (E, Ht, Wt, 3) float32), ``uv.npy``
((V, 2) float64, v down) and ``lip_rings.npy`` ((2, n) int64 upper, lower ring vertex ids).
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import scipy.sparse as sp

from gsdata.media.image import write_png
from gsdata.media.srgb import linear_to_srgb, srgb_to_linear
from synth.expressions import N_EXPR, N_SHAPE
from synth.head_layout import FaceLayout, face_layout
from synth.head_mesh import HeadMesh, build_mesh
from synth.head_photo import astronaut_portrait
from synth.head_relief import face_relief
from synth.head_rig import (
    KINTREE,
    expression_basis,
    joint_regressor,
    region_masks,
    rest_joints,
    shape_basis,
    skinning_weights,
)
from synth.head_texture import build_atlas, vertex_uv
from tracking.flame import (
    FlameAssets,
    LandmarkEmbedding,
    LipRings,
    TeethProportions,
    add_teeth,
    load_flame_dir,
    save_flame_dir,
    subdivide_region,
)

log = logging.getLogger(__name__)

TEETH = TeethProportions(depth=0.9, gap=-0.12, lower_setback=0.35, height=0.9, thickness=0.6)
"""Teeth placement in units of the closed lips' height (the outer lip rings' distance); the
negative gap overlaps the incisors (an overbite) so the upper teeth show below the upper lip."""
DYNAMIC_BINS = 79
"""Yaw bins of the dynamic contour embedding, as FLAME's."""
TEXTURE_FILE = "texture.png"
WRINKLES_FILE = "wrinkles.npz"
UV_FILE = "uv.npy"
LIP_RINGS_FILE = "lip_rings.npy"


class HeadFileError(ValueError):
    """A head folder lacks a file or holds one of the wrong shape."""


@dataclass(frozen=True, eq=False)
class SyntheticHead:
    """A FLAME-format head with its texture atlas."""

    assets: FlameAssets
    """version 'synthetic', n_shape = N_SHAPE, n_expr = N_EXPR, teeth added and subdivided."""
    uv: np.ndarray
    """(V, 2) float64 texture coordinates per vertex in [0, 1]; image convention, v down
    (row = v * Ht). Renderers with OBJ's v-up convention take (u, 1 - v)."""
    texture: np.ndarray
    """(Ht, Wt, 3) float32 linear RGB albedo in [0, 1]."""
    wrinkles: np.ndarray
    """(E, Ht, Wt, 3) float32 albedo change per unit of each positive expression weight."""
    lip_rings: LipRings
    """The outer lip rings the teeth were built from."""

    def albedo(self, expr: np.ndarray) -> np.ndarray:
        """Expression-dependent albedo: texture + sum_k max(expr_k, 0) wrinkles_k, clipped to
        [0, 1]. expr: (E,) -> (Ht, Wt, 3) float32."""
        expr = np.asarray(expr, dtype=np.float32)
        if expr.shape != (self.wrinkles.shape[0],):
            raise ValueError(f"SyntheticHead.albedo: expr shape {expr.shape}, expected ({self.wrinkles.shape[0]},)")
        image = self._clipped_texture.copy()
        boxes = [(k, box) for k in np.flatnonzero(expr > 0) if (box := self._wrinkle_boxes[k]) is not None]
        # a wrinkle map is zero outside its box, so only the boxes change (and need clipping)
        for _, (r0, r1, c0, c1) in boxes:
            image[r0:r1, c0:c1] = self.texture[r0:r1, c0:c1]
        for k, (r0, r1, c0, c1) in boxes:
            image[r0:r1, c0:c1] += expr[k] * self.wrinkles[k, r0:r1, c0:c1]
        for _, (r0, r1, c0, c1) in boxes:
            np.clip(image[r0:r1, c0:c1], 0.0, 1.0, out=image[r0:r1, c0:c1])
        return image

    @functools.cached_property
    def _clipped_texture(self) -> np.ndarray:
        """(Ht, Wt, 3) float32: the albedo where no wrinkle is active."""
        return np.clip(self.texture, 0.0, 1.0).astype(np.float32)

    @functools.cached_property
    def _wrinkle_boxes(self) -> tuple[tuple[int, int, int, int] | None, ...]:
        """Per expression, the texel box (r0, r1, c0, c1) outside which its wrinkle map is zero
        (None for an all-zero map)."""
        boxes = []
        for wrinkle in self.wrinkles:
            rows, cols = np.nonzero(np.any(wrinkle != 0, axis=2))
            boxes.append((int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1)
                         if rows.size else None)
        return tuple(boxes)


def _barycentric_2d(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Barycentrics of a 2-D point (2,) in triangles (F, 3, 2) -> (F, 3)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, points - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    den = np.where(np.abs(den) < 1e-12, 1e-12, den)
    w1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    w2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    return np.column_stack([1 - w1 - w2, w1, w2])


def embed_landmarks(mesh: HeadMesh, layout: FaceLayout) -> LandmarkEmbedding:
    """The portrait's 68 landmarks as faces + barycentrics, each on the front-facing skin face
    that holds its geometric position (on its side of the mouth slit), where the texture shows
    the photo's landmark."""
    photo = mesh.geometric
    faces = mesh.faces
    v = mesh.vertices
    normal_z = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])[:, 2]
    corners = np.zeros(len(v), dtype=bool)
    corners[[mesh.slit_upper[0], mesh.slit_upper[-1]]] = True
    skin_face = mesh.skin[faces].all(axis=1) & (normal_z > 0)
    lower_face = (mesh.lower[faces] | corners[faces]).all(axis=1)
    upper_face = (~mesh.lower[faces] | corners[faces]).all(axis=1)
    face_ids = np.zeros(68, dtype=np.int64)
    bary = np.zeros((68, 3))
    for k, point in enumerate(layout.geometric_landmarks):
        allowed = np.flatnonzero(skin_face & (lower_face if layout.lower_landmark[k] else upper_face))
        w = _barycentric_2d(point, photo[faces[allowed]])
        violation = np.maximum(-w, 0.0).sum(1)
        inside = violation < 1e-9
        if inside.any():
            depth = (w * v[faces[allowed], 2]).sum(1)
            best = int(np.flatnonzero(inside)[np.argmax(depth[inside])])
        else:
            best = int(np.argmin(violation))
        chosen = np.clip(w[best], 0.0, None)
        face_ids[k] = allowed[best]
        bary[k] = chosen / chosen.sum()
    return LandmarkEmbedding(
        faces_idx=face_ids, bary_coords=bary,
        static_faces_idx=face_ids[17:], static_bary_coords=bary[17:],
        dynamic_faces_idx=np.tile(face_ids[:17], (DYNAMIC_BINS, 1)),
        dynamic_bary_coords=np.tile(bary[:17], (DYNAMIC_BINS, 1, 1)),
        source="synthetic head",
    )


def build_head(seed: int = 0) -> SyntheticHead:
    """The synthetic head; ``seed`` varies only the procedural texture noise."""
    layout = face_layout(astronaut_portrait())
    relief = face_relief(layout)
    mesh = build_mesh(layout, relief)
    joints = rest_joints(mesh)
    regressor = joint_regressor(mesh, joints)
    shapedirs = np.concatenate([shape_basis(mesh, relief), expression_basis(mesh, layout, relief)], axis=2)
    assets = FlameAssets(
        v_template=mesh.vertices, f=mesh.faces, shapedirs=shapedirs,
        posedirs=np.zeros((len(mesh.vertices), 3, 36)), J_regressor=sp.csc_matrix(regressor),
        weights=skinning_weights(mesh, layout, relief), kintree_table=KINTREE,
        n_shape=N_SHAPE, n_expr=N_EXPR, version="synthetic",
        landmarks=embed_landmarks(mesh, layout), masks=region_masks(mesh, layout, relief), source="synthetic head",
    )
    rings = LipRings(upper=tuple(int(i) for i in mesh.lip_upper), lower=tuple(int(i) for i in mesh.lip_lower))
    assets = subdivide_region(add_teeth(assets, rings, TEETH), "teeth")
    atlas = build_atlas(layout, relief, mesh, seed)
    log.debug("synthetic head: %d vertices, %d faces", assets.n_vertices, assets.n_faces)
    return SyntheticHead(assets=assets, uv=vertex_uv(mesh, assets.n_vertices), texture=atlas.texture,
                         wrinkles=atlas.wrinkles, lip_rings=rings)


def write_head(head: SyntheticHead, folder: str | Path) -> Path:
    """Write the head's files (module docstring) into ``folder``."""
    folder = Path(folder)
    save_flame_dir(head.assets, folder)
    encoded = np.round(linear_to_srgb(head.texture) * 65535.0).astype(np.uint16)
    write_png(folder / TEXTURE_FILE, encoded)
    np.savez_compressed(folder / WRINKLES_FILE, wrinkles=head.wrinkles)
    np.save(folder / UV_FILE, head.uv)
    np.save(folder / LIP_RINGS_FILE, np.array([head.lip_rings.upper, head.lip_rings.lower], dtype=np.int64))
    return folder


def _require(path: Path) -> Path:
    if not path.is_file():
        raise HeadFileError(f"{path}: missing (written by synth.head.write_head)")
    return path


def read_head(folder: str | Path) -> SyntheticHead:
    """Read a folder written by :func:`write_head`. The texture comes back to within the
    16-bit sRGB quantisation; every other array exactly."""
    folder = Path(folder)
    assets = load_flame_dir(folder)
    image = cv2.imread(str(_require(folder / TEXTURE_FILE)), cv2.IMREAD_UNCHANGED)
    if image is None or image.dtype != np.uint16 or image.ndim != 3:
        raise HeadFileError(f"{folder / TEXTURE_FILE}: expected a 16-bit RGB PNG")
    texture = srgb_to_linear(image[:, :, ::-1] / 65535.0).astype(np.float32)
    with np.load(_require(folder / WRINKLES_FILE)) as data:
        if "wrinkles" not in data:
            raise HeadFileError(f"{folder / WRINKLES_FILE}: key 'wrinkles' is missing")
        wrinkles = data["wrinkles"]
    uv = np.load(_require(folder / UV_FILE))
    rings = np.load(_require(folder / LIP_RINGS_FILE))
    if wrinkles.shape != (assets.n_expr, *texture.shape):
        raise HeadFileError(f"{folder / WRINKLES_FILE}: wrinkles shape {wrinkles.shape}, "
                            f"expected ({assets.n_expr}, {', '.join(map(str, texture.shape))})")
    if uv.shape != (assets.n_vertices, 2):
        raise HeadFileError(f"{folder / UV_FILE}: shape {uv.shape}, expected ({assets.n_vertices}, 2)")
    if rings.ndim != 2 or rings.shape[0] != 2:
        raise HeadFileError(f"{folder / LIP_RINGS_FILE}: shape {rings.shape}, expected (2, n)")
    lip_rings = LipRings(upper=tuple(int(i) for i in rings[0]), lower=tuple(int(i) for i in rings[1]))
    return SyntheticHead(assets=assets, uv=uv, texture=texture, wrinkles=wrinkles, lip_rings=lip_rings)
