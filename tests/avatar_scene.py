"""The avatar tests' configs and the training run the kill -9 test starts in a subprocess."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from synth.avatar_scene import ANGLES, N_EXPR, SIZE, camera, tiny_head, write_scene
from training.config import AvatarConfig, DensifyConfig

__all__ = ["ANGLES", "N_EXPR", "SIZE", "camera", "tiny_head", "write_scene"]

TINY_CONFIG = AvatarConfig(iterations=80, downscale=1, checkpoint_every=10, log_every=10, video_frames=4,
                           densify=DensifyConfig(interval=20, start=20, max_gaussians=500))
RESUME_CONFIG = replace(TINY_CONFIG, iterations=60, checkpoint_every=5)


def train_resume_config(scene: str, checkpoints: str) -> None:
    """Train RESUME_CONFIG on a scene written by `write_scene`."""
    from training.avatar.dataset import held_out_split, read_avatar_folder
    from training.avatar.head import AvatarHead
    from training.avatar.train import train_avatar

    folder = read_avatar_folder(Path(scene) / "export")
    head = AvatarHead.from_dir(Path(scene) / "flame", subdivide=True)
    train, _ = held_out_split(folder, None)
    train_avatar(folder, head, train, RESUME_CONFIG, Path(checkpoints))
