"""Gaussian PLY files: the 3DGS layout, plus GaussianAvatars' ``binding_0`` column, as numpy arrays.

Written exactly as GaussianAvatars' `GaussianModel.save_ply` writes them (plyfile, one binary
little-endian ``vertex`` element, every property float32, including ``binding_0``), in the order of
its `construct_list_of_attributes`: x, y, z, nx, ny, nz (zeros), f_dc_0..2, f_rest_* (channel-major:
f_rest_{c (K-1) + k} is coefficient k+1 of channel c), opacity (logit), scale_0..2 (log), rot_0..3
(w, x, y, z as stored, not normalised), binding_0 (face index, only when bound). Values are the
optimised, pre-activation ones; for a bound Gaussian GaussianAvatars stores its position, scale and
rotation in the face's frame. Reading follows its `load_ply`: f_rest, scale, rot and binding columns
are sorted by their index; binding becomes int32.

The trainer (`training.splat.ply`) and the viewer (`gsdata.view.splats`) both read and write through
this module.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement, PlyParseError

from gsdata.atomic import write_bytes

SH_C0 = 0.28209479177387814
"""The degree-0 real spherical harmonic, 1 / (2 sqrt(pi)): colour = 0.5 + SH_C0 * f_dc."""


class PlyFormatError(ValueError):
    """A PLY file is not a Gaussian PLY this module can read."""


@dataclass(frozen=True)
class SplatPly:
    """N Gaussians as a PLY stores them (pre-activation values; float64 in memory)."""

    means: np.ndarray
    """(N, 3) positions (in the bound face's frame when `binding` is set, else world)."""
    sh: np.ndarray
    """(N, K, 3) SH coefficients per colour channel, K = (degree + 1)^2; K = 1 is plain colour."""
    opacity_logits: np.ndarray
    """(N,) logit of the opacity."""
    log_scales: np.ndarray
    """(N, 3) log of the axis scales."""
    quats: np.ndarray
    """(N, 4) rotations (w, x, y, z), as stored: not normalised."""
    binding: np.ndarray | None = None
    """(N,) int32 FLAME face index of each Gaussian (GaussianAvatars), or None."""

    @property
    def rgb(self) -> np.ndarray:
        """(N, 3) colour in [0, 1] from the SH DC term."""
        return np.clip(0.5 + SH_C0 * self.sh[:, 0, :], 0.0, 1.0)

    @property
    def opacity(self) -> np.ndarray:
        """(N,) opacity in [0, 1]."""
        return 1.0 / (1.0 + np.exp(-self.opacity_logits))


def attribute_names(sh_coeffs: int, bound: bool) -> list[str]:
    """Column names in GaussianAvatars' order for K SH coefficients per channel."""
    names = ["x", "y", "z", "nx", "ny", "nz"] + [f"f_dc_{i}" for i in range(3)]
    names += [f"f_rest_{i}" for i in range(3 * (sh_coeffs - 1))]
    names += ["opacity"] + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)]
    return names + (["binding_0"] if bound else [])


def encode_splat_ply(splats: SplatPly) -> bytes:
    """The PLY file's bytes."""
    n, k = splats.sh.shape[0], splats.sh.shape[1]
    columns = [splats.means.reshape(n, 3), np.zeros((n, 3)), splats.sh[:, 0, :],
               splats.sh[:, 1:, :].transpose(0, 2, 1).reshape(n, 3 * (k - 1)), splats.opacity_logits.reshape(n, 1),
               splats.log_scales.reshape(n, 3), splats.quats.reshape(n, 4)]
    bound = splats.binding is not None
    if bound:
        columns.append(np.asarray(splats.binding).reshape(n, 1).astype(np.float64))
    values = np.concatenate(columns, axis=1)
    names = attribute_names(k, bound)
    elements = np.empty(n, dtype=[(name, "f4") for name in names])
    for i, name in enumerate(names):
        elements[name] = values[:, i]
    buffer = io.BytesIO()
    PlyData([PlyElement.describe(elements, "vertex")], byte_order="<").write(buffer)
    return buffer.getvalue()


def write_splat_ply(path: Path, splats: SplatPly) -> None:
    """Write `splats` to `path` atomically (GaussianAvatars layout; see the module docstring)."""
    write_bytes(Path(path), encode_splat_ply(splats))


def _sorted_columns(vertex, prefix: str) -> list[str]:
    names = [p.name for p in vertex.properties if p.name.startswith(prefix)]
    try:
        return sorted(names, key=lambda name: int(name.split("_")[-1]))
    except ValueError as error:
        raise PlyFormatError(f"column names {names} do not end in an index") from error


def read_splat_ply(path: Path) -> SplatPly:
    """Read a 3DGS / GaussianAvatars Gaussian PLY, checking its columns and values."""
    path = Path(path)
    try:
        vertex = PlyData.read(str(path))["vertex"]
    except (OSError, KeyError, ValueError, TypeError, IndexError, PlyParseError) as error:
        raise PlyFormatError(f"{path}: not a readable PLY with a 'vertex' element ({error})") from error
    present = {p.name for p in vertex.properties}
    required = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"]
    groups = {prefix: _sorted_columns(vertex, prefix) for prefix in ("f_rest_", "scale_", "rot", "binding")}
    missing = [name for name in required if name not in present]
    if missing or len(groups["scale_"]) != 3 or len(groups["rot"]) != 4:
        raise PlyFormatError(f"{path}: not a Gaussian PLY: missing {missing or ''} "
                             f"(scale columns {groups['scale_']}, rot columns {groups['rot']}; expected 3 and 4)")
    rest = len(groups["f_rest_"])
    k = rest // 3 + 1
    if rest % 3 or math.isqrt(k) ** 2 != k or k > 16:
        raise PlyFormatError(f"{path}: {rest} f_rest columns is not 3 ((degree+1)^2 - 1) for an SH degree <= 3")
    n = vertex.count

    def stack(names: list[str]) -> np.ndarray:
        if not names:
            return np.zeros((n, 0))
        return np.stack([np.asarray(vertex[name], dtype=np.float64) for name in names], axis=1)

    sh = np.concatenate([stack(["f_dc_0", "f_dc_1", "f_dc_2"])[:, None, :],
                         stack(groups["f_rest_"]).reshape(n, 3, k - 1).transpose(0, 2, 1)], axis=1)
    binding = None
    if groups["binding"]:
        if len(groups["binding"]) != 1:
            raise PlyFormatError(f"{path}: expected one binding column, got {groups['binding']}")
        faces = stack(groups["binding"])[:, 0]
        bad = np.flatnonzero(~np.isfinite(faces) | (faces < 0) | (faces != np.round(faces)))
        if len(bad):
            raise PlyFormatError(f"{path}: vertex {int(bad[0])}: binding {faces[bad[0]]} is not a face index")
        binding = faces.astype(np.int32)
    values = stack(["x", "y", "z"] + groups["scale_"] + groups["rot"] + ["opacity"])
    if not np.all(np.isfinite(values)) or not np.all(np.isfinite(sh)):
        bad = int(np.flatnonzero(~np.isfinite(values).all(1) | ~np.isfinite(sh).reshape(n, -1).all(1))[0])
        raise PlyFormatError(f"{path}: vertex {bad} has a non-finite value")
    return SplatPly(means=values[:, 0:3], log_scales=values[:, 3:6], quats=values[:, 6:10],
                    opacity_logits=values[:, 10], sh=sh, binding=binding)
