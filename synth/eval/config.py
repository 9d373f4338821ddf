"""`gsdata eval`'s settings ([eval] in gsdata.toml, --speech.KEY=VALUE on the command line)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class SpeechEvalConfig:
    """What the speech evaluator needs beyond the trained model."""

    syncnet_weights: str | None = None
    """Local path of syncnet_python's `syncnet_v2.model` (a state dict) for LSE-D / LSE-C; None reads
    $GSDATA_SYNCNET_WEIGHTS; with neither, lse_d / lse_c are null and lse_reason says why. Nothing is
    downloaded."""


@dataclass(frozen=True)
class EvalConfig:
    """Settings of the evaluators that take any."""

    speech: SpeechEvalConfig = field(default_factory=SpeechEvalConfig)
    """The speech evaluator (SyncNet weights)."""
