"""The synthetic head's albedo atlas, its expression wrinkles and the per-vertex uv.

Atlas layout (uv in [0, 1], v down like image rows): the skin chart fills the centred disc
(:func:`synth.head_surface.chart_uv`); three corner squares outside the disc hold the
eyeball (top left), the mouth pouch (bottom left) and the teeth (bottom right). A skin texel
shows the portrait where the frontal camera of the photo saw that point (visible, facing it,
inside the head in the photo), blending into procedural hair (top and back) and skin.
All colours are linear RGB; the photo is converted from sRGB first.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from gsdata.media.srgb import srgb_to_linear
from synth.expressions import N_EXPR, Expr
from synth.head_layout import FaceLayout, _smoothstep
from synth.head_mesh import HeadMesh
from synth.head_photo import sample_image
from synth.head_relief import EYEBALL_RADIUS, Relief
from synth.head_surface import base_normals, base_points, chart_direction, chart_uv, direction_of
from tracking.render import rasterize

ATLAS_SIZE = 512
CORNER = 0.13
"""Side of the corner squares, in uv units (the largest that stays clear of the chart disc)."""
EYE_SQUARE = (0.0, 0.0)
POUCH_SQUARE = (0.0, 1.0 - CORNER)
TEETH_SQUARE = (1.0 - CORNER, 1.0 - CORNER)
IRIS_RADIUS = 0.0058
PUPIL_RADIUS = 0.0021
POUCH_COLOUR = (0.045, 0.010, 0.010)
TEETH_COLOUR = (0.60, 0.56, 0.48)


@dataclass(frozen=True, eq=False)
class Atlas:
    texture: np.ndarray
    """(Ht, Wt, 3) float32 linear albedo."""
    wrinkles: np.ndarray
    """(E, Ht, Wt, 3) float32 albedo change per unit positive expression weight."""


def _square_uv(square: tuple[float, float], local: np.ndarray) -> np.ndarray:
    """Local coordinates in [-1, 1]^2 (N, 2) -> atlas uv inside a corner square (N, 2)."""
    inset = 0.9 * CORNER / 2
    return np.asarray(square) + CORNER / 2 + inset * local


def vertex_uv(mesh: HeadMesh, n_vertices: int) -> np.ndarray:
    """uv (n_vertices, 2) of every vertex of the head; vertices past the mesh (teeth) get the
    teeth square."""
    uv = np.tile(_square_uv(TEETH_SQUARE, np.zeros((1, 2))), (n_vertices, 1))
    n_skin = len(mesh.directions)
    uv[:n_skin] = chart_uv(mesh.directions)
    pouch = mesh.pouch.ravel()
    rows = np.linspace(-0.8, 0.8, mesh.pouch.shape[0])[:, None] * np.ones(mesh.pouch.shape)
    cols = np.linspace(-0.8, 0.8, mesh.pouch.shape[1])[None] * np.ones(mesh.pouch.shape)
    uv[pouch] = _square_uv(POUCH_SQUARE, np.column_stack([cols.ravel(), rows.ravel()]))
    for eye in (mesh.right_eye, mesh.left_eye):
        uv[eye.socket] = chart_uv(direction_of(eye.centre[None]))[0]
        unit = (mesh.vertices[eye.eyeball] - eye.centre) / EYEBALL_RADIUS
        planar = unit[:, :2] * np.array([1.0, -1.0])
        back = unit[:, 2] < 0
        norm = np.maximum(np.linalg.norm(planar, axis=1, keepdims=True), 1e-9)
        planar[back] = np.where(norm[back] > 1e-6, planar[back] / norm[back], np.array([1.0, 0.0]))
        uv[eye.eyeball] = _square_uv(EYE_SQUARE, planar)
    return uv


def _texel_uv(size: int) -> np.ndarray:
    centres = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(centres, centres)
    return np.column_stack([u.ravel(), v.ravel()])


def _frontal_depth(mesh: HeadMesh, layout: FaceLayout, shape: tuple[int, int]) -> np.ndarray:
    """Front-most skin z seen along -z, per photo pixel (H, W); -inf where no skin is seen."""
    portrait = layout.portrait
    skin_faces = mesh.faces[mesh.skin[mesh.faces].all(axis=1)]
    distance = 20.0
    focal = distance * portrait.scale
    v = mesh.vertices
    cam = np.column_stack([v[:, 0], -v[:, 1], distance - v[:, 2]])
    K = torch.tensor([[focal, 0.0, portrait.u0], [0.0, focal, portrait.v0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    frags = rasterize(torch.tensor(cam), torch.tensor(skin_faces), K, shape[0], shape[1], 0.01)
    depth = frags.depth.numpy()
    return np.where(frags.mask.numpy(), distance - depth, -np.inf)


def _photo_region(layout: FaceLayout) -> np.ndarray:
    """Soft mask (H, W) of the photo pixels that show the head: face and hair, not the neck
    below the jaw or the background."""
    portrait = layout.portrait
    p = portrait.landmarks
    h, w = portrait.image.shape[:2]
    jaw = p[0:17]
    centre = np.array([(p[0, 0] + p[16, 0]) / 2, p[27, 1]])
    radius_x = (p[16, 0] - p[0, 0]) / 2 * 1.25
    radius_y = (p[8, 1] - p[27, 1]) * 1.1
    angles = np.linspace(0.0, np.pi, 25)
    top = np.column_stack([centre[0] + radius_x * np.cos(angles), centre[1] - radius_y * np.sin(angles)])
    sides = [np.array([[p[16, 0] + 0.3 * radius_x, p[16, 1]]]), top, np.array([[p[0, 0] - 0.3 * radius_x, p[0, 1]]])]
    polygon = np.concatenate([jaw, *sides]).astype(np.float32)
    mask = np.zeros((h, w), dtype=np.float32)
    cv2.fillPoly(mask, [np.round(polygon * 4).astype(np.int32)], 1.0, shift=2)
    return cv2.GaussianBlur(mask, (0, 0), 1.5)


def _patch_colour(layout: FaceLayout, centre: np.ndarray, half: int) -> np.ndarray:
    image = layout.portrait.image
    c = np.round(centre).astype(int)
    patch = image[c[1] - half:c[1] + half + 1, c[0] - half:c[0] + half + 1].reshape(-1, 3)
    return srgb_to_linear(np.median(patch, axis=0) / 255.0)


def _noise(rng: np.random.Generator, size: int, sigma: tuple[float, float]) -> np.ndarray:
    """Zero-mean, unit-std blurred noise (size, size); sigma is (x, y) in texels."""
    field = cv2.GaussianBlur(rng.standard_normal((size, size)).astype(np.float32), (0, 0),
                             sigmaX=sigma[0], sigmaY=sigma[1])
    return field / max(float(field.std()), 1e-6)


def hair_height(d: np.ndarray) -> np.ndarray:
    """Height (N,) above which the skin at directions (N, 3) is hair: a bob covering the ears,
    down to the nape at the back, the photo's hairline in front."""
    return -0.035 - 0.03 * np.maximum(-d[:, 2], 0.0) + 0.13 * np.maximum(d[:, 2], 0.0) ** 2


def _skin_texels(layout: FaceLayout, relief: Relief, mesh: HeadMesh, rng: np.random.Generator,
                 size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Colours (N, 3) of the chart texels, their mask in the atlas (size * size,), their
    geometric photo coordinates (N, 2) and lower-side flags (N,)."""
    portrait = layout.portrait
    uv = _texel_uv(size)
    d, inside = chart_direction(uv)
    d = d[inside]
    base = base_points(d)
    geometric = portrait.to_photo(base[:, :2])
    lower = layout.is_lower(geometric)
    z = relief.skin_z(geometric, base)
    photo_xy = layout.to_photo(geometric, lower)
    photo = portrait.sample_linear(photo_xy)

    front = _frontal_depth(mesh, layout, portrait.image.shape[:2])
    col = np.clip(np.floor(geometric[:, 0]).astype(int), 0, front.shape[1] - 1)
    row = np.clip(np.floor(geometric[:, 1]).astype(int), 0, front.shape[0] - 1)
    visible = _smoothstep(-0.012, -0.008, z - front[row, col])
    facing = _smoothstep(0.15, 0.45, base_normals(d)[:, 2])
    region = sample_image(_photo_region(layout), photo_xy)
    w_photo = (visible * facing * region)[:, None]

    lm = portrait.landmarks
    hair = _patch_colour(layout, np.array([lm[27, 0], lm[19, 1] - 35.0]), 6)
    skin = _patch_colour(layout, (lm[1] + lm[31]) / 2 + np.array([0.0, 2.0]), 3)
    # the photo's neck is in the chin's shadow: a darker neck keeps the jaw line visible
    neck = 0.55 * skin
    hair_line = hair_height(d)
    w_hair = _smoothstep(hair_line - 0.004, hair_line + 0.004, base[:, 1])[:, None]
    w_neck = _smoothstep(-0.07, -0.11, base[:, 1])[:, None]
    strands = _noise(rng, size, (0.7, 5.0)).ravel()[inside]
    grain = _noise(rng, size, (0.8, 0.8)).ravel()[inside]
    hair_colour = hair * (1.0 + 0.22 * strands)[:, None]
    skin_colour = ((1 - w_neck) * skin + w_neck * neck) * (1.0 + 0.03 * grain)[:, None]
    procedural = w_hair * hair_colour + (1 - w_hair) * skin_colour
    colour = w_photo * photo + (1 - w_photo) * procedural
    return np.clip(colour, 0.0, 1.0).astype(np.float32), inside, geometric, lower


def _fill_square(texture: np.ndarray, square: tuple[float, float], colour_of) -> None:
    """Paint a corner square of the atlas (Ht, Wt, 3) with colour_of(local (N, 2)) -> (N, 3)."""
    size = texture.shape[0]
    i0, j0, n = round(square[1] * size), round(square[0] * size), round(CORNER * size)
    u, v = np.meshgrid((j0 + np.arange(n) + 0.5) / size, (i0 + np.arange(n) + 0.5) / size)
    local = (np.column_stack([u.ravel(), v.ravel()]) - np.asarray(square) - CORNER / 2) / (0.9 * CORNER / 2)
    texture[i0:i0 + n, j0:j0 + n] = colour_of(local).reshape(n, n, 3)


def _eyeball_colour(layout: FaceLayout, rng: np.random.Generator):
    portrait = layout.portrait
    pixels = []
    for eye in (layout.right_eye, layout.left_eye):
        ys, xs = np.mgrid[0:portrait.image.shape[0], 0:portrait.image.shape[1]]
        g = np.column_stack([xs.ravel() + 0.5, ys.ravel() + 0.5])
        pixels.append(portrait.image.reshape(-1, 3)[eye.inside(g)])
    pixels = np.concatenate(pixels).astype(np.float64)
    brightness = pixels.sum(1)
    iris = srgb_to_linear(np.median(pixels[brightness <= np.quantile(brightness, 0.35)], axis=0) / 255.0)
    sclera = np.array([0.62, 0.58, 0.54])
    streak_phase = rng.uniform(0, 2 * np.pi, 3)

    def colour_of(local: np.ndarray) -> np.ndarray:
        rho = np.linalg.norm(local, axis=1) * EYEBALL_RADIUS
        angle = np.arctan2(local[:, 1], local[:, 0])
        streaks = 1.0 + 0.18 * sum(np.sin((7 + 5 * k) * angle + streak_phase[k]) for k in range(3)) / 3
        limbus = 1.0 - 0.5 * _smoothstep(IRIS_RADIUS - 0.0012, IRIS_RADIUS, rho)
        iris_part = iris * (streaks * limbus)[:, None]
        pink = np.array([0.55, 0.36, 0.33])
        white = sclera + (pink - sclera) * _smoothstep(0.8, 1.0, rho / EYEBALL_RADIUS)[:, None]
        in_iris = _smoothstep(IRIS_RADIUS + 0.0002, IRIS_RADIUS - 0.0002, rho)[:, None]
        in_pupil = _smoothstep(PUPIL_RADIUS + 0.0002, PUPIL_RADIUS - 0.0002, rho)[:, None]
        colour = in_iris * iris_part + (1 - in_iris) * white
        return in_pupil * 0.01 + (1 - in_pupil) * colour

    return colour_of


def _line(distance: np.ndarray, width: float) -> np.ndarray:
    return np.exp(-0.5 * (distance / width) ** 2)


def _wrinkle_masks(layout: FaceLayout, geometric: np.ndarray) -> dict[Expr, np.ndarray]:
    """Darkening strength in [0, 1] per chart texel (N,) for the expressions that crease the skin."""
    portrait = layout.portrait
    lm = layout.geometric_landmarks
    mm = portrait.scale / 1000.0
    x, y = geometric[:, 0], geometric[:, 1]
    brow = np.interp(x, lm[17:27, 0], lm[17:27, 1])
    span = _smoothstep(lm[17, 0] - 2, lm[17, 0] + 8 * mm, x) * _smoothstep(lm[26, 0] + 2, lm[26, 0] - 8 * mm, x)
    forehead = sum(_line(y - (brow - h * mm - 0.6 * mm * np.sin(0.05 * x / mm + k)), 0.45 * mm)
                   for k, h in enumerate((7.0, 10.5, 14.0, 17.5)))
    masks = {Expr.BROW_RAISE: 0.55 * span * np.clip(forehead, 0.0, 1.0)}
    folds = np.zeros(len(geometric))
    for wing, corner, side in ((lm[31], lm[48], -1.0), (lm[35], lm[54], 1.0)):
        start = wing + np.array([side * 2.5 * mm, -1.0 * mm])
        end = corner + np.array([side * 6.0 * mm, 9.0 * mm])
        t = np.linspace(0.0, 1.0, 24)[:, None]
        bulge = np.array([side * 4.0 * mm, 0.0]) * (4 * t * (1 - t))
        curve = (1 - t) * start + t * end + bulge
        dist = np.min(np.linalg.norm(geometric[:, None] - curve[None], axis=2), axis=1)
        folds = np.maximum(folds, _line(dist, 0.9 * mm))
    masks[Expr.SMILE] = 0.5 * folds
    mid = (lm[21, 0] + lm[22, 0]) / 2
    glabella = sum(_line(x - (mid + s * 3.5 * mm), 0.5 * mm) for s in (-1.0, 1.0))
    height = (_smoothstep(brow.max() + 2 * mm, brow.max() - 2 * mm, y)
              * _smoothstep(brow.min() - 14 * mm, brow.min() - 6 * mm, y))
    masks[Expr.BROW_LOWER] = 0.45 * glabella * height
    return masks


def build_atlas(layout: FaceLayout, relief: Relief, mesh: HeadMesh, seed: int, size: int = ATLAS_SIZE) -> Atlas:
    """The albedo atlas and wrinkle deltas; ``seed`` varies only the procedural noise."""
    rng = np.random.default_rng(seed)
    texture = np.zeros((size * size, 3), dtype=np.float32)
    colours, inside, geometric, _ = _skin_texels(layout, relief, mesh, rng, size)
    texture[inside] = colours
    wrinkles = np.zeros((N_EXPR, size * size, 3), dtype=np.float32)
    for expr, strength in _wrinkle_masks(layout, geometric).items():
        wrinkles[expr, inside] = -(strength[:, None] * colours).astype(np.float32)
    texture = texture.reshape(size, size, 3)
    pouch = np.asarray(POUCH_COLOUR)
    teeth = np.asarray(TEETH_COLOUR)
    _fill_square(texture, POUCH_SQUARE, lambda local: np.tile(pouch, (len(local), 1)))
    _fill_square(texture, TEETH_SQUARE,
                 lambda local: np.tile(teeth, (len(local), 1)) * (1 - 0.15 * np.abs(local[:, 1:2])))
    _fill_square(texture, EYE_SQUARE, _eyeball_colour(layout, rng))
    return Atlas(texture=np.clip(texture, 0.0, 1.0).astype(np.float32),
                 wrinkles=wrinkles.reshape(N_EXPR, size, size, 3))
