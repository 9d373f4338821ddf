"""The `gsdata align` stage: prompts aligned to every ingested take."""

from __future__ import annotations

from capture.align.config import AlignConfig
from capture.align.steps import ALIGN_STEPS
from gsdata.registry import Stage

STAGE = Stage(name="align", help="Align each take's TIMIT prompt at word and phone level (pocketsphinx, or "
              "espeak-ng + DTW), trim to the speech, flag takes that are not their prompt.",
              config=AlignConfig, steps=ALIGN_STEPS)
