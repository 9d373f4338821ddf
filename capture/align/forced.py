"""Forced alignment of a prompt with pocketsphinx's shipped en-us acoustic model.

Two passes, as pocketsphinx does it: a word-level alignment search over the prompt (with
optional silence between words), then a sub-word pass over the same audio that gives the
phones. pocketsphinx frames are 10 ms; a word starts at the first frame of its first phone.

Words missing from the CMU dictionary are added with espeak-ng's pronunciation. A search
that does not reach the end of the prompt within the default beams is retried once with
wide beams; if that fails too the prompt cannot be aligned (the caller may fall back to DTW).
"""

from __future__ import annotations

import os
import re
import threading
from dataclasses import dataclass
from functools import cache

import numpy as np

from capture.align.alignment import Alignment, AlignmentError, Interval
from capture.align.lexicon import model_dir, out_of_dictionary

FRAME_S = 0.01
SAMPLE_RATE = 16000
_ALTERNATE = re.compile(r"\(\d+\)$")
_LOCK = threading.Lock()


@dataclass(frozen=True)
class Beams:
    """pocketsphinx search beams (probability ratios to the best path)."""

    beam: float
    wbeam: float


DEFAULT_BEAMS = Beams(1e-48, 7e-29)
WIDE_BEAMS = Beams(1e-80, 1e-60)


@cache
def _decoder(beams: Beams):
    from pocketsphinx import Decoder

    model = model_dir()
    return Decoder(hmm=os.fspath(model / "en-us"), dict=os.fspath(model / "cmudict-en-us.dict"), lm=None,
                   samprate=SAMPLE_RATE, loglevel="FATAL", beam=beams.beam, pbeam=beams.beam, wbeam=beams.wbeam)


def to_pcm16(samples: np.ndarray) -> bytes:
    """float (N,) in [-1, 1] -> int16 PCM bytes with one LSB of seeded dither.

    Digital silence (exact zeros) gives pocketsphinx -inf log energies that derail the
    search; real microphones never produce it, synthetic audio does. The dither is seeded
    so the same audio always aligns the same way.
    """
    noise = np.random.default_rng(0).integers(-1, 2, samples.shape[0])
    ints = np.clip(np.rint(samples.astype(np.float64) * 32767.0) + noise, -32768, 32767)
    return ints.astype("<i2").tobytes()


def _search(decoder, pcm: bytes, text: str) -> bool:
    """Run both passes; False when the word pass does not reach the end of the prompt."""
    decoder.set_align_text(text)
    decoder.start_utt()
    decoder.process_raw(pcm, full_utt=True)
    decoder.end_utt()
    hyp = decoder.hyp()
    if hyp is None or hyp.hypstr.split() != text.split():
        return False
    try:
        decoder.set_alignment()
    except RuntimeError:
        return False
    decoder.start_utt()
    decoder.process_raw(pcm, full_utt=True)
    decoder.end_utt()
    return True


def _intervals(decoder, words: tuple[str, ...]) -> Alignment:
    alignment = decoder.get_alignment()
    timed_words, phones, pauses = [], [], []
    for entry in alignment:
        name = _ALTERNATE.sub("", entry.name)
        start, end = entry.start * FRAME_S, (entry.start + entry.duration) * FRAME_S
        score = entry.score / max(entry.duration, 1)
        if name.startswith("<") or name.startswith("["):
            pauses.append(Interval("", start, end, score))
            continue
        timed_words.append(Interval(words[len(timed_words)], start, end, score))
        for phone in entry:
            phones.append(Interval(phone.name, phone.start * FRAME_S, (phone.start + phone.duration) * FRAME_S,
                                   phone.score / max(phone.duration, 1)))
    return Alignment("pocketsphinx", tuple(timed_words), tuple(phones), tuple(pauses))


def align_pocketsphinx(samples: np.ndarray, sample_rate: int, words: tuple[str, ...]) -> Alignment:
    """Word and phone intervals of ``words`` (lowercase prompt tokens) in mono ``samples`` (N,)
    at 16 kHz, in seconds from the first sample. Raises AlignmentError when it cannot."""
    if sample_rate != SAMPLE_RATE:
        raise AlignmentError(f"pocketsphinx needs {SAMPLE_RATE} Hz audio, got {sample_rate} Hz")
    if not words:
        raise AlignmentError("pocketsphinx: the prompt has no words")
    extra = out_of_dictionary(words)
    pcm = to_pcm16(samples)
    text = " ".join(words)
    with _LOCK:
        for beams in (DEFAULT_BEAMS, WIDE_BEAMS):
            decoder = _decoder(beams)
            for i, (word, phones) in enumerate(extra.items()):
                if decoder.lookup_word(word) is None:
                    decoder.add_word(word, " ".join(phones), i == len(extra) - 1)
            if _search(decoder, pcm, text):
                return _intervals(decoder, words)
    raise AlignmentError(f"pocketsphinx could not align the {len(words)}-word prompt {text[:60]!r} "
                         f"to {samples.shape[0] / sample_rate:.2f} s of audio (even with wide beams)")
