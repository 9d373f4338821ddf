"""One take end to end: voice activity, alignment (with the fallback), mismatch verdict and
the trimmed frame range."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from capture.align.alignment import Alignment, AlignmentError
from capture.align.config import AlignConfig
from capture.align.dtw import DtwConfig, align_dtw
from capture.align.forced import align_pocketsphinx
from capture.align.mismatch import MismatchConfig, Verdict, judge
from capture.align.onsets import refine_onsets
from capture.align.vad import Segment, active_windows, segments_of, speech_probabilities
from capture.prompts import normalise_words
from gsdata.media.wav import resample

log = logging.getLogger("gsdata.align")

ALIGN_RATE = 16000
"""The rate the aligners work at (pocketsphinx's en-us model, silero-vad)."""


@dataclass(frozen=True)
class TakeAlignment:
    alignment: Alignment | None
    speech: tuple[Segment, ...]
    verdict: Verdict
    notes: tuple[str, ...]
    """Why a fallback was taken, for the report."""

    @property
    def onset_s(self) -> float:
        if self.alignment is not None:
            return self.alignment.onset_s
        return self.speech[0].start_s if self.speech else 0.0

    @property
    def offset_s(self) -> float:
        if self.alignment is not None:
            return self.alignment.offset_s
        return self.speech[-1].end_s if self.speech else 0.0


def mismatch_config(config: AlignConfig) -> MismatchConfig:
    return MismatchConfig(max_unaligned_speech_s=config.max_unaligned_speech_s, max_pause_s=config.max_pause_s,
                          max_word_stretch=config.max_word_stretch, edge_guard_s=config.edge_guard_s,
                          max_warp_cost=config.max_warp_cost, max_deficit=config.max_deficit)


def to_align_rate(samples: np.ndarray, sample_rate: int) -> np.ndarray:
    """Mono ``samples`` (N,) at ``sample_rate`` Hz -> float32 at ALIGN_RATE Hz."""

    if sample_rate <= 0:
        raise ValueError(f"sample rate must be positive, got {sample_rate}")
    if sample_rate == ALIGN_RATE:
        return np.asarray(samples, np.float32)
    return resample(np.asarray(samples), sample_rate, ALIGN_RATE)


def align_text(samples: np.ndarray, sample_rate: int, text: str, config: AlignConfig) -> TakeAlignment:
    """Align prompt ``text`` to mono ``samples`` (N,) at any rate (resampled to ALIGN_RATE;
    times in seconds from the first sample). Never raises for what the audio holds: a take
    no aligner fits gets a flagged verdict."""

    words = normalise_words(text)
    samples, sample_rate = to_align_rate(samples, sample_rate), ALIGN_RATE
    probabilities = speech_probabilities(samples, sample_rate)
    speech = segments_of(probabilities, samples.size, config.vad_threshold, config.vad_min_silence_ms)
    active = active_windows(probabilities, config.vad_threshold)
    notes: list[str] = []
    alignment: Alignment | None = None
    if not speech:
        verdict = judge(None, speech, mismatch_config(config), "no speech found by voice activity")
        return TakeAlignment(None, speech, verdict, ("no speech",))
    if config.method in ("auto", "pocketsphinx"):
        try:
            alignment = align_pocketsphinx(samples, sample_rate, words)
        except (AlignmentError, RuntimeError) as exc:  # RuntimeError: pocketsphinx's own failures
            notes.append(f"pocketsphinx: {exc}")
    if alignment is None and config.method in ("auto", "dtw"):
        try:
            alignment = align_dtw(samples, sample_rate, text, words, (speech[0].start_s, speech[-1].end_s),
                                  DtwConfig(config.dtw_voice, band_fraction=config.dtw_band_fraction))
        except AlignmentError as exc:
            notes.append(str(exc))
    if alignment is not None and config.refine_onsets:
        alignment = refine_onsets(alignment, samples, sample_rate)
    if notes:
        log.info("align: %s", "; ".join(notes))
    verdict = judge(alignment, active, mismatch_config(config), "; ".join(notes))
    return TakeAlignment(alignment, speech, verdict, tuple(notes))


def frame_range(onset_s: float, offset_s: float, pad_s: float, fps: float, n_frames: int,
                offset_audio_s: float = 0.0, drift_ppm: float = 0.0) -> tuple[int, int]:
    """Inclusive [first, last] video frames from speech onset - pad to offset + pad.

    Times are on the audio clock; the sync fit maps them to video time:
    t_video = (t_audio - offset_audio_s) / (1 + drift_ppm 1e-6), frame k at t_video = k / fps.
    """
    scale = 1.0 + drift_ppm * 1e-6
    start = (onset_s - pad_s - offset_audio_s) / scale
    end = (offset_s + pad_s - offset_audio_s) / scale
    last = max(n_frames - 1, 0)
    first = int(np.clip(np.floor(start * fps), 0, last))
    return first, int(np.clip(np.ceil(end * fps), first, last))
