"""Gaussian PLY files: the 3DGS layout, plus GaussianAvatars' ``binding_0`` column.

Written exactly as GaussianAvatars' `GaussianModel.save_ply` writes them (plyfile, one binary
little-endian ``vertex`` element, every property float32, including ``binding_0``), in the order of
its `construct_list_of_attributes`: x, y, z, nx, ny, nz (zeros), f_dc_0..2, f_rest_* (channel-major:
f_rest_{c (K-1) + k} is coefficient k+1 of channel c), opacity (logit), scale_0..2 (log), rot_0..3
(w, x, y, z as stored, not normalised), binding_0 (face index, only when bound). Values are the
optimised, pre-activation ones; for a bound Gaussian GaussianAvatars stores its position, scale and
rotation in the face's frame, which is what `Gaussians.means` etc. then hold. Reading follows its
`load_ply`: f_rest, scale, rot and binding columns are sorted by their index; binding becomes int32.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import torch
from plyfile import PlyData, PlyElement, PlyParseError

from gsdata.atomic import write_bytes
from training.splat.gaussians import Gaussians
from training.splat.reference import SH_C0


class PlyFormatError(ValueError):
    """A PLY file is not a Gaussian PLY this module can read."""


def attribute_names(sh_coeffs: int, bound: bool) -> list[str]:
    """Column names in GaussianAvatars' order for K SH coefficients per channel."""
    names = ["x", "y", "z", "nx", "ny", "nz"] + [f"f_dc_{i}" for i in range(3)]
    names += [f"f_rest_{i}" for i in range(3 * (sh_coeffs - 1))]
    names += ["opacity"] + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)]
    return names + (["binding_0"] if bound else [])


def sh_coefficients(gaussians: Gaussians) -> np.ndarray:
    """(N,K,3) SH coefficients; plain RGB becomes degree-0 SH (3DGS's RGB2SH: (rgb - 0.5) / C0)."""
    if gaussians.sh is not None:
        return gaussians.sh.detach().cpu().double().numpy()
    return ((gaussians.rgb.detach().cpu().double().numpy() - 0.5) / SH_C0)[:, None, :]


def encode_ply(gaussians: Gaussians) -> bytes:
    """The PLY file's bytes."""
    sh = sh_coefficients(gaussians)
    n, k = sh.shape[0], sh.shape[1]
    as_np = lambda t: t.detach().cpu().double().numpy().reshape(n, -1)  # noqa: E731
    columns = [as_np(gaussians.means), np.zeros((n, 3)), sh[:, 0, :],
               sh[:, 1:, :].transpose(0, 2, 1).reshape(n, 3 * (k - 1)), as_np(gaussians.opacity_logits),
               as_np(gaussians.log_scales), as_np(gaussians.quats)]
    bound = gaussians.binding is not None
    if bound:
        columns.append(gaussians.binding.detach().cpu().numpy().reshape(n, 1).astype(np.float64))
    values = np.concatenate(columns, axis=1)
    names = attribute_names(k, bound)
    elements = np.empty(n, dtype=[(name, "f4") for name in names])
    for i, name in enumerate(names):
        elements[name] = values[:, i]
    buffer = io.BytesIO()
    PlyData([PlyElement.describe(elements, "vertex")], byte_order="<").write(buffer)
    return buffer.getvalue()


def write_ply(path: Path, gaussians: Gaussians) -> None:
    """Write `gaussians` to `path` atomically (GaussianAvatars layout; see the module docstring)."""
    write_bytes(Path(path), encode_ply(gaussians))


def _sorted_columns(vertex, prefix: str) -> list[str]:
    names = [p.name for p in vertex.properties if p.name.startswith(prefix)]
    try:
        return sorted(names, key=lambda name: int(name.split("_")[-1]))
    except ValueError as error:
        raise PlyFormatError(f"column names {names} do not end in an index") from error


def read_ply(path: Path, dtype: torch.dtype = torch.float32) -> Gaussians:
    """Read a 3DGS / GaussianAvatars Gaussian PLY; colour comes back as ``sh`` (N,K,3)."""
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
    column = lambda name: np.asarray(vertex[name], dtype=np.float64)  # noqa: E731
    stack = lambda names: np.stack([column(name) for name in names], axis=1) if names else np.zeros((vertex.count, 0))  # noqa: E731
    n = vertex.count
    sh = np.concatenate([stack(["f_dc_0", "f_dc_1", "f_dc_2"])[:, None, :],
                         stack(groups["f_rest_"]).reshape(n, 3, k - 1).transpose(0, 2, 1)], axis=1)
    binding = None
    if groups["binding"]:
        if len(groups["binding"]) != 1:
            raise PlyFormatError(f"{path}: expected one binding column, got {groups['binding']}")
        faces = column(groups["binding"][0])
        bad = np.flatnonzero(~np.isfinite(faces) | (faces < 0) | (faces != np.round(faces)))
        if len(bad):
            raise PlyFormatError(f"{path}: vertex {int(bad[0])}: binding {faces[bad[0]]} is not a face index")
        binding = torch.as_tensor(faces.astype(np.int32))
    values = stack(["x", "y", "z"] + groups["scale_"] + groups["rot"] + ["opacity"])
    if not np.all(np.isfinite(values)) or not np.all(np.isfinite(sh)):
        bad = int(np.flatnonzero(~np.isfinite(values).all(1) | ~np.isfinite(sh).reshape(n, -1).all(1))[0])
        raise PlyFormatError(f"{path}: vertex {bad} has a non-finite value")
    t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=dtype)  # noqa: E731
    return Gaussians(means=t(values[:, 0:3]), log_scales=t(values[:, 3:6]), quats=t(values[:, 6:10]),
                     opacity_logits=t(values[:, 10]), sh=t(sh), binding=binding)
