"""The train stage's config ([train] in gsdata.toml): one group per model trained."""

from __future__ import annotations

from dataclasses import dataclass, field

from training.speech.config import SpeechConfig


@dataclass(frozen=True)
class TrainConfig:
    """What `gsdata train` trains: the speech model (the Gaussian avatar's group joins at merge)."""

    speech: SpeechConfig = field(default_factory=SpeechConfig)
    """The audio-driven sequence model (paper Sec. 4.2)."""
