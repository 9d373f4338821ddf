"""The networks of Fig. 4: lip, wrinkle and expression encoders, Expression2Latent, the motion decoder
with the look-ahead and alignment masks, and the Vertex Mapper (Eq. 9-16)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from training.speech.audio import CONV_DIM, AudioEncoder
from training.speech.config import SpeechModelConfig
from training.speech.masks import alignment_mask, causal_mask

OFFSET_UNIT_M = 1e-3
"""The networks predict lip and vertex offsets in millimetres (metres would need tiny weights)."""


@dataclass(frozen=True)
class Sizes:
    """What the data fixes: vertices, lip vertices, wrinkle features and expression parameters."""

    n_vertices: int
    n_lip: int
    n_wrinkle: int
    n_expr: int


@dataclass
class SpeechOutput:
    """One sequence's predictions (B, T, ...): lip offsets and vertex offsets in metres, normalised
    wrinkle features and expressions, and the latent lip and wrinkle features."""

    lip: torch.Tensor
    wrinkle: torch.Tensor
    expr: torch.Tensor
    offsets: torch.Tensor
    lip_latent: torch.Tensor
    wrinkle_latent: torch.Tensor


def sinusoidal(n: int, dim: int, device: torch.device | None = None) -> torch.Tensor:
    """(n, dim) sinusoidal positional encoding."""
    pos = torch.arange(n, dtype=torch.float32, device=device)[:, None]
    freq = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32, device=device) * (-math.log(10_000.0) / dim))
    pe = torch.zeros(n, dim, device=device)
    pe[:, 0::2] = torch.sin(pos * freq)
    pe[:, 1::2] = torch.cos(pos * freq[: dim // 2])
    return pe


class TemporalEncoder(nn.Module):
    """A causal transformer encoder over frames: inputs -> latent (dim) -> prediction (out_dim)."""

    def __init__(self, in_dim: int, dim: int, out_dim: int, layers: int, heads: int) -> None:
        super().__init__()
        self.inp = nn.Linear(in_dim, dim)
        layer = nn.TransformerEncoderLayer(dim, heads, dim_feedforward=4 * dim, dropout=0.0, batch_first=True)
        self.body = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.head = nn.Linear(dim, out_dim)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        t = x.shape[1]
        h = self.inp(x) + sinusoidal(t, self.inp.out_features, x.device)
        latent = self.body(h, mask=causal_mask(t, x.device))
        return latent, self.head(latent)


def mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.GELU()]
    return nn.Sequential(*layers[:-1])


class MotionDecoder(nn.Module):
    """Transformer decoder: causal self-attention (Eq. 12), cross-attention to the motion features through
    the alignment mask (Eq. 13), then the Vertex Mapper MLP to per-vertex offsets (Eq. 14)."""

    def __init__(self, in_dim: int, n_vertices: int, config: SpeechModelConfig) -> None:
        super().__init__()
        d = config.decoder_dim
        self.use_alignment = config.alignment_mask
        self.tgt = nn.Linear(in_dim, d)
        self.memory = nn.Linear(in_dim, d)
        layer = nn.TransformerDecoderLayer(d, config.heads, dim_feedforward=config.feedforward, dropout=0.0,
                                           batch_first=True)
        self.body = nn.TransformerDecoder(layer, config.decoder_layers)
        self.mapper = mlp([d, 256, n_vertices * 3])
        nn.init.zeros_(self.mapper[-1].weight)
        nn.init.zeros_(self.mapper[-1].bias)

    def forward(self, motion: torch.Tensor) -> torch.Tensor:
        b, t, _ = motion.shape
        memory = self.memory(motion)
        tgt = self.tgt(motion) + sinusoidal(t, memory.shape[-1], motion.device)
        mem_mask = alignment_mask(t, t, motion.device) if self.use_alignment else None
        h = self.body(tgt, memory, tgt_mask=causal_mask(t, motion.device), memory_mask=mem_mask)
        return self.mapper(h).view(b, t, -1, 3)


class SpeechModel(nn.Module):
    """Waveform -> lip, wrinkle, expression predictions and vertex offsets from the template (Eq. 15)."""

    def __init__(self, sizes: Sizes, config: SpeechModelConfig, wav2vec2_dir: Path | None,
                 train_audio: bool | None = None) -> None:
        super().__init__()
        self.sizes, self.config = sizes, config
        self.audio = AudioEncoder(wav2vec2_dir, train_audio)
        self.lip = TemporalEncoder(CONV_DIM, config.lip_dim, sizes.n_lip * 3, config.encoder_layers, config.heads)
        self.wrinkle = TemporalEncoder(CONV_DIM + config.lip_dim, config.wrinkle_dim, sizes.n_wrinkle,
                                       config.encoder_layers, config.heads)
        self.expression = TemporalEncoder(config.lip_dim + config.wrinkle_dim, config.expr_dim, sizes.n_expr,
                                          config.encoder_layers, config.heads)
        self.expr2latent = mlp([sizes.n_expr, config.lip_dim, config.lip_dim])
        self.decoder = MotionDecoder(2 * config.lip_dim, sizes.n_vertices, config)

    def encoders(self) -> list[nn.Module]:
        """The modules Eq. 9-11 train (the audio conv stack too when it is not pretrained)."""
        mods: list[nn.Module] = [self.lip, self.wrinkle, self.expression, self.audio.norm]
        return mods + ([self.audio.conv] if self.audio.trainable else [])

    def motion_modules(self) -> list[nn.Module]:
        """Expression2Latent and the decoder (Eq. 17)."""
        return [self.expr2latent, self.decoder]

    def forward(self, waveform: torch.Tensor, n_frames: int, decode: bool = True) -> SpeechOutput:
        return self.from_features(self.audio(waveform, n_frames), decode)

    def from_features(self, audio: torch.Tensor, decode: bool = True) -> SpeechOutput:
        """The networks after the audio conv stack, from its per-frame features (B, T, 512); without
        decode the offsets are left empty (the encoders' phase does not need them)."""
        audio = self.audio.project(audio)
        c, lip = self.lip(audio)
        w, wrinkle = self.wrinkle(torch.cat([audio, c], -1))
        if not self.config.wrinkle_features:
            w = torch.zeros_like(w)
        _, expr = self.expression(torch.cat([c, w], -1))
        b, t = lip.shape[:2]
        offsets = torch.empty(b, t, 0, 3)
        if decode:
            motion = torch.cat([c, self.expr2latent(expr)], -1)
            offsets = self.decoder(motion) * OFFSET_UNIT_M
        return SpeechOutput(lip=lip.view(b, t, -1, 3) * OFFSET_UNIT_M, wrinkle=wrinkle, expr=expr, offsets=offsets,
                            lip_latent=c, wrinkle_latent=w)


def sequence_l2(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Eq. 9-11 and 16 for one sequence: the L2 norm of each frame's error, summed over frames, divided by
    the frame count (so the learning rate does not depend on sentence length). (B, T, ...) inputs."""
    diff = (pred - target).flatten(2)
    return diff.norm(dim=-1).mean()
