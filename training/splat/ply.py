"""Gaussian PLY files for the trainer: `Gaussians` (torch) to and from the 3DGS / GaussianAvatars layout.

The format itself (column order, sorting, checks) is `gsdata.media.splat_ply`'s; this module only
converts between its numpy record and torch tensors.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from gsdata.atomic import write_bytes
from gsdata.media.splat_ply import SH_C0, PlyFormatError, SplatPly, encode_splat_ply, read_splat_ply
from training.splat.gaussians import Gaussians

__all__ = ["PlyFormatError", "encode_ply", "read_ply", "sh_coefficients", "to_splat_ply", "write_ply"]


def sh_coefficients(gaussians: Gaussians) -> np.ndarray:
    """(N,K,3) SH coefficients; plain RGB becomes degree-0 SH (3DGS's RGB2SH: (rgb - 0.5) / C0)."""
    if gaussians.sh is not None:
        return gaussians.sh.detach().cpu().double().numpy()
    return ((gaussians.rgb.detach().cpu().double().numpy() - 0.5) / SH_C0)[:, None, :]


def to_splat_ply(gaussians: Gaussians) -> SplatPly:
    """The PLY record of `gaussians` (detached, float64)."""
    as_np = lambda t: t.detach().cpu().double().numpy()  # noqa: E731
    binding = None if gaussians.binding is None else gaussians.binding.detach().cpu().numpy().astype(np.int32)
    return SplatPly(means=as_np(gaussians.means), sh=sh_coefficients(gaussians),
                    opacity_logits=as_np(gaussians.opacity_logits).reshape(-1), log_scales=as_np(gaussians.log_scales),
                    quats=as_np(gaussians.quats), binding=binding)


def encode_ply(gaussians: Gaussians) -> bytes:
    """The PLY file's bytes."""
    return encode_splat_ply(to_splat_ply(gaussians))


def write_ply(path: Path, gaussians: Gaussians) -> None:
    """Write `gaussians` to `path` atomically (GaussianAvatars layout)."""
    write_bytes(Path(path), encode_ply(gaussians))


def read_ply(path: Path, dtype: torch.dtype = torch.float32) -> Gaussians:
    """Read a 3DGS / GaussianAvatars Gaussian PLY; colour comes back as ``sh`` (N,K,3)."""
    ply = read_splat_ply(path)
    t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=dtype)  # noqa: E731
    binding = None if ply.binding is None else torch.as_tensor(ply.binding)
    return Gaussians(means=t(ply.means), log_scales=t(ply.log_scales), quats=t(ply.quats),
                     opacity_logits=t(ply.opacity_logits), sh=t(ply.sh), binding=binding)
