"""The `gsdata train` stage: the speech model (the Gaussian avatar's steps join at merge)."""

from __future__ import annotations

from gsdata.registry import Stage
from training.config import TrainConfig
from training.speech.steps import SPEECH_STEPS

STEPS = SPEECH_STEPS

STAGE = Stage(description="Train a subject's models: the audio-driven speech model (wav2vec2 conv features, "
              "lip / wrinkle / expression encoders, a masked transformer decoder to FLAME vertex offsets).",
              config=TrainConfig, steps=STEPS)
