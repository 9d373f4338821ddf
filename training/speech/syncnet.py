"""SyncNet (Chung & Zisserman 2016), the network LSE-D / LSE-C are measured with (Prajwal et al., Wav2Lip).

The layers are those of joonson/syncnet_python's SyncNetModel.S, in the same `nn.Sequential` order, so
that its released `syncnet_v2.model` (a state dict) loads by parameter name as their loader reads it:
an audio tower over 13 x 20 MFCC windows (0.2 s at 100 Hz) and a lip tower over five 224 x 224 BGR
frames (0.2 s at 25 fps, pixel values 0-255, not normalised), each ending in a 1024-d embedding.
Weights are read only from a configured local file (nothing is downloaded).
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import nn

ENV_WEIGHTS = "GSDATA_SYNCNET_WEIGHTS"
EMBEDDING = 1024
"""Width of both towers' embeddings (syncnet_v2's num_layers_in_fc_layers)."""
OPTIONAL = ("num_batches_tracked",)
"""Buffers a weight file may lack: files saved before torch 0.4.1 have no BatchNorm batch counter, which
evaluation never reads."""


class SyncNetWeightsError(ValueError):
    """A weight file that is not syncnet_v2's state dict; the message names the file and the parameter."""


def syncnet_weights(configured: str | None) -> Path | None:
    """The configured weight file, else $GSDATA_SYNCNET_WEIGHTS, else None."""
    value = configured or os.environ.get(ENV_WEIGHTS)
    return Path(value) if value else None


def _block(conv: nn.Module, norm: nn.Module, pool: nn.Module | None = None, inplace: bool = True) -> list[nn.Module]:
    return [conv, norm, nn.ReLU(inplace=inplace)] + ([pool] if pool is not None else [])


def _audio_tower() -> nn.Sequential:
    """(N, 1, 13, 20) MFCC windows -> (N, 512, 1, 1)."""
    c = nn.Conv2d
    return nn.Sequential(
        *_block(c(1, 64, 3, padding=1), nn.BatchNorm2d(64), nn.MaxPool2d(1, 1)),
        *_block(c(64, 192, 3, padding=1), nn.BatchNorm2d(192), nn.MaxPool2d(3, (1, 2))),
        *_block(c(192, 384, 3, padding=1), nn.BatchNorm2d(384)),
        *_block(c(384, 256, 3, padding=1), nn.BatchNorm2d(256)),
        *_block(c(256, 256, 3, padding=1), nn.BatchNorm2d(256), nn.MaxPool2d(3, 2)),
        *_block(c(256, 512, (5, 4)), nn.BatchNorm2d(512), inplace=False))


def _lip_tower() -> nn.Sequential:
    """(N, 3, 5, 224, 224) frame windows -> (N, 512, 1, 1, 1)."""
    c = nn.Conv3d
    return nn.Sequential(
        *_block(c(3, 96, (5, 7, 7), (1, 2, 2)), nn.BatchNorm3d(96), nn.MaxPool3d((1, 3, 3), (1, 2, 2))),
        *_block(c(96, 256, (1, 5, 5), (1, 2, 2), (0, 1, 1)), nn.BatchNorm3d(256),
                nn.MaxPool3d((1, 3, 3), (1, 2, 2), (0, 1, 1))),
        *_block(c(256, 256, (1, 3, 3), padding=(0, 1, 1)), nn.BatchNorm3d(256)),
        *_block(c(256, 256, (1, 3, 3), padding=(0, 1, 1)), nn.BatchNorm3d(256)),
        *_block(c(256, 256, (1, 3, 3), padding=(0, 1, 1)), nn.BatchNorm3d(256), nn.MaxPool3d((1, 3, 3), (1, 2, 2))),
        *_block(c(256, 512, (1, 6, 6)), nn.BatchNorm3d(512)))


def _head() -> nn.Sequential:
    return nn.Sequential(nn.Linear(512, 512), nn.BatchNorm1d(512), nn.ReLU(), nn.Linear(512, EMBEDDING))


class SyncNet(nn.Module):
    """syncnet_v2: attribute names are syncnet_python's, so their state dict's keys are ours."""

    def __init__(self) -> None:
        super().__init__()
        self.netcnnaud = _audio_tower()
        self.netfcaud = _head()
        self.netfclip = _head()
        self.netcnnlip = _lip_tower()

    def audio_embedding(self, mfcc: torch.Tensor) -> torch.Tensor:
        """(N, 1, 13, 20) MFCC windows -> (N, 1024)."""
        return self.netfcaud(self.netcnnaud(mfcc).flatten(1))

    def video_embedding(self, frames: torch.Tensor) -> torch.Tensor:
        """(N, 3, 5, 224, 224) BGR 0-255 frame windows -> (N, 1024)."""
        return self.netfclip(self.netcnnlip(frames).flatten(1))


def load_syncnet(path: Path) -> SyncNet:
    """SyncNet in eval mode with syncnet_python's weight file at `path` (a state dict read with
    weights_only=True). Every name of the file must be one of the network's with the same shape, and every
    parameter and running statistic of the network must be in the file; otherwise SyncNetWeightsError."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no SyncNet weight file (syncnet_python's syncnet_v2.model)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises pickle, zip and runtime errors alike for a foreign file
        raise SyncNetWeightsError(f"{path}: not a torch state dict readable with weights_only=True ({exc})") from exc
    if not isinstance(state, dict):
        raise SyncNetWeightsError(f"{path}: holds a {type(state).__name__}, expected a state dict of tensors")
    net = SyncNet()
    own = net.state_dict()
    for name, value in state.items():
        if name not in own:
            raise SyncNetWeightsError(f"{path}: parameter {name!r} is not one of SyncNet's (syncnet_v2 names "
                                      f"them netcnnaud.*, netfcaud.*, netcnnlip.*, netfclip.*)")
        if not isinstance(value, torch.Tensor) or value.shape != own[name].shape:
            shape = tuple(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__
            raise SyncNetWeightsError(f"{path}: parameter {name!r} has shape {shape}, "
                                      f"expected {tuple(own[name].shape)}")
    missing = [n for n in own if n not in state and not n.endswith(OPTIONAL)]
    if missing:
        raise SyncNetWeightsError(f"{path}: parameter {missing[0]!r} is missing"
                                  + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
    with torch.no_grad():
        for name, value in state.items():
            own[name].copy_(value)
    return net.eval()
