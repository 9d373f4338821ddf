"""Alignment real-time factor: seconds of compute per second of speech, per aligner."""

from __future__ import annotations

import time

import numpy as np

from capture.align.config import AlignConfig
from capture.align.take import align_text
from capture.prompts import prompt_by_id
from gsdata.media.tts import synthesize

PROMPTS = ("SA1", "SA2", "SI263", "SX3")


def main() -> dict:
    audio = []
    for pid in PROMPTS:
        u = synthesize(prompt_by_id(pid).text, sample_rate=16000)
        audio.append(np.concatenate([np.zeros(8000, np.float32), u.samples, np.zeros(8000, np.float32)]))
    seconds = sum(a.size for a in audio) / 16000
    align_text(audio[0], 16000, prompt_by_id(PROMPTS[0]).text, AlignConfig())  # loads the models
    out: dict = {"audio_s": round(seconds, 3)}
    for method in ("pocketsphinx", "dtw", "auto"):
        start = time.perf_counter()
        for pid, samples in zip(PROMPTS, audio):
            align_text(samples, 16000, prompt_by_id(pid).text, AlignConfig(method=method))
        out[f"align_rtf_{method}"] = round((time.perf_counter() - start) / seconds, 4)
    return out

