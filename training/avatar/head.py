"""The FLAME head the avatar is bound to: teeth added and subdivided, posed per timestep.

Our `models/flame/` already has GaussianAvatars' teeth, four-way subdivided (tracking's `flame-model`);
FLAME as downloaded (VHAP / GaussianAvatars users) gets teeth added here, and the subdivision when asked.
New vertices the subdivision adds after tracking have no static offset (zeros). Which faces get an
initial Gaussian: all of them; without the mouth subdivision, of a subdivided teeth face only its centre
child (one Gaussian per original teeth face, as without the subdivision).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from tracking.flame import FlameAssets, FlameLayer, add_teeth, load_flame_dir, subdivide_region
from tracking.flame.subdivision import region_faces
from training.avatar.dataset import AvatarDataError, FlameParams


def subdivided_teeth(assets: FlameAssets) -> np.ndarray | None:
    """(3k,) ids of the corner children when the teeth faces were split by `subdivide_region` (the centre
    child kept at the face's index, the three corners appended last), else None."""
    if "teeth" not in assets.masks:
        return None
    teeth = region_faces(assets, "teeth")
    n, k = assets.n_faces, len(teeth) // 4
    if k == 0 or len(teeth) % 4 or not np.isin(np.arange(n - 3 * k, n), teeth).all():
        return None
    f = assets.f
    centres = np.setdiff1d(teeth, np.arange(n - 3 * k, n))
    if len(centres) != k:
        return None
    first_corner = f[n - 3 * k:n - 2 * k]  # (a, m_ab, m_ca) of each centre (m_ab, m_bc, m_ca)
    if not (np.array_equal(first_corner[:, 1], f[centres, 0]) and np.array_equal(first_corner[:, 2], f[centres, 2])):
        return None
    return np.arange(n - 3 * k, n)


@dataclass(frozen=True, eq=False)
class AvatarHead:
    """The FLAME layer and which faces start with a Gaussian."""

    layer: FlameLayer
    faces: torch.Tensor
    """(F,3) long."""
    initial_faces: np.ndarray
    """Face ids that get one Gaussian each at initialisation."""
    subdivided: bool

    @classmethod
    def from_dir(cls, flame_dir: Path, subdivide: bool) -> AvatarHead:
        assets = load_flame_dir(flame_dir)
        if "teeth" not in assets.masks:
            assets = add_teeth(assets)
        corners = subdivided_teeth(assets)
        if subdivide and corners is None:
            assets = subdivide_region(assets, "teeth")
            corners = subdivided_teeth(assets)
        initial = np.arange(assets.n_faces)
        if not subdivide and corners is not None:
            initial = np.setdiff1d(initial, corners)
        return cls(layer=FlameLayer(assets), faces=torch.tensor(np.array(assets.f), dtype=torch.long),
                   initial_faces=initial, subdivided=subdivide and corners is not None)

    def check(self, params: FlameParams, where: Path) -> None:
        """Refuse parameters that do not fit this head, naming the folder."""
        n_v = self.layer.n_vertices
        if params.static_offset is not None and params.static_offset.shape[1] > n_v:
            raise AvatarDataError(f"{where}: static_offset has {params.static_offset.shape[1]} vertices, the head "
                                  f"model {n_v}; use the FLAME folder the tracking used")
        if params.expr.shape[1] > self.layer.n_expr or params.shape.shape[0] > self.layer.n_shape:
            raise AvatarDataError(f"{where}: {params.expr.shape[1]} expression / {params.shape.shape[0]} shape "
                                  f"coefficients, the head model has {self.layer.n_expr} / {self.layer.n_shape}")

    def vertices(self, params: FlameParams, timestep: int) -> torch.Tensor:
        """(V,3) posed vertices of one timestep."""
        frame = params.frame(timestep)
        expr = _pad(frame["expr"], self.layer.n_expr)
        shape = _pad(frame["shape"][None], self.layer.n_shape)
        offset = frame["static_offset"]
        if offset is not None and offset.shape[1] < self.layer.n_vertices:
            offset = torch.cat([offset, offset.new_zeros(1, self.layer.n_vertices - offset.shape[1], 3)], 1)
        with torch.no_grad():
            out = self.layer(shape=shape, expr=expr, rotation=frame["rotation"], neck_pose=frame["neck_pose"],
                             jaw_pose=frame["jaw_pose"], eyes_pose=frame["eyes_pose"],
                             translation=frame["translation"], static_offset=offset)
        return out.vertices[0]


def _pad(values: torch.Tensor, width: int) -> torch.Tensor:
    return torch.nn.functional.pad(values, (0, width - values.shape[-1]))
