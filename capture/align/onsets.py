"""Energy-based refinement of word onsets that follow a silence.

An aligner's boundary between a silence and the next word is its least reliable one: the
acoustic model's silence absorbs a soft nasal or a stop's onset (the word starts late), or
the word absorbs a comma pause (it starts early), and pocketsphinx cannot start a word before
its third frame nor DTW before the margin it was given. Where a word follows a pause (or is
the first word), the silence between them is found in the short-time energy: frames below a
threshold set between the take's noise floor and its speech level. The onset moves to the end
of the silent run that overlaps the aligner's own pause most, if that run ends within the
word's first part. A word that starts with a stop or an affricate starts with its closure,
which is silent after a pause: its onset is put one closure before the burst, the closure
lasting a fraction of the take's median phone duration (so it scales with the speaking rate). Words inside
continuous speech keep the aligner's boundary.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture.align.alignment import Alignment, Interval
from capture.align.lexicon import pronunciation

STOPS = frozenset({"P", "B", "T", "D", "K", "G", "CH", "JH"})
"""ARPAbet phones that begin with a closure."""

HOP_S = 0.005
WINDOW_S = 0.015


@dataclass(frozen=True)
class OnsetConfig:
    """How silence is told from speech around an onset."""

    level: float = 0.2
    """Threshold between the noise floor (0) and the speech level (1), in dB."""
    min_silence_s: float = 0.02
    """Shortest run of quiet frames that counts as a silence."""
    reach_s: float = 0.25
    """Farthest an onset may move, seconds."""
    closure_phones: float = 0.5
    """A word-initial stop's closure, in the take's median phone durations."""
    absorbed_pause_s: float = 0.12
    """A word with no aligned pause before it is refined only if a silence at least this long
    starts at its onset (a pause the word absorbed; shorter ones are stop closures)."""


def frame_energy_db(samples: np.ndarray, sample_rate: int) -> np.ndarray:
    """(T,) log energy of WINDOW_S frames every HOP_S, frame t centred at t * HOP_S."""
    hop, win = int(round(HOP_S * sample_rate)), int(round(WINDOW_S * sample_rate))
    x = np.concatenate([np.zeros(win // 2), samples.astype(np.float64), np.zeros(win)])
    power = np.convolve(x**2, np.ones(win) / win, mode="valid")[::hop]
    return 10.0 * np.log10(power[: int(np.ceil(samples.size / hop))] + 1e-12)


def _silent_runs(quiet: np.ndarray, min_frames: int) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], quiet.astype(np.int8), [0]])))
    return [(a, b) for a, b in zip(edges[::2], edges[1::2]) if b - a >= min_frames]


def refine_onsets(alignment: Alignment, samples: np.ndarray, sample_rate: int,
                  config: OnsetConfig = OnsetConfig()) -> Alignment:
    """``alignment`` with the onsets of words after a silence moved to the silence's end."""
    energy = frame_energy_db(samples, sample_rate)
    floor, speech = np.percentile(energy, 10), np.percentile(energy, 95)
    if speech - floor < 6.0:
        return alignment
    runs = _silent_runs(energy < floor + config.level * (speech - floor), int(round(config.min_silence_s / HOP_S)))
    words = list(alignment.words)
    counts = np.array([max(len(pronunciation(w.label)), 1) for w in words], np.float64)
    closure_s = config.closure_phones * float(np.median([w.duration_s for w in words] / counts))
    for k, w in enumerate(words):
        before = words[k - 1].end_s if k else 0.0
        pause = (before, w.start_s + 2 * HOP_S)
        best, overlap = None, 0.0
        for a, b in runs:
            start, end = float(a * HOP_S), float(b * HOP_S)
            if end <= before or start >= w.start_s + config.reach_s:
                continue
            if k and w.start_s - before < HOP_S and (end - start < config.absorbed_pause_s or start > w.start_s):
                continue
            shared = min(end, pause[1]) - max(start, pause[0])
            if shared > overlap:
                best, overlap = end, shared
                if pronunciation(w.label)[:1] and pronunciation(w.label)[0] in STOPS:
                    best = max(start, end - closure_s)
        limit = w.start_s + min(config.reach_s, 0.5 * w.duration_s)
        if best is not None and before <= best <= limit and abs(best - w.start_s) <= config.reach_s:
            words[k] = Interval(w.label, best, w.end_s, w.score)
            if k:
                prev = words[k - 1]
                words[k - 1] = Interval(prev.label, prev.start_s, min(prev.end_s, best), prev.score)
    return _moved(alignment, tuple(words))


def _moved(alignment: Alignment, words: tuple[Interval, ...]) -> Alignment:
    """The alignment with new word onsets; each word's first phone follows its word."""
    phones = list(alignment.phones)
    for old, new in zip(alignment.words, words):
        if old.start_s == new.start_s:
            continue
        inside = [i for i, p in enumerate(phones) if old.start_s - 1e-9 <= p.start_s < old.end_s - 1e-9]
        if inside:
            first = phones[inside[0]]
            end = first.end_s if first.end_s > new.start_s else new.start_s + HOP_S
            phones[inside[0]] = Interval(first.label, new.start_s, end, first.score)
    pauses = tuple(Interval("", a.end_s, b.start_s) for a, b in zip(words, words[1:]) if b.start_s - a.end_s > 1e-9)
    lead = tuple(p for p in alignment.pauses if p.end_s <= words[0].start_s + 1e-9)
    return Alignment(alignment.method, words, tuple(phones), lead + pauses, alignment.cost)
