"""Recorded-speech stand-ins for testing the aligner beyond the rig's own voice.

A take is a prompt spoken by espeak-ng (any voice / variant, any rate), with a lead-in and a
tail of silence, optionally degraded by additive noise at a given SNR, in a plain or a
reverberant room, at any sample rate. The truth is espeak's own schedule: the onset of each
word unit (a unit may cover "on the"), keyed by the index of its first prompt token, as
``gsdata eval --stage align`` compares them.

Noise models:
- ``white``: Gaussian white noise added to the dry speech;
- ``room``: the speech convolved with a synthetic room impulse response (direct path, then
  exponentially decaying Gaussian reflections for the given RT60) plus pink noise convolved
  with another response from the same room (diffuse, coloured background).
The SNR is the speech power over the span of the utterance against the noise power.
A mismatched take speaks other words than its prompt: another sentence, the prompt with words
dropped, or the prompt with words inserted.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.signal import fftconvolve

from capture.prompts import normalise_words
from gsdata.media.tts import synthesize

Noise = Literal["none", "white", "room"]
Mismatch = Literal["none", "other-sentence", "dropped", "inserted"]
INSERTED_WORDS = "you know I mean"
"""Spoken into the middle of a prompt for an ``inserted`` mismatch."""


@dataclass(frozen=True)
class Condition:
    """How a take is spoken and recorded."""

    voice: str = "en-us"
    """espeak-ng voice, optionally with a variant (``en+f3``)."""
    rate_wpm: int = 160
    """Speaking rate, words per minute (espeak's 80-450)."""
    lead_s: float = 0.5
    """Silence before the speech, seconds."""
    tail_s: float = 0.5
    """Silence after the speech, seconds."""
    noise: Noise = "none"
    """Degradation: none, white noise, or a reverberant room with pink noise."""
    snr_db: float = 30.0
    """Speech to noise power ratio, dB (ignored for ``none``)."""
    rt60_s: float = 0.4
    """Room reverberation time (``room`` only), seconds."""
    sample_rate: int = 16000
    """Sample rate of the recording, Hz."""

    @property
    def name(self) -> str:
        noise = "clean" if self.noise == "none" else f"{self.noise}{self.snr_db:g}dB"
        return f"{self.voice}/{self.rate_wpm}wpm/lead{self.lead_s:g}/{noise}/{self.sample_rate // 1000}k"


@dataclass(frozen=True)
class SpeechTake:
    """One recording of a prompt: ``samples`` float32 (N,) at ``sample_rate`` Hz."""

    prompt_text: str
    spoken_text: str
    mismatch: Mismatch
    samples: np.ndarray
    sample_rate: int
    onsets: tuple[tuple[int, float], ...]
    """(index of the unit's first prompt token, true onset in seconds); empty when mismatched."""
    condition: Condition
    pauses_before: tuple[float, ...] = ()
    """Per onset: the silence before that unit in the speech, seconds (the lead-in for the
    first, espeak's pause phones between words for the others)."""


def _seed(*parts: object) -> int:
    return zlib.crc32(repr(parts).encode())


def room_impulse_response(rt60_s: float, sample_rate: int, rng: np.random.Generator) -> np.ndarray:
    """(L,) float64: 1 at t = 0 (the direct path), then reflections from 2.5 ms on, Gaussian
    with an exponential envelope that falls 60 dB in ``rt60_s``, at 0.3 of the direct energy."""
    n = int(rt60_s * sample_rate)
    t = np.arange(n) / sample_rate
    tail = rng.normal(size=n) * np.exp(-6.91 * t / rt60_s)
    tail[: int(0.0025 * sample_rate)] = 0.0
    tail *= np.sqrt(0.3 / max(float(np.sum(tail**2)), 1e-12))
    tail[0] = 1.0
    return tail


def pink_noise(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n,) unit-variance noise with a 1/f power spectrum."""
    spectrum = np.fft.rfft(rng.normal(size=n))
    f = np.arange(spectrum.size, dtype=np.float64)
    spectrum /= np.sqrt(np.maximum(f, 1.0))
    x = np.fft.irfft(spectrum, n)
    return x / (x.std() + 1e-12)


def degrade(speech: np.ndarray, span: tuple[int, int], condition: Condition, seed: int) -> np.ndarray:
    """``speech`` (N,) with the condition's room and noise; ``span`` the samples the utterance covers."""
    rng = np.random.default_rng(seed)
    x = speech.astype(np.float64)
    if condition.noise == "none":
        return x.astype(np.float32)
    if condition.noise == "room":
        x = fftconvolve(x, room_impulse_response(condition.rt60_s, condition.sample_rate, rng))[: x.size]
        noise = fftconvolve(pink_noise(x.size, rng),
                            room_impulse_response(condition.rt60_s, condition.sample_rate, rng))[: x.size]
    else:
        noise = rng.normal(size=x.size)
    power = float(np.mean(x[span[0]:span[1]] ** 2))
    noise *= np.sqrt(power / 10 ** (condition.snr_db / 10) / float(np.mean(noise**2)))
    out = x + noise
    return (out / max(1.0, float(np.abs(out).max()) / 0.9)).astype(np.float32)


def spoken_text(prompt_text: str, mismatch: Mismatch, other_text: str) -> str:
    """The words actually read for a mismatch kind."""
    words = prompt_text.rstrip(".?!").split()
    middle = len(words) // 2
    if mismatch == "other-sentence":
        return other_text
    if mismatch == "dropped":
        return " ".join(words[: middle - 1] + words[middle + 1:]) + "."
    if mismatch == "inserted":
        return " ".join(words[:middle] + INSERTED_WORDS.split() + words[middle:]) + "."
    return prompt_text


def _truth_onsets(prompt_text: str, units: tuple) -> tuple[tuple[int, float, float], ...]:
    """(first token index, onset, silence before it) of each word unit; the first unit's
    silence is counted from the start of the synthesised audio."""
    out, k, end = [], 0, 0.0
    for unit in units:
        tokens = normalise_words(unit.word)
        if tokens:
            out.append((k, unit.start_s, unit.start_s - end))
            k += len(tokens)
            end = unit.end_s
    if k != len(normalise_words(prompt_text)):
        raise ValueError(f"espeak's word units of {prompt_text!r} do not cover its words")
    return tuple(out)


def make_take(prompt_text: str, condition: Condition, mismatch: Mismatch = "none",
              other_text: str = "") -> SpeechTake:
    """The prompt (or the mismatched words) spoken and recorded under ``condition``."""
    said = spoken_text(prompt_text, mismatch, other_text)
    u = synthesize(said, voice=condition.voice, rate_wpm=condition.rate_wpm, sample_rate=condition.sample_rate)
    rate = condition.sample_rate
    lead, tail = int(round(condition.lead_s * rate)), int(round(condition.tail_s * rate))
    dry = np.concatenate([np.zeros(lead, np.float32), u.samples, np.zeros(tail, np.float32)])
    samples = degrade(dry, (lead, lead + u.samples.size), condition, _seed(said, condition))
    truth = () if mismatch != "none" else _truth_onsets(said, u.words)
    onsets = tuple((k, t + condition.lead_s) for k, t, _ in truth)
    pauses = tuple(gap + (condition.lead_s if i == 0 else 0.0) for i, (_, _, gap) in enumerate(truth))
    return SpeechTake(prompt_text, said, mismatch, samples, rate, onsets, condition, pauses)
