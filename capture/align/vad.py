"""Voice activity with silero-vad's shipped model."""

from __future__ import annotations

import threading
import warnings
from dataclasses import dataclass
from functools import cache

import numpy as np

VAD_RATE = 16000
_LOCK = threading.Lock()


@dataclass(frozen=True)
class Segment:
    """A stretch of speech, in seconds from the first sample."""

    start_s: float
    end_s: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


@cache
def _model():
    from silero_vad import load_silero_vad

    return load_silero_vad()


def speech_segments(samples: np.ndarray, sample_rate: int, threshold: float = 0.5,
                    min_silence_ms: int = 100, min_speech_ms: int = 120) -> tuple[Segment, ...]:
    """Speech in mono float audio ``samples`` (N,) at 16 kHz, in order.

    No padding is added around the model's decisions (silero's default pads 30 ms): the
    aligners need the onset, and the trim adds its own pad.
    """
    import torch
    from silero_vad import get_speech_timestamps

    if sample_rate != VAD_RATE:
        raise ValueError(f"voice activity needs {VAD_RATE} Hz audio, got {sample_rate} Hz")
    if samples.ndim != 1:
        raise ValueError(f"voice activity needs mono audio (N,), got shape {samples.shape}")
    with _LOCK, torch.no_grad(), warnings.catch_warnings():
        # silero-vad loads its model with APIs torch and importlib now deprecate.
        warnings.simplefilter("ignore", FutureWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        model = _model()
        model.reset_states()
        stamps = get_speech_timestamps(torch.from_numpy(np.ascontiguousarray(samples, np.float32)), model,
                                       threshold=threshold, sampling_rate=VAD_RATE,
                                       min_speech_duration_ms=min_speech_ms,
                                       min_silence_duration_ms=min_silence_ms, speech_pad_ms=0)
    return tuple(Segment(s["start"] / VAD_RATE, s["end"] / VAD_RATE) for s in stamps)


def speech_within(segments: tuple[Segment, ...], start_s: float, end_s: float) -> float:
    """Seconds of speech in [start_s, end_s)."""
    return float(sum(max(0.0, min(s.end_s, end_s) - max(s.start_s, start_s)) for s in segments))
