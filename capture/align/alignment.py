"""What an aligner produces: timed word and phone intervals of one prompt in one recording."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

Method = Literal["pocketsphinx", "dtw"]


class AlignmentError(ValueError):
    """A prompt could not be aligned to the audio (the message says which and why)."""


@dataclass(frozen=True)
class Interval:
    """A labelled span of the audio in seconds from its first sample; ``score`` is the
    aligner's own (pocketsphinx acoustic score per frame; DTW mean frame distance)."""

    label: str
    start_s: float
    end_s: float
    score: float | None = None

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    def to_json(self) -> dict:
        return {"label": self.label, "start_s": round(max(self.start_s, 0.0), 4),
                "end_s": round(max(self.end_s, 0.0), 4),
                "score": None if self.score is None else round(float(self.score), 4)}


@dataclass(frozen=True)
class Alignment:
    """Words of the prompt in order (one per prompt word) and their phones (ARPAbet for
    pocketsphinx, espeak-ng mnemonics for DTW); ``pauses`` are the silences the aligner
    placed between words."""

    method: Method
    words: tuple[Interval, ...]
    phones: tuple[Interval, ...]
    pauses: tuple[Interval, ...] = ()
    cost: float | None = None
    """DTW only: mean frame distance on the path over the mean distance in the band
    (low for the right sentence, near 1 for an unrelated one)."""
    deficit: float | None = None
    """pocketsphinx only: the worst window's acoustic deficit of the prompt's path against a
    free phone loop, over the take's median frame score (``capture.align.goodness``)."""

    @property
    def onset_s(self) -> float:
        return self.words[0].start_s

    @property
    def offset_s(self) -> float:
        return self.words[-1].end_s

    def shifted(self, by_s: float) -> Alignment:
        """The same alignment with every time moved by ``by_s`` seconds."""
        def move(items: tuple[Interval, ...]) -> tuple[Interval, ...]:
            return tuple(Interval(i.label, i.start_s + by_s, i.end_s + by_s, i.score) for i in items)
        return replace(self, words=move(self.words), phones=move(self.phones), pauses=move(self.pauses))
