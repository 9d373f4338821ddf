"""Training checkpoints: written atomically, read back with ``weights_only=True``.

A checkpoint holds the model's state, the optimiser's, the densification statistics, the view-order
generator's state, the curves so far and the iteration reached; a key of the effective config guards
against resuming a run made with other settings (that run is started over, and the log says so).
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import torch

from gsdata.atomic import write_bytes

CHECKPOINT_FILE = "checkpoint.pt"


class CheckpointError(ValueError):
    """A checkpoint file that cannot be read; the message names it."""


def save_torch(state: dict, path: Path) -> None:
    """torch.save into a temporary file beside ``path``, renamed over it (a kill leaves the old one)."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    write_bytes(Path(path), buffer.getvalue())


@dataclass
class Curves:
    """What the report plots: per logged iteration, loss, PSNR and Gaussian count."""

    iteration: list[int] = field(default_factory=list)
    loss: list[float] = field(default_factory=list)
    psnr: list[float] = field(default_factory=list)
    n_gaussians: list[int] = field(default_factory=list)

    def add(self, iteration: int, loss: float, psnr: float, n_gaussians: int) -> None:
        self.iteration.append(iteration)
        self.loss.append(loss)
        self.psnr.append(psnr)
        self.n_gaussians.append(n_gaussians)

    def as_dict(self) -> dict[str, list]:
        return {"iteration": self.iteration, "loss": self.loss, "psnr": self.psnr, "n_gaussians": self.n_gaussians}


@dataclass
class Checkpoint:
    iteration: int
    """Iterations done."""
    model: dict
    optimizer: dict
    densify: dict
    generator: torch.Tensor
    curves: Curves
    config_key: str
    elapsed_s: float = 0.0
    """Training wall time spent before this checkpoint, seconds (summed over resumed runs)."""

    def save(self, path: Path) -> None:
        save_torch({"iteration": self.iteration, "model": self.model, "optimizer": self.optimizer,
                    "densify": self.densify, "generator": self.generator, "curves": self.curves.as_dict(),
                    "config_key": self.config_key, "elapsed_s": self.elapsed_s}, path)

    @classmethod
    def load(cls, path: Path) -> Checkpoint:
        try:
            data = torch.load(Path(path), map_location="cpu", weights_only=True)
            return cls(iteration=int(data["iteration"]), model=data["model"], optimizer=data["optimizer"],
                       densify=data["densify"], generator=data["generator"], curves=Curves(**data["curves"]),
                       config_key=str(data["config_key"]), elapsed_s=float(data.get("elapsed_s", 0.0)))
        except (OSError, RuntimeError, KeyError, TypeError, EOFError) as error:
            raise CheckpointError(f"{path}: not a readable avatar checkpoint ({error})") from error
