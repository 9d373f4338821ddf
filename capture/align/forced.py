"""Forced alignment of a prompt with pocketsphinx's shipped en-us acoustic model.

Two passes, as pocketsphinx does it: a word-level alignment search over the prompt (with
optional silence between words), then a sub-word pass over the same audio that gives the
phones. pocketsphinx frames are 10 ms (but see Beams.frame_rate); a word starts at the first
frame of its first phone.

Words missing from the CMU dictionary are added with espeak-ng's pronunciation. A search
that does not reach the end of the prompt within the default beams, or whose phone pass
loses its path (pocketsphinx's "Alignment failed in frame N"), is retried with wide beams,
then with wide beams and shorter frames (fast speech). If a word pass succeeded but no phone
pass did, the words of the word pass are returned without phones; if no word pass succeeded
the prompt cannot be aligned (the caller may fall back to DTW). Every take gets a new
decoder (see ``_decoder``). The word pass's frame scores are compared with a free phone
loop's (``capture.align.goodness``): the alignment's ``deficit``.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, replace

import numpy as np

from capture.align.alignment import Alignment, AlignmentError, Interval
from capture.align.goodness import WINDOW_S, frame_scores, phone_loop_scores, worst_deficit
from capture.align.lexicon import model_dir, out_of_dictionary

SAMPLE_RATE = 16000
_ALTERNATE = re.compile(r"\(\d+\)$")


@dataclass(frozen=True)
class Beams:
    """pocketsphinx search beams (probability ratios to the best path) and frame rate."""

    beam: float
    wbeam: float
    frame_rate: int = 100
    """Frames per second. Each phone takes at least 3 frames (its HMM's states), so at 100 a
    phone shorter than 30 ms (fast speech) cannot be fitted; the last try uses more."""

    @property
    def frame_s(self) -> float:
        return 1.0 / self.frame_rate


SILENCE_PROB = 1e-7
"""Prior of an optional silence between two words (pocketsphinx's default is 0.005). With
the default, the search on slow or unfamiliar voices puts silences inside continuous speech
and squeezes the words around them; a real pause's acoustics still win over this prior."""
DEFAULT_BEAMS = Beams(1e-48, 7e-29)
WIDE_BEAMS = Beams(1e-80, 1e-60)
FAST_BEAMS = Beams(1e-80, 1e-60, frame_rate=150)
TRIES = (DEFAULT_BEAMS, WIDE_BEAMS, FAST_BEAMS)


def _decoder(beams: Beams):
    """A new decoder: pocketsphinx carries state (the cepstral mean, the search) from one
    utterance to the next, so a decoder is never reused and a take aligns the same way
    whatever was aligned before it. Every senone is scored in every frame so the word
    pass's scores compare with the phone loop's (capture.align.goodness)."""
    from pocketsphinx import Decoder

    model = model_dir()
    return Decoder(hmm=os.fspath(model / "en-us"), dict=os.fspath(model / "cmudict-en-us.dict"), lm=None,
                   samprate=SAMPLE_RATE, frate=beams.frame_rate, loglevel="FATAL", beam=beams.beam,
                   pbeam=beams.beam, wbeam=beams.wbeam, silprob=SILENCE_PROB, compallsen=True)


def to_pcm16(samples: np.ndarray) -> bytes:
    """float (N,) in [-1, 1] -> int16 PCM bytes with one LSB of seeded dither.

    Digital silence (exact zeros) gives pocketsphinx -inf log energies that derail the
    search; real microphones never produce it, synthetic audio does. The dither is seeded
    so the same audio always aligns the same way.
    """
    noise = np.random.default_rng(0).integers(-1, 2, samples.shape[0])
    ints = np.clip(np.rint(samples.astype(np.float64) * 32767.0) + noise, -32768, 32767)
    return ints.astype("<i2").tobytes()


def _word_pass(decoder, pcm: bytes, text: str) -> bool:
    """The word-level alignment search; False when it does not reach the end of the prompt."""
    decoder.set_align_text(text)
    decoder.start_utt()
    decoder.process_raw(pcm, full_utt=True)
    try:
        decoder.end_utt()
    except RuntimeError:
        return False
    hyp = decoder.hyp()
    return hyp is not None and hyp.hypstr.split() == text.split()


def _phone_pass(decoder, pcm: bytes) -> bool:
    """The sub-word pass after a successful word pass; False when pocketsphinx's state
    alignment fails ("Alignment failed in frame N": the phone search loses the path)."""
    try:
        decoder.set_alignment()
        decoder.start_utt()
        decoder.process_raw(pcm, full_utt=True)
        decoder.end_utt()
    except RuntimeError:
        return False
    return True


def _word_segments(decoder, words: tuple[str, ...], frame_s: float) -> Alignment:
    """Word intervals of the word pass alone (no phones): used when no phone pass succeeds."""
    timed, pauses = [], []
    for seg in decoder.seg():
        name = _ALTERNATE.sub("", seg.word)
        start, end = seg.start_frame * frame_s, (seg.end_frame + 1) * frame_s
        if name.startswith("<") or name.startswith("["):
            if end > start:
                pauses.append(Interval("", start, end))
            continue
        timed.append(Interval(words[len(timed)], start, end))
    return Alignment("pocketsphinx", tuple(timed), (), tuple(pauses))


def _intervals(decoder, words: tuple[str, ...], frame_s: float) -> Alignment:
    alignment = decoder.get_alignment()
    timed_words, phones, pauses = [], [], []
    for entry in alignment:
        name = _ALTERNATE.sub("", entry.name)
        start, end = entry.start * frame_s, (entry.start + entry.duration) * frame_s
        score = entry.score / max(entry.duration, 1)
        if name.startswith("<") or name.startswith("["):
            pauses.append(Interval("", start, end, score))
            continue
        timed_words.append(Interval(words[len(timed_words)], start, end, score))
        for phone in entry:
            phones.append(Interval(phone.name, phone.start * frame_s, (phone.start + phone.duration) * frame_s,
                                   phone.score / max(phone.duration, 1)))
    return Alignment("pocketsphinx", tuple(timed_words), tuple(phones), tuple(pauses))


def _with_deficit(alignment: Alignment, pcm: bytes, forced: np.ndarray, beams: Beams) -> Alignment:
    """``alignment`` with its pronunciation deficit over the words' frames."""
    span = (int(round(alignment.onset_s * beams.frame_rate)), int(round(alignment.offset_s * beams.frame_rate)) - 1)
    loop = phone_loop_scores(pcm, SAMPLE_RATE, beams.frame_rate)
    window = int(round(WINDOW_S * beams.frame_rate))
    return replace(alignment, deficit=worst_deficit(forced, loop, span, window))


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
    word_level: tuple[Alignment, np.ndarray, Beams] | None = None
    for beams in TRIES:
        decoder = _decoder(beams)
        for i, (word, phones) in enumerate(extra.items()):
            decoder.add_word(word, " ".join(phones), i == len(extra) - 1)
        if not _word_pass(decoder, pcm, text):
            continue
        forced = frame_scores(decoder, decoder.n_frames())
        segments = _word_segments(decoder, words, beams.frame_s)
        if _phone_pass(decoder, pcm):
            return _with_deficit(_intervals(decoder, words, beams.frame_s), pcm, forced, beams)
        word_level = word_level or (segments, forced, beams)
    if word_level is not None:
        segments, forced, beams = word_level
        return _with_deficit(segments, pcm, forced, beams)
    raise AlignmentError(f"pocketsphinx could not align the {len(words)}-word prompt {text[:60]!r} "
                         f"to {samples.shape[0] / sample_rate:.2f} s of audio (even with wide beams, short frames)")
