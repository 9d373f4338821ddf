"""A sequence's alignment.json (schema ``alignment``) as typed words, for readers outside the align stage."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from gsdata import schema


@dataclass(frozen=True)
class Word:
    label: str
    start_s: float
    """Seconds from the first sample of the sequence's speech audio."""
    end_s: float


def read_intervals(path: Path, key: str = "words") -> list[Word]:
    """The aligned ``key`` intervals ("words" or "phones") of alignment.json, in seconds of the sequence's
    speech audio."""
    doc = schema.read(Path(path), "alignment")
    return [Word(w["label"], float(w["start_s"]), float(w["end_s"])) for w in doc.get(key, [])]


def read_words(path: Path) -> list[Word]:
    """The aligned words of alignment.json, in seconds of the sequence's speech audio."""
    return read_intervals(path, "words")
