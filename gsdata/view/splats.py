"""A trained avatar's Gaussians: the 3DGS point_cloud.ply layout (x y z, f_dc_*, opacity, scale_*,
rot_*; GaussianAvatars' binding column names the FLAME face each Gaussian rides on), and their
pose on a frame of the tracked mesh (GaussianAvatars' binding frame).

training/splat/ply.py (being written) will own the PLY format; until it lands the viewer reads
the file here with plyfile."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsdata.errors import GsdataError
from gsdata.geometry.pose import rotation_from_quaternion

SH_C0 = 0.28209479177387814


@dataclass(frozen=True)
class Splats:
    """N Gaussians in their faces' local frames (or in world space when `binding` is None)."""

    xyz: np.ndarray
    """(N, 3) means."""
    rgb: np.ndarray
    """(N, 3) colours in [0, 1] from the SH DC term."""
    opacity: np.ndarray
    """(N,) in [0, 1] (sigmoid of the stored logit)."""
    log_scale: np.ndarray
    """(N, 3) log of the axis scales."""
    quat: np.ndarray
    """(N, 4) unit rotations, wxyz."""
    binding: np.ndarray | None
    """(N,) FLAME face index of each Gaussian."""


def read_splats(path: Path) -> Splats:
    from plyfile import PlyData

    try:
        vertex = PlyData.read(str(path))["vertex"]
    except (OSError, KeyError, ValueError) as e:
        raise GsdataError(f"{path}: not a 3DGS point cloud PLY ({e})") from e
    names = set(vertex.data.dtype.names or ())
    need = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
            "rot_0", "rot_1", "rot_2", "rot_3"]
    missing = [n for n in need if n not in names]
    if missing:
        raise GsdataError(f"{path}: vertex element lacks {', '.join(missing)} (expected the 3DGS layout)")
    col = lambda *ns: np.stack([np.asarray(vertex[n], np.float64) for n in ns], axis=-1)  # noqa: E731
    quat = col("rot_0", "rot_1", "rot_2", "rot_3")
    quat /= np.linalg.norm(quat, axis=1, keepdims=True).clip(1e-12)
    binding_names = sorted(n for n in names if n.startswith("binding"))
    binding = np.asarray(vertex[binding_names[0]], np.int64) if binding_names else None
    return Splats(col("x", "y", "z"), np.clip(0.5 + SH_C0 * col("f_dc_0", "f_dc_1", "f_dc_2"), 0, 1),
                  1 / (1 + np.exp(-np.asarray(vertex["opacity"], np.float64))), col("scale_0", "scale_1", "scale_2"),
                  quat, binding)


def face_frames(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GaussianAvatars' frame of each triangle: (F, 3, 3) rotations [a0 a1 a2], (F,) scales k, (F, 3) centroids."""
    v0, v1, v2 = (vertices[faces[:, i]] for i in range(3))
    unit = lambda x: x / np.linalg.norm(x, axis=-1, keepdims=True).clip(1e-12)  # noqa: E731
    a0 = unit(v1 - v0)
    a1 = unit(np.cross(a0, v2 - v0))
    a2 = -unit(np.cross(a1, a0))
    R = np.stack([a0, a1, a2], axis=-1)
    k = (np.linalg.norm(v1 - v0, axis=-1) + np.abs(np.sum(a2 * (v2 - v0), axis=-1))) / 2
    return R, k, (v0 + v1 + v2) / 3


def posed(splats: Splats, vertices: np.ndarray | None, faces: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """World means (N, 3) and covariances (N, 3, 3): mu' = k R mu + T, scale k exp(s), rotation R q."""
    rot = np.stack([rotation_from_quaternion(q) for q in splats.quat])
    scale = np.exp(splats.log_scale)
    if splats.binding is not None:
        if vertices is None or faces is None:
            raise GsdataError("the splats are bound to FLAME faces but the sequence has no tracked mesh")
        if splats.binding.max(initial=0) >= len(faces):
            raise GsdataError(f"splat binding names face {splats.binding.max()}, the mesh has {len(faces)}")
        R, k, T = face_frames(vertices, faces)
        R, k, T = R[splats.binding], k[splats.binding], T[splats.binding]
        means = k[:, None] * np.einsum("nij,nj->ni", R, splats.xyz) + T
        rot, scale = R @ rot, scale * k[:, None]
    else:
        means = splats.xyz
    m = rot * scale[:, None, :]
    return means.astype(np.float32), (m @ m.transpose(0, 2, 1)).astype(np.float32)
