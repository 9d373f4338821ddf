"""Energy-based refinement of word onsets at a silence.

An aligner's boundary between a silence and the next word is its least reliable one, in two
ways. The word absorbs the silence (a comma pause, or the lead-in): its onset lies inside the
pause, early. Or the silence model absorbs the word's soft start (a vowel, a nasal): the
aligner's pause holds the start of the word, which begins late. pocketsphinx cannot start a
word before its third frame nor DTW before the margin it was given. Silence is found in the
short-time energy: frames below a threshold set between the take's noise floor and its speech
level.

- Absorbed silence: a silent run ending inside the word's first part moves its onset to the
  run's end. After an aligned pause (or for the first word) the run that holds the onset;
  inside continuous speech the longest one longer than ``pause_phones`` phones (at the take's
  own rate), so a weak fricative or a closure is not taken for a pause.
- Late start: where the aligner put a pause before the word and the energy shows speech
  running from inside that pause up to the onset, the onset moves back to the end of the
  pause's last silent run longer than ``pause_phones`` phones.

A word that starts with a stop or an affricate starts with its closure, which is silent after
a pause: its onset is put one closure before the burst, the closure lasting a fraction of the
take's median phone duration (so it scales with the speaking rate). Words inside continuous
speech with no silence in their first part keep the aligner's boundary.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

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
    pause_phones: float = 1.5
    """Inside continuous speech (no aligned pause before the word), the shortest silence that
    counts as a pause the word absorbed, in the take's median phone durations (shorter ones
    are closures or weak fricatives)."""
    late_speech_s: float = 0.03
    """Least speech between a silence inside the aligner's pause and the word's onset that
    moves the onset back (three pocketsphinx frames), seconds."""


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
    """``alignment`` with the onsets of words at a silence moved to the silence's end."""
    energy = frame_energy_db(samples, sample_rate)
    floor, speech = np.percentile(energy, 10), np.percentile(energy, 95)
    if speech - floor < 6.0:
        return alignment
    found = _silent_runs(energy < floor + config.level * (speech - floor), int(round(config.min_silence_s / HOP_S)))
    runs = [(float(a * HOP_S), float(b * HOP_S)) for a, b in found]
    words = list(alignment.words)
    counts = np.array([max(len(pronunciation(w.label)), 1) for w in words], np.float64)
    phone_s = float(np.median([w.duration_s for w in words] / counts))
    for k, w in enumerate(words):
        before = words[k - 1].end_s if k else 0.0
        paused = k == 0 or w.start_s - before >= HOP_S
        shortest = config.min_silence_s if paused else config.pause_phones * phone_s
        onset = _absorbed_silence_end(w, before, runs, shortest, config.reach_s, paused)
        if onset is None and paused:
            onset = _late_start(w, before, runs, config.pause_phones * phone_s, config.late_speech_s)
        if onset is None:
            continue
        start, end = onset
        phones = pronunciation(w.label)
        best = max(start, end - config.closure_phones * phone_s) if phones[:1] and phones[0] in STOPS else end
        words[k] = Interval(w.label, max(best, before), w.end_s, w.score)
        if k:
            prev = words[k - 1]
            words[k - 1] = Interval(prev.label, prev.start_s, min(prev.end_s, words[k].start_s), prev.score)
    return _moved(alignment, tuple(words))


def _absorbed_silence_end(word: Interval, before: float, runs: list[tuple[float, float]], min_s: float,
                          reach_s: float, paused: bool) -> tuple[float, float] | None:
    """The silent run (start, end), at least ``min_s`` long after ``before`` (the previous
    word's end), that ends inside the word's first part: after a pause the one that holds the
    onset (later runs there are the word's own closures), else the longest."""
    limit = word.start_s + min(reach_s, 0.5 * word.duration_s)
    inside = [(max(a, before), b) for a, b in runs if word.start_s < b <= limit and b - max(a, before) >= min_s]
    if paused:
        inside = [(a, b) for a, b in inside if a <= word.start_s + 2 * HOP_S]
    return max(inside, key=lambda r: r[1] - r[0]) if inside else None


def _late_start(word: Interval, before: float, runs: list[tuple[float, float]], min_s: float,
                min_speech_s: float) -> tuple[float, float] | None:
    """The last silent run at least ``min_s`` long inside the aligner's pause (``before`` to
    the word's onset; shorter runs there are closures of the word's own stops), if speech
    runs from its end up to the onset for at least ``min_speech_s``."""
    inside = [(a, b) for a, b in runs if before < b <= word.start_s and b - max(a, before) >= min_s]
    if not inside or word.start_s - inside[-1][1] < min_speech_s:
        return None
    return inside[-1]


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
    return replace(alignment, words=words, phones=tuple(phones), pauses=lead + pauses)
