"""Atomic, resumable checkpoints of the speech model (read back with ``weights_only=True``)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch

from gsdata import atomic


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed from; the message names the file."""


def save(path: Path, state: dict[str, Any]) -> None:
    """Write to a temporary file and rename it into place: a kill leaves the previous checkpoint intact."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    atomic.write_bytes(path, buffer.getvalue())


def load(path: Path) -> dict[str, Any]:
    """Tensors, numbers, strings, lists and dicts only: a checkpoint cannot run code."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a corrupt or foreign file
        raise CheckpointError(f"{path}: not a readable speech checkpoint ({type(exc).__name__}: {exc}); "
                              f"delete it to train from scratch") from exc
