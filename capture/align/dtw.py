"""Model-free alignment, the aeneas method: speak the prompt with espeak-ng (whose word and
phone times are known), compute MFCCs of both signals, and map the synthetic times onto the
recording along a banded dynamic-time-warping path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.fft import dct, rfft

from capture.align.alignment import Alignment, AlignmentError, Interval
from capture.prompts import normalise_words
from gsdata.media.tts import synthesize

HOP_S = 0.01
WINDOW_S = 0.025
N_MELS = 26
N_CEPS = 13
MARGIN_S = 0.1
"""Silence kept around the speech of both signals before warping."""
MAX_CELLS = 40_000_000


@dataclass(frozen=True)
class DtwConfig:
    """How the prompt is spoken and how far the warp may leave the diagonal."""

    voice: str = "en-us"
    rate_wpm: int = 160
    band_fraction: float = 0.25
    """Sakoe-Chiba band radius as a fraction of the longer signal (at least 0.5 s)."""


def _mel_filters(n_fft: int, sample_rate: int) -> np.ndarray:
    """(N_MELS, n_fft // 2 + 1) triangular filters, equally spaced in mel."""
    def mel(f: np.ndarray | float) -> np.ndarray:
        return 2595.0 * np.log10(1.0 + np.asarray(f) / 700.0)

    edges_hz = 700.0 * (10 ** (np.linspace(mel(60.0), mel(sample_rate / 2 * 0.95), N_MELS + 2) / 2595.0) - 1.0)
    bins = np.fft.rfftfreq(n_fft, 1.0 / sample_rate)
    filters = np.zeros((N_MELS, bins.size))
    for k in range(N_MELS):
        lo, mid, hi = edges_hz[k:k + 3]
        filters[k] = np.clip(np.minimum((bins - lo) / (mid - lo), (hi - bins) / (hi - mid)), 0.0, None)
    return filters


def mfcc(samples: np.ndarray, sample_rate: int) -> np.ndarray:
    """(T, N_CEPS) cepstra of mono ``samples`` (N,), one row per 10 ms, mean and variance
    normalised over the signal (so level and channel differences cancel)."""
    hop, win = int(round(HOP_S * sample_rate)), int(round(WINDOW_S * sample_rate))
    x = np.append(samples[:1], samples[1:] - 0.97 * samples[:-1]).astype(np.float64)
    x = np.concatenate([x, np.zeros(win)])
    n_frames = max(1, (x.size - win) // hop + 1)
    frames = np.lib.stride_tricks.sliding_window_view(x, win)[::hop][:n_frames] * np.hamming(win)
    n_fft = 1 << (win - 1).bit_length()
    power = np.abs(rfft(frames, n_fft)) ** 2
    logmel = np.log(power @ _mel_filters(n_fft, sample_rate).T + 1e-8)
    ceps = dct(logmel, type=2, norm="ortho", axis=1)[:, :N_CEPS]
    return (ceps - ceps.mean(0)) / (ceps.std(0) + 1e-8)


def banded_dtw(cost: np.ndarray, radius: int) -> np.ndarray:
    """Cheapest monotonic path through ``cost`` (N, M) from (0, 0) to (N-1, M-1) with steps
    (1, 0), (0, 1), (1, 1), staying within ``radius`` cells of the corner-to-corner diagonal.

    Returns the path as (P, 2) int indices. Each row's recurrence with its left neighbour is
    solved at once: D[j] = S[j] + min_{k<=j}(B[k] - S[k-1]), S the running sum of the row's
    costs and B[k] the best of the two cells above.
    """
    n, m = cost.shape
    if n * m > MAX_CELLS:
        raise AlignmentError(f"DTW: {n} x {m} frames is too long to warp (at most {MAX_CELLS} cells)")
    centre = np.arange(n) * (m - 1) / max(n - 1, 1)
    lo = np.clip(np.floor(centre - radius), 0, m - 1).astype(int)
    hi = np.clip(np.ceil(centre + radius), 0, m - 1).astype(int)
    acc = np.full((n, m), np.inf)
    acc[0, lo[0]:hi[0] + 1] = np.cumsum(cost[0, lo[0]:hi[0] + 1])
    if lo[0] != 0:
        raise AlignmentError("DTW: the band does not contain the first cell")
    for i in range(1, n):
        a, b = lo[i], hi[i] + 1
        prev = acc[i - 1]
        above = np.minimum(prev[a:b], np.concatenate([[prev[a - 1] if a > 0 else np.inf], prev[a:b - 1]]))
        running = np.cumsum(cost[i, a:b])
        before = np.concatenate([[0.0], running[:-1]])
        acc[i, a:b] = running + np.minimum.accumulate(above - before)
    if not np.isfinite(acc[-1, -1]):
        raise AlignmentError(f"DTW: no path within a band of {radius} frames")
    path = [(n - 1, m - 1)]
    i, j = n - 1, m - 1
    while i > 0 or j > 0:
        steps = [(i - 1, j - 1), (i - 1, j), (i, j - 1)]
        i, j = min((s for s in steps if s[0] >= 0 and s[1] >= 0), key=lambda s: acc[s])
        path.append((i, j))
    return np.array(path[::-1])


def _speech_span(n_samples: int, sample_rate: int, start_s: float, end_s: float) -> tuple[int, int]:
    a = max(0, int((start_s - MARGIN_S) * sample_rate))
    b = min(n_samples, int(np.ceil((end_s + MARGIN_S) * sample_rate)))
    return a, b


def _split_units(words: tuple[str, ...], units: list[tuple[str, float, float]]) -> list[tuple[str, float, float]]:
    """espeak word units (one may cover "on the") -> one (word, start, end) per prompt word;
    a merged unit is shared among its words by their letter counts."""
    out: list[tuple[str, float, float]] = []
    for text, start, end in units:
        tokens = normalise_words(text) or (text.lower(),)
        weights = np.cumsum([0] + [len(t) for t in tokens]) / max(sum(len(t) for t in tokens), 1)
        for k, token in enumerate(tokens):
            out.append((token, start + weights[k] * (end - start), start + weights[k + 1] * (end - start)))
    if [w for w, _, _ in out] != list(words):
        raise AlignmentError(f"DTW: espeak-ng's words {[w for w, _, _ in out]} do not match the prompt {list(words)}")
    return out


def align_dtw(samples: np.ndarray, sample_rate: int, text: str, words: tuple[str, ...],
              speech_s: tuple[float, float], config: DtwConfig = DtwConfig()) -> Alignment:
    """Word and phone intervals of prompt ``text`` (tokens ``words``) in mono ``samples`` (N,),
    whose speech (from voice activity) spans ``speech_s``; seconds from the first sample."""

    synth = synthesize(text, voice=config.voice, rate_wpm=config.rate_wpm, sample_rate=sample_rate)
    spoken = [p for p in synth.phones if not p.is_pause]
    if not spoken:
        raise AlignmentError(f"DTW: espeak-ng spoke no phonemes for {text[:60]!r}")
    ra, rb = _speech_span(synth.samples.size, sample_rate, spoken[0].start_s, spoken[-1].end_s)
    if speech_s[1] - speech_s[0] < 0.1:
        raise AlignmentError(f"DTW: only {max(speech_s[1] - speech_s[0], 0.0):.2f} s of speech to align "
                             f"{text[:60]!r} to")
    qa, qb = _speech_span(samples.size, sample_rate, *speech_s)
    ref, query = mfcc(synth.samples[ra:rb], sample_rate), mfcc(samples[qa:qb], sample_rate)
    cost = np.sqrt(((ref[:, None, :] - query[None, :, :]) ** 2).sum(-1))
    radius = int(max(0.5 / HOP_S, config.band_fraction * max(cost.shape), abs(cost.shape[0] - cost.shape[1]) + 5))
    path = banded_dtw(cost, radius)
    first_query = np.full(ref.shape[0], -1)
    for i, j in path[::-1]:
        first_query[i] = j
    ref_start_s, query_start_s = ra / sample_rate, qa / sample_rate

    def warp(t: float) -> float:
        i = int(np.clip(round((t - ref_start_s) / HOP_S), 0, ref.shape[0] - 1))
        return query_start_s + first_query[i] * HOP_S

    band_mean = float(np.mean([cost[i, max(0, j - radius):j + radius + 1].mean() for i, j in path[::8]]))
    path_cost = cost[path[:, 0], path[:, 1]]
    starts = np.array([p.start_s for p in spoken])
    # espeak's WORD event can precede the word's first phone (a lead-in before the first word).
    onsets = [starts[min(np.searchsorted(starts, w.start_s - 1e-9), starts.size - 1)] for w in synth.words]
    units = [(w.word, warp(max(w.start_s, min(o, w.end_s))), warp(w.end_s)) for w, o in zip(synth.words, onsets)]
    timed = _split_units(words, units)
    word_intervals = tuple(Interval(w, s, max(e, s + HOP_S)) for w, s, e in timed)
    phones = tuple(Interval(p.phone, warp(p.start_s), max(warp(p.end_s), warp(p.start_s) + HOP_S)) for p in spoken)
    pauses = tuple(Interval("", a.end_s, b.start_s) for a, b in zip(word_intervals, word_intervals[1:])
                   if b.start_s - a.end_s > HOP_S)
    return Alignment("dtw", word_intervals, phones, pauses, cost=float(path_cost.mean() / max(band_mean, 1e-9)))
