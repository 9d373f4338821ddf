"""Voice activity with silero-vad's shipped model."""

from __future__ import annotations

import threading
import warnings
from dataclasses import dataclass
from functools import cache

import numpy as np

VAD_RATE = 16000
_WINDOW = 512
WINDOW_S = _WINDOW / VAD_RATE
"""silero-vad decides per 32 ms window at 16 kHz."""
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


def speech_probabilities(samples: np.ndarray, sample_rate: int) -> np.ndarray:
    """(W,) silero-vad speech probability of each WINDOW_S window of mono float audio
    ``samples`` (N,) at 16 kHz, window k starting at k * WINDOW_S."""
    import torch

    if sample_rate != VAD_RATE:
        raise ValueError(f"voice activity needs {VAD_RATE} Hz audio, got {sample_rate} Hz")
    if samples.ndim != 1:
        raise ValueError(f"voice activity needs mono audio (N,), got shape {samples.shape}")
    x = torch.from_numpy(np.ascontiguousarray(samples, np.float32))
    x = torch.nn.functional.pad(x, (0, (-x.shape[0]) % _WINDOW))
    with _LOCK, torch.no_grad(), warnings.catch_warnings():
        # silero-vad loads its model with APIs torch and importlib now deprecate.
        warnings.simplefilter("ignore", FutureWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        model = _model()
        model.reset_states()
        probs = [model(x[i:i + _WINDOW], VAD_RATE).item() for i in range(0, x.shape[0], _WINDOW)]
    return np.asarray(probs, np.float64)


def segments_of(probabilities: np.ndarray, n_samples: int, threshold: float = 0.5, min_silence_ms: int = 100,
                min_speech_ms: int = 120) -> tuple[Segment, ...]:
    """silero's speech segments from its window probabilities (hysteresis, short silences
    bridged, short bursts dropped). No padding is added around the model's decisions
    (silero's default pads 30 ms): the aligners need the onset, and the trim adds its own pad."""
    from silero_vad.utils_vad import get_speech_timestamps_from_probs

    stamps = get_speech_timestamps_from_probs(list(probabilities), sampling_rate=VAD_RATE, threshold=threshold,
                                              min_speech_duration_ms=min_speech_ms,
                                              min_silence_duration_ms=min_silence_ms, speech_pad_ms=0,
                                              audio_length_samples=n_samples)
    return tuple(Segment(s["start"] / VAD_RATE, s["end"] / VAD_RATE) for s in stamps)


def active_windows(probabilities: np.ndarray, threshold: float = 0.5) -> tuple[Segment, ...]:
    """Runs of windows whose own probability reaches ``threshold``: no hysteresis and no
    bridging, so a 150 ms comma pause or the silence after the last word stays silence."""
    active = np.concatenate([[False], probabilities >= threshold, [False]])
    edges = np.flatnonzero(np.diff(active.astype(np.int8)))
    return tuple(Segment(a * WINDOW_S, b * WINDOW_S) for a, b in zip(edges[::2], edges[1::2]))


def speech_segments(samples: np.ndarray, sample_rate: int, threshold: float = 0.5,
                    min_silence_ms: int = 100, min_speech_ms: int = 120) -> tuple[Segment, ...]:
    """Speech in mono float audio ``samples`` (N,) at 16 kHz, in order (see ``segments_of``)."""
    return segments_of(speech_probabilities(samples, sample_rate), samples.shape[0], threshold, min_silence_ms,
                       min_speech_ms)


def speech_within(segments: tuple[Segment, ...], start_s: float, end_s: float) -> float:
    """Seconds of speech in [start_s, end_s)."""
    return float(sum(max(0.0, min(s.end_s, end_s) - max(s.start_s, start_s)) for s in segments))
