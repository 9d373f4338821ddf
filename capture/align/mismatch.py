"""Is the speech of a take its prompt? Tests on an alignment and the voice activity.

Each test gives a statistic and a threshold; the take's score is the largest ratio of the two,
so a score of 1 or more flags it, and the reason names the test(s) that did:

- unaligned speech: speech (by voice activity) the aligner had to put in a silence between
  words, or before the first / after the last word, more than ``edge_guard_s`` from a word
  (reverberation and the aligner's boundary error live there). A restart ("She had your...
  She had your dark suit") or extra words end up there.
- long pause: the longest silence between two words (a hesitation).
- stretched word: the longest word against its expected length at the take's own speaking
  rate (its phone count times the take's median phone duration over its words), so a long
  word said slowly is not stretched; a forced alignment of the wrong words stretches some.
- pronunciation deficit (pocketsphinx only): the worst 0.3 s window's acoustic deficit of the
  prompt's path against a free phone loop, relative to the take's median frame score
  (``capture.align.goodness``): dropped words squeeze the prompt's phones, inserted ones
  stretch them, and that window's frames fit the prompt far worse than any phones.
- warp cost (DTW only): the path's mean frame distance against the band's; near 1 when the
  recording is not the prompt.
- not aligned: pocketsphinx could not fit the prompt at all and no fallback was allowed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from capture.align.alignment import Alignment
from capture.align.lexicon import phone_count
from capture.align.vad import Segment, speech_within

MIN_PHONES = 3
"""Phones a word is expected to last at least (the stretched-word test)."""


@dataclass(frozen=True)
class MismatchConfig:
    """Thresholds of the mismatch tests."""

    max_unaligned_speech_s: float = 0.25
    """Speech allowed outside the aligned words."""
    max_pause_s: float = 1.0
    """Longest silence allowed between two words."""
    max_word_stretch: float = 3.0
    """Largest ratio of a word's duration to its phone count times the take's median phone
    duration."""
    edge_guard_s: float = 0.1
    """Speech this close to an aligned word is not counted as unaligned, seconds."""
    max_warp_cost: float = 0.6
    """Largest DTW path cost (relative to the band) of a take that is its prompt."""
    max_deficit: float = 1.0
    """Largest pronunciation deficit (pocketsphinx) of a take that is its prompt."""


@dataclass(frozen=True)
class Verdict:
    flagged: bool
    score: float
    reason: str
    statistics: dict[str, float]

    def to_json(self) -> dict:
        return {"flagged": self.flagged, "score": round(self.score, 4) if math.isfinite(self.score) else None,
                "reason": self.reason, "statistics": {k: round(v, 4) for k, v in self.statistics.items()}}


def judge(alignment: Alignment | None, speech: tuple[Segment, ...], config: MismatchConfig,
          failure: str = "") -> Verdict:
    """The verdict on one take: ``alignment`` None when no aligner could fit the prompt
    (``failure`` says why); ``speech`` the voice-activity windows (``vad.active_windows``)."""
    if alignment is None:
        return Verdict(True, float("inf"), f"not aligned: {failure}", {})
    words = alignment.words
    gaps = [(a.end_s, b.start_s) for a, b in zip(words, words[1:])]
    guard = config.edge_guard_s
    outside = [(-1e9, words[0].start_s - guard), (words[-1].end_s + guard, 1e9),
               *((a + guard, b - guard) for a, b in gaps)]
    # A word is expected to last its phone count (at least MIN_PHONES: a short function word
    # may be said in full) times the take's median phone duration.
    phones = np.array([max(phone_count(w.label), MIN_PHONES) for w in words], np.float64)
    durations = np.array([w.duration_s for w in words])
    phone_s = max(float(np.median(durations / phones)), 1e-3)
    stats = {
        "unaligned_speech_s": sum(speech_within(speech, a, b) for a, b in outside if b > a),
        "longest_pause_s": max((b - a for a, b in gaps), default=0.0),
        "longest_word_s": float(durations.max()),
        "median_phone_s": phone_s,
        "word_stretch": float((durations / (phones * phone_s)).max()),
    }
    ratios = {
        "unaligned speech": stats["unaligned_speech_s"] / config.max_unaligned_speech_s,
        "long pause": stats["longest_pause_s"] / config.max_pause_s,
        "stretched word": stats["word_stretch"] / config.max_word_stretch,
    }
    if alignment.deficit is not None:
        stats["deficit"] = alignment.deficit
        ratios["pronunciation deficit"] = alignment.deficit / config.max_deficit
    if alignment.cost is not None:
        stats["warp_cost"] = alignment.cost
        ratios["warp cost"] = alignment.cost / config.max_warp_cost
    score = max(ratios.values())
    failed = [f"{name} ({value:.2f} x threshold)" for name, value in ratios.items() if value >= 1.0]
    return Verdict(bool(failed), float(score), "; ".join(failed), stats)
