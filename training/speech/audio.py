"""Audio encoding: wav2vec 2.0's temporal-convolution feature extractor and the frequency interpolation."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

ENV_DIR = "GSDATA_WAV2VEC2_DIR"
CONV_DIM = 512
"""Channels of wav2vec2-base's conv stack (its features at 50 Hz)."""


@dataclass(frozen=True)
class EncoderSource:
    """Where the conv stack's weights came from."""

    pretrained: bool
    detail: str


def wav2vec2_dir(configured: str | None) -> Path | None:
    """The configured folder, else $GSDATA_WAV2VEC2_DIR, else None."""
    value = configured or os.environ.get(ENV_DIR)
    return Path(value) if value else None


def build_feature_encoder(folder: Path | None) -> tuple[nn.Module, EncoderSource]:
    """wav2vec2's conv feature extractor: pretrained from a local Hugging Face folder (frozen, as the
    paper does), or the same architecture randomly initialised (trainable) when no folder is set."""
    from transformers import Wav2Vec2Config, Wav2Vec2Model

    if folder is None:
        from transformers.models.wav2vec2.modeling_wav2vec2 import Wav2Vec2FeatureEncoder

        return Wav2Vec2FeatureEncoder(Wav2Vec2Config()), EncoderSource(
            False, f"no wav2vec2 weights configured ([train.speech.audio] wav2vec2_dir or ${ENV_DIR}): "
                   f"the conv feature extractor is randomly initialised")
    if not (folder / "config.json").is_file():
        raise FileNotFoundError(f"{folder}: not a Hugging Face wav2vec2 folder (config.json missing)")
    model = Wav2Vec2Model.from_pretrained(str(folder), local_files_only=True)
    encoder = model.feature_extractor
    encoder.requires_grad_(False)
    return encoder, EncoderSource(True, f"wav2vec2 conv feature extractor from {folder}")


def interpolate_frames(features: torch.Tensor, n_frames: int) -> torch.Tensor:
    """Frequency interpolation (linear, no parameters): (B, C, N_a) at 50 Hz -> (B, n_frames, C)."""
    out = nn.functional.interpolate(features, size=n_frames, mode="linear", align_corners=True)
    return out.transpose(1, 2)


class AudioEncoder(nn.Module):
    """Raw 16 kHz waveform (B, N) -> per-frame features (B, T, 512)."""

    def __init__(self, folder: Path | None, train: bool | None = None) -> None:
        super().__init__()
        self.conv, self.source = build_feature_encoder(folder)
        self.trainable = not self.source.pretrained if train is None else train
        self.conv.requires_grad_(self.trainable)
        # wav2vec2's feature projection starts with this LayerNorm over the conv channels
        self.norm = nn.LayerNorm(CONV_DIM)

    @property
    def detail(self) -> str:
        return f"{self.source.detail}, {'trained with the model' if self.trainable else 'frozen'}"

    def forward(self, waveform: torch.Tensor, n_frames: int) -> torch.Tensor:
        # wav2vec2 was trained on zero-mean, unit-variance input
        x = (waveform - waveform.mean(-1, keepdim=True)) / (waveform.std(-1, keepdim=True) + 1e-7)
        if not self.trainable:
            with torch.no_grad():
                feats = self.conv(x)
        else:
            feats = self.conv(x)
        return interpolate_frames(feats, n_frames)

    def project(self, features: torch.Tensor) -> torch.Tensor:
        """The trainable LayerNorm over (possibly cached) conv features."""
        return self.norm(features)


class AudioFileError(ValueError):
    """An audio file the speech model cannot read; the message names the file."""


def load_waveform(path: Path, rate: int) -> np.ndarray:
    """(N,) float32 mono at `rate` Hz from a WAV file of any rate, PCM or float, mono or multichannel
    (channels averaged)."""
    from gsdata.media.wav import WavFormatError, read_mono

    try:
        return read_mono(path, rate)[0]
    except WavFormatError as exc:
        raise AudioFileError(str(exc)) from exc
