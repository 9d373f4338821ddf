"""A continuous recording of several prompts read in order, split into one piece per sentence.

Voice activity gives speech segments; segments closer than ``min_gap_s`` join into chunks (a
comma pause stays inside a sentence, the breath between sentences does not). A dynamic
programme then deals runs of up to three consecutive chunks to the prompts, in order: each run
costs the relative DTW warp cost of its audio against espeak-ng speaking the prompt, times
its duration (so one prompt cannot swallow several sentences at a mediocre cost), a prompt
may be read again (a repeat, the pieces get occurrence 0, 1, ...) or left out (a skip, at a
penalty), and a run that fits no prompt becomes an unmatched piece at a fixed cost. A piece's
boundaries are its alignment's first word onset and last word offset.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

from capture.align.alignment import Alignment, AlignmentError
from capture.align.dtw import DtwConfig, align_dtw
from capture.align.vad import Segment, speech_segments
from capture.prompts import Prompt

MAX_RUN = 3


@dataclass(frozen=True)
class SplitterConfig:
    min_gap_s: float = 0.6
    """Silence that separates two sentences."""
    unmatched_cost: float = 0.9
    """Cost per second of a run left without a prompt: above an unrelated sentence's warp
    cost (0.7-0.85 on espeak-ng voices), so a run is left unmatched only when no prompt fits."""
    skip_penalty: float = 0.05
    """Added per prompt skipped over."""
    max_skip: int = 2
    """Most prompts one step may skip."""


@dataclass(frozen=True)
class Piece:
    """One sentence of the recording; ``prompt_id`` None for speech that fits no prompt."""

    prompt_id: str | None
    occurrence: int
    start_s: float
    end_s: float
    cost: float
    """Relative DTW warp cost against its prompt (the unmatched cost when it has none)."""


def chunks_of(segments: tuple[Segment, ...], min_gap_s: float) -> list[Segment]:
    """Speech segments joined where the silence between them is shorter than ``min_gap_s``."""
    out: list[Segment] = []
    for s in segments:
        if out and s.start_s - out[-1].end_s < min_gap_s:
            out[-1] = Segment(out[-1].start_s, s.end_s)
        else:
            out.append(s)
    return out


def split_recording(samples: np.ndarray, sample_rate: int, prompts: list[Prompt],
                    config: SplitterConfig = SplitterConfig(), dtw: DtwConfig = DtwConfig()) -> list[Piece]:
    """Pieces of mono ``samples`` (N,) at 16 kHz, in order, matched to ``prompts`` (read in
    this order, possibly with repeats and skips)."""
    chunks = chunks_of(speech_segments(samples, sample_rate), config.min_gap_s)
    if not chunks:
        return []

    @cache
    def fit(i: int, k: int, j: int) -> tuple[float, Alignment | None]:
        """Relative warp cost of chunks[i:k] against prompt j, and the alignment."""
        prompt = prompts[j]
        try:
            a = align_dtw(samples, sample_rate, prompt.text, prompt.words, (chunks[i].start_s, chunks[k - 1].end_s),
                          dtw)
        except AlignmentError:
            return float("inf"), None
        return float(a.cost), a

    n, m = len(chunks), len(prompts)
    # best[i][j + 1]: cheapest cover of chunks[:i] whose last matched prompt is j (-1: none yet)
    best = np.full((n + 1, m + 1), np.inf)
    back: dict[tuple[int, int], tuple[int, int, int | None]] = {}
    best[0, 0] = 0.0
    for i in range(n):
        for last in range(-1, m):
            here = best[i, last + 1]
            if not np.isfinite(here):
                continue
            for k in range(i + 1, min(n, i + MAX_RUN) + 1):
                seconds = chunks[k - 1].end_s - chunks[i].start_s
                if k == i + 1 and here + config.unmatched_cost * seconds < best[k, last + 1]:
                    best[k, last + 1] = here + config.unmatched_cost * seconds
                    back[(k, last + 1)] = (i, last + 1, None)
                for j in range(max(last, 0), min(m, last + 2 + config.max_skip)):
                    cost = fit(i, k, j)[0] * seconds
                    total = here + cost + config.skip_penalty * max(0, j - last - 1)
                    if total < best[k, j + 1]:
                        best[k, j + 1] = total
                        back[(k, j + 1)] = (i, last + 1, j)
    state = (n, int(np.argmin(best[n])))
    runs: list[tuple[int, int, int | None]] = []
    while state[0] > 0:
        i, prev, j = back[state]
        runs.append((i, state[0], j))
        state = (i, prev)
    pieces: list[Piece] = []
    seen: dict[str, int] = {}
    for i, k, j in reversed(runs):
        if j is None:
            pieces.append(Piece(None, 0, chunks[i].start_s, chunks[k - 1].end_s, config.unmatched_cost))
            continue
        cost, alignment = fit(i, k, j)
        pid = prompts[j].id
        pieces.append(Piece(pid, seen.get(pid, 0), alignment.onset_s, alignment.offset_s, cost))
        seen[pid] = seen.get(pid, 0) + 1
    return pieces
