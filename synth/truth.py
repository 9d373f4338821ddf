"""Where the synthetic rig's ground truth lives (OUT/ground_truth/).

Only the synthetic rig writes here and only `gsdata eval` reads it; the pipeline never does.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class TruthLayout:
    root: Path

    @property
    def faults(self) -> Path:
        """Every injected fault: kind, take, camera, frame, detail."""
        return self.root / "faults.json"

    @property
    def cameras(self) -> Path:
        """K, distortion and world_2_cam per serial (the cameras schema)."""
        return self.root / "cameras.json"

    @property
    def colour(self) -> Path:
        """Per-camera colour response (3x3 matrix and gains, linear RGB)."""
        return self.root / "colour.json"

    @property
    def board(self) -> Path:
        """ChArUco board spec, board poses, true corner positions per view, corner noise."""
        return self.root / "board.npz"

    @property
    def head_dir(self) -> Path:
        """The synthetic head in FLAME file format, plus its texture."""
        return self.root / "head"

    @property
    def session(self) -> Path:
        """Subjects, their shape coefficients and the takes (prompt filed vs prompt spoken)."""
        return self.root / "session.json"

    def take_dir(self, take: str) -> Path:
        return self.root / "takes" / take

    def flame(self, take: str) -> Path:
        """Per-frame FLAME parameters (GaussianAvatars names), frame times."""
        return self.take_dir(take) / "flame.npz"

    def vertices(self, take: str) -> Path:
        """(T, V, 3) float32 world-space vertices."""
        return self.take_dir(take) / "vertices.npy"

    def landmarks(self, take: str) -> Path:
        """3D landmarks (T, 68, 3) and per camera 2D (T, 68, 2) with visibility."""
        return self.take_dir(take) / "landmarks.npz"

    def timings(self, take: str) -> Path:
        """Words and phones of what was spoken, in video seconds and audio samples."""
        return self.take_dir(take) / "timings.json"

    def sync(self, take: str) -> Path:
        """Audio offset and drift against the trigger clock, and every trigger's audio sample."""
        return self.take_dir(take) / "sync.json"

    def matte(self, take: str, serial: str, frame: int) -> Path:
        """16-bit PNG alpha of the head in one camera's frame (frame index within the take)."""
        return self.take_dir(take) / "mattes" / serial / f"{frame:05d}.png"

    def matte_dir(self, take: str, serial: str) -> Path:
        return self.take_dir(take) / "mattes" / serial
