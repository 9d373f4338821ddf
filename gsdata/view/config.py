"""The viewer's typed config."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class ViewConfig:
    """How `gsdata view` serves its scene."""

    host: str = "127.0.0.1"
    """Address to bind; the default serves this machine only (use 0.0.0.0 to share on a network)."""
    port: int = 8080
    """TCP port of the viewer's web page (1-65535; 0 picks a free one)."""
    downscale: int = 4
    """Image pyramid level shown in the frustums (1, 2 or 4): smaller is faster to stream."""
    frustum_scale: float = 0.08
    """Size of the drawn camera frustums in metres."""
    fps: float = 0.0
    """Playback rate in frames per second; 0 uses the sequence's own rate."""
