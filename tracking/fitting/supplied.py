"""A sequence's tracking supplied with its recording (the synthetic speech rig's performance): read, checked
against the sequence and the root's head model, and posed into the mesh `track` would write."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tracking.fitting.formats import read_tracking_npz
from tracking.fitting.model import HeadModel
from tracking.fitting.params import FlameSequence


class SuppliedTrackingError(ValueError):
    """A supplied tracking file does not fit its sequence or the root's head model; the message names it."""


def read_supplied(path: Path, n_frames: int, model: HeadModel) -> FlameSequence:
    """The supplied parameters of a sequence of `n_frames` frames, for `model` (same version and widths)."""
    seq = read_tracking_npz(path)
    if seq.flame_version != model.version:
        raise SuppliedTrackingError(f"{path}: FLAME {seq.flame_version} parameters; the root's head model is "
                                    f"{model.version}")
    widths = {"shape": (len(seq.shape), model.assets.n_shape), "expression": (seq.n_expr, model.assets.n_expr)}
    for key, (have, want) in widths.items():
        if have > want:
            raise SuppliedTrackingError(f"{path}: {have} {key} coefficients; the root's head model has {want}")
    if not np.array_equal(seq.frames, np.arange(n_frames)):
        raise SuppliedTrackingError(f"{path}: tracks frames {seq.frames[:5].tolist()}... ({seq.n_frames} of them); "
                                    f"the sequence has {n_frames} frames, 0 to {n_frames - 1}, each tracked once")
    return seq


def posed_vertices(model: HeadModel, seq: FlameSequence) -> np.ndarray:
    """(T, V, 3) float32 world vertices of the sequence on the root's head model (teeth included)."""
    import torch

    from tracking.flame import FlameLayer

    layer = FlameLayer(model.assets)

    def padded(x: np.ndarray, width: int) -> torch.Tensor:
        out = np.zeros((*x.shape[:-1], width), np.float32)
        out[..., :x.shape[-1]] = x
        return torch.from_numpy(out)

    with torch.no_grad():
        out = layer(shape=padded(seq.shape, layer.n_shape), expr=padded(seq.expr, layer.n_expr),
                    rotation=torch.from_numpy(seq.rotation), neck_pose=torch.from_numpy(seq.neck_pose),
                    jaw_pose=torch.from_numpy(seq.jaw_pose), eyes_pose=torch.from_numpy(seq.eyes_pose),
                    translation=torch.from_numpy(seq.translation))
    return out.vertices.numpy().astype(np.float32)
