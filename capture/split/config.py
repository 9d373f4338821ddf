"""The split stage's config (`gsdata split` flags and the [split] config section)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SplitConfig:
    """How a subject's takes are divided into the avatar, train, val and test lists."""

    seed: int = 0
    """The same seed and takes give the same splits."""
    avatar_count: int = 30
    """Short sequences (from the train split) for the avatar stage."""
    train_parts: int = 300
    """Train share (the paper: 300 of 400 sequences)."""
    val_parts: int = 50
    """Validation share (the paper: 50)."""
    test_parts: int = 50
    """Test share (the paper: 50)."""
    exclude_flags: tuple[str, ...] = ("sync-out-of-tolerance",)
    """Sequence flags (meta.json) that keep a take out of every split, besides a mismatch."""
