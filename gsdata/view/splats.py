"""A trained avatar's Gaussians posed on a frame of the tracked mesh (GaussianAvatars' binding frame).
The file format is `gsdata.media.splat_ply`'s, the frame `gsdata.geometry.binding`'s."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gsdata.errors import GsdataError
from gsdata.geometry.binding import face_frames
from gsdata.geometry.pose import rotation_from_quaternion
from gsdata.media.splat_ply import PlyFormatError, SplatPly, read_splat_ply


def read_splats(path: Path) -> SplatPly:
    """A 3DGS / GaussianAvatars point_cloud.ply, or a GsdataError naming the file."""
    try:
        return read_splat_ply(path)
    except PlyFormatError as e:
        raise GsdataError(str(e)) from e


def posed(splats: SplatPly, vertices: np.ndarray | None, faces: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """World means (N, 3) and covariances (N, 3, 3): mu' = k R mu + T, scale k exp(s), rotation R q."""
    rot = np.stack([rotation_from_quaternion(q) for q in splats.quats])
    scale = np.exp(splats.log_scales)
    if splats.binding is not None:
        if vertices is None or faces is None:
            raise GsdataError("the splats are bound to FLAME faces but the sequence has no tracked mesh")
        if splats.binding.max(initial=0) >= len(faces):
            raise GsdataError(f"splat binding names face {splats.binding.max()}, the mesh has {len(faces)}")
        R, k, T = face_frames(vertices, faces)
        R, k, T = R[splats.binding], k[splats.binding], T[splats.binding]
        means = k[:, None] * np.einsum("nij,nj->ni", R, splats.means) + T
        rot, scale = R @ rot, scale * k[:, None]
    else:
        means = splats.means
    m = rot * scale[:, None, :]
    return means.astype(np.float32), (m @ m.transpose(0, 2, 1)).astype(np.float32)
