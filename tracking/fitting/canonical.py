"""The subject's canonical mesh: the fitted shape at neutral expression and zero pose, as OBJ and PLY.

What a released dataset gives for each subject beside the per-frame FLAME parameters, for users who want
the identity geometry without evaluating FLAME (trimesh writes both; metres, FLAME's axes: y up).
"""

from __future__ import annotations

import numpy as np
import trimesh

from tracking.fitting.fit import SubjectFit
from tracking.fitting.model import HeadModel


def canonical_vertices(model: HeadModel, fit: SubjectFit) -> np.ndarray:
    """(V, 3) float64: the template plus the fitted shape blendshapes (no expression, pose or offsets)."""
    assets = model.assets
    n = min(len(fit.shape), assets.shapedirs.shape[2])
    if len(fit.shape) > n:
        raise ValueError(f"subject fit has {len(fit.shape)} shape components, the model {assets.shapedirs.shape[2]}")
    return np.asarray(assets.v_template, np.float64) + np.asarray(assets.shapedirs[:, :, :n], np.float64) @ fit.shape


def canonical_mesh(model: HeadModel, fit: SubjectFit) -> trimesh.Trimesh:
    return trimesh.Trimesh(canonical_vertices(model, fit), np.asarray(model.assets.f, np.int64), process=False)


def encode_mesh(mesh: trimesh.Trimesh, file_type: str) -> bytes:
    """The mesh's file bytes ('obj' or 'ply'; PLY binary little-endian)."""
    data = mesh.export(file_type=file_type, **({"encoding": "binary"} if file_type == "ply" else {}))
    return data if isinstance(data, bytes) else data.encode()
