"""FlameSequence: a tracked sequence's FLAME parameters under the GaussianAvatars / VHAP names."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PER_FRAME = {"expr": None, "rotation": 3, "neck_pose": 3, "jaw_pose": 3, "eyes_pose": 6, "translation": 3}
"""Per-frame keys and their widths (expr's width is the model's expression count)."""


@dataclass(frozen=True, eq=False)
class FlameSequence:
    """FLAME parameters of T frames of one sequence. Poses are axis-angle; metres; world space.

    The subject's shape (and its static offset) is shared by every frame; the rest is per frame.
    """

    shape: np.ndarray
    """(S,) float32 identity coefficients (S = the model's shape count, 300 for FLAME)."""
    expr: np.ndarray
    """(T, E) float32 expression coefficients."""
    rotation: np.ndarray
    """(T, 3) float32 global (root joint) rotation."""
    neck_pose: np.ndarray
    """(T, 3) float32."""
    jaw_pose: np.ndarray
    """(T, 3) float32."""
    eyes_pose: np.ndarray
    """(T, 6) float32 left eye then right eye."""
    translation: np.ndarray
    """(T, 3) float32 added to every vertex after posing."""
    frames: np.ndarray
    """(T,) int64 frame index of each row within the sequence (30 fps clock)."""
    flame_version: str
    """'2020', '2023' or 'synthetic': which model the parameters belong to."""
    static_offset: np.ndarray | None = None
    """(V, 3) float32 per-vertex offset of the canonical mesh, or None (zeros)."""

    def __post_init__(self) -> None:
        n = len(self.frames)
        object.__setattr__(self, "frames", np.asarray(self.frames, dtype=np.int64).reshape(-1))
        object.__setattr__(self, "shape", np.asarray(self.shape, dtype=np.float32).reshape(-1))
        for key, width in PER_FRAME.items():
            value = np.asarray(getattr(self, key), dtype=np.float32)
            if value.ndim != 2 or value.shape[0] != n or (width is not None and value.shape[1] != width):
                wanted = f"({n}, {width if width is not None else 'E'})"
                raise ValueError(f"FlameSequence: {key} shape {value.shape}, expected {wanted}")
            object.__setattr__(self, key, value)
        if self.static_offset is not None:
            offset = np.asarray(self.static_offset, dtype=np.float32)
            if offset.ndim != 2 or offset.shape[1] != 3:
                raise ValueError(f"FlameSequence: static_offset shape {offset.shape}, expected (V, 3)")
            object.__setattr__(self, "static_offset", offset)

    @property
    def n_frames(self) -> int:
        return int(len(self.frames))

    @property
    def n_expr(self) -> int:
        return int(self.expr.shape[1])

    def frame(self, i: int) -> dict[str, np.ndarray]:
        """Row i as (1, width) arrays under the per-frame key names."""
        return {key: getattr(self, key)[i:i + 1] for key in PER_FRAME}
