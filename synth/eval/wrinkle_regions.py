"""Where the synthetic rig's skin creases, as a pixel mask of any view of a posed head.

The rig's ground-truth head (ground_truth/head, synth.head) darkens its albedo by
``max(expr_k, 0) * wrinkles[k]`` (synth.head_texture: forehead lines, nasolabial folds, glabella lines).
A texel belongs to the wrinkle regions when, for some expression k, its albedo change per unit of expr_k
is at least REGION_LEVEL of that map's largest change: the union of the places the rig can crease, whichever
expression a frame shows. A view's mask is that texel set carried onto the image by rasterizing the posed mesh
(the nearest face per pixel, perspective-correct uv): the pixels where the visible skin is wrinkle skin.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from synth.head import UV_FILE, WRINKLES_FILE, HeadFileError
from tracking.render import rasterize
from training.splat.camera import SplatCamera

REGION_LEVEL = 0.1
"""A texel is wrinkle skin where a wrinkle map changes it by at least this share of that map's peak (0..1)."""


@dataclass(frozen=True, eq=False)
class WrinkleRegions:
    texels: np.ndarray
    """(Ht, Wt) bool: the wrinkle texels of the atlas (rows = v * Ht, v down)."""
    uv: np.ndarray
    """(V, 2) float64 texture coordinates of the head's vertices, v down."""

    @classmethod
    def from_maps(cls, wrinkles: np.ndarray, uv: np.ndarray, level: float = REGION_LEVEL) -> WrinkleRegions:
        """From the (E, Ht, Wt, 3) albedo change per unit expression and the (V, 2) uv."""
        change = np.abs(wrinkles).max(axis=-1)
        peak = change.reshape(len(change), -1).max(axis=1)
        texels = np.zeros(change.shape[1:], dtype=bool)
        for k in np.flatnonzero(peak > 0):
            texels |= change[k] >= level * peak[k]
        return cls(texels=texels, uv=np.asarray(uv, dtype=np.float64))

    @classmethod
    def read(cls, head_dir: Path) -> WrinkleRegions:
        """From a ground-truth head folder (synth.head.write_head's wrinkles.npz and uv.npy)."""
        head_dir = Path(head_dir)
        paths = head_dir / WRINKLES_FILE, head_dir / UV_FILE
        for path in paths:
            if not path.is_file():
                raise HeadFileError(f"{path}: missing (the synthetic rig writes it with its ground-truth head)")
        with np.load(paths[0]) as data:
            if "wrinkles" not in data:
                raise HeadFileError(f"{paths[0]}: key 'wrinkles' is missing")
            wrinkles = data["wrinkles"]
        uv = np.load(paths[1])
        if wrinkles.ndim != 4 or wrinkles.shape[-1] != 3 or uv.ndim != 2 or uv.shape[1] != 2:
            raise HeadFileError(f"{head_dir}: wrinkles {wrinkles.shape} and uv {uv.shape}, expected (E, Ht, Wt, 3) "
                                f"and (V, 2)")
        return cls.from_maps(wrinkles, uv)

    @property
    def fraction(self) -> float:
        """Share of the atlas that is wrinkle skin."""
        return float(self.texels.mean())

    def mask(self, vertices: torch.Tensor, faces: torch.Tensor, camera: SplatCamera) -> torch.Tensor:
        """(H, W) bool: pixels of ``camera`` (integer pixel coordinates at pixel centres) whose nearest face of
        the mesh (``vertices`` (V,3) world, ``faces`` (F,3)) shows wrinkle skin. A head with vertices past the
        rig's (teeth subdivided after tracking) shows no wrinkles on faces that use them."""
        n_uv = len(self.uv)
        if vertices.shape[0] < n_uv:
            raise ValueError(f"wrinkle regions: the posed head has {vertices.shape[0]} vertices, the rig's head "
                             f"{n_uv}; they need the rig's own head model (its topology) to be the one tracked")
        w2c = camera.world_2_cam.to(torch.float64)
        cam = vertices.detach().to(torch.float64) @ w2c[:3, :3].T + w2c[:3, 3]
        frags = rasterize(cam, faces.long(), camera.K.to(torch.float64), camera.height, camera.width,
                          pixel_center=0.0)
        corners = faces.long()[frags.face]
        known = (corners < n_uv).all(dim=1)
        uv = torch.from_numpy(self.uv)[corners.clamp(max=n_uv - 1)]
        at = (frags.pixel_bary.detach()[..., None] * uv).sum(dim=1).numpy()
        h, w = self.texels.shape
        rows = np.clip(np.floor(at[:, 1] * h).astype(np.int64), 0, h - 1)
        cols = np.clip(np.floor(at[:, 0] * w).astype(np.int64), 0, w - 1)
        inside = torch.from_numpy(self.texels[rows, cols]) & known
        image = torch.zeros(camera.height * camera.width, dtype=torch.bool)
        image[frags.pixel[inside]] = True
        return image.view(camera.height, camera.width)
