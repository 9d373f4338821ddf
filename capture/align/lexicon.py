"""Pronunciations in pocketsphinx's phone set: the CMU dictionary it ships, and for words it
lacks, espeak-ng's phonemes mapped to ARPAbet."""

from __future__ import annotations

import os
import re
from functools import cache
from pathlib import Path

from gsdata.media.tts import synthesize

ARPABET = frozenset("AA AE AH AO AW AY B CH D DH EH ER EY F G HH IH IY JH K L M N NG OW OY P R S SH "
                    "T TH UH UW V W Y Z ZH".split())

# espeak-ng English phoneme mnemonics (stress marks and length/variant suffixes removed)
# -> ARPAbet. Diphthongs with a schwa or r-colouring become two phones.
_ESPEAK_TO_ARPABET: dict[str, tuple[str, ...]] = {
    "a": ("AE",), "aa": ("AE",), "a#": ("AH",), "A": ("AA",), "A:": ("AA",), "A@": ("AA", "R"),
    "aI": ("AY",), "aI@": ("AY", "ER"), "aI3": ("AY", "ER"), "aU": ("AW",), "aU@": ("AW", "ER"),
    "@": ("AH",), "@-": ("AH",), "@2": ("AH",), "@5": ("AH",), "3": ("ER",), "3:": ("ER",),
    "@L": ("AH", "L"), "@r": ("ER",), "e": ("EH",), "E": ("EH",), "e@": ("EH", "R"), "eI": ("EY",),
    "i": ("IY",), "i:": ("IY",), "I": ("IH",), "I#": ("IH",), "I2": ("IH",), "i@": ("IY", "R"),
    "i@3": ("IY", "R"), "0": ("AA",), "O": ("AO",), "O:": ("AO",), "O@": ("AO", "R"),
    "o@": ("AO", "R"), "OI": ("OY",), "oU": ("OW",), "oU#": ("OW",), "o": ("OW",), "u": ("UW",),
    "u:": ("UW",), "U": ("UH",), "U@": ("UH", "R"), "V": ("AH",), "IR": ("IH", "R"), "VR": ("ER",),
    "b": ("B",), "d": ("D",), "D": ("DH",), "f": ("F",), "g": ("G",), "h": ("HH",), "j": ("Y",),
    "k": ("K",), "l": ("L",), "m": ("M",), "n": ("N",), "N": ("NG",), "p": ("P",), "r": ("R",),
    "s": ("S",), "S": ("SH",), "t": ("T",), "T": ("TH",), "v": ("V",), "w": ("W",), "z": ("Z",),
    "Z": ("ZH",), "tS": ("CH",), "dZ": ("JH",), "x": ("K",), "?": (), "t#": ("T",), "d#": ("D",),
    "z#": ("Z",), "n-": ("N",), "l/": ("L",), "r-": ("R",), "m-": ("M",), "w#": ("W",),
}
_STRESS = re.compile(r"^[',%=]+")


class PronunciationError(ValueError):
    """A word has no pronunciation (not in the dictionary and espeak-ng gave none)."""


def model_dir() -> Path:
    """pocketsphinx's shipped en-us model folder (acoustic model and dictionaries)."""
    import pocketsphinx

    return Path(pocketsphinx.get_model_path()) / "en-us"


@cache
def cmu_pronunciations() -> dict[str, tuple[str, ...]]:
    """The shipped CMU dictionary: word -> its first pronunciation (alternates like
    ``read(2)`` folded into ``read``)."""
    found: dict[str, tuple[str, ...]] = {}
    with open(os.fspath(model_dir() / "cmudict-en-us.dict"), encoding="utf-8") as handle:
        for line in handle:
            head, *phones = line.split()
            found.setdefault(head.split("(", 1)[0], tuple(phones))
    return found


@cache
def cmu_words() -> frozenset[str]:
    """Words of the shipped CMU dictionary."""
    return frozenset(cmu_pronunciations())


def pronunciation(word: str) -> tuple[str, ...]:
    """ARPAbet phones of ``word``: the CMU dictionary's first, else espeak-ng's, else none."""
    phones = cmu_pronunciations().get(word)
    if phones is None:
        try:
            phones = espeak_pronunciation(word)
        except PronunciationError:
            phones = ()
    return phones


def phone_count(word: str) -> int:
    """Phones of ``word`` (see ``pronunciation``), at least 1."""
    return max(len(pronunciation(word)), 1)


def espeak_to_arpabet(phones: list[str]) -> tuple[str, ...]:
    """espeak-ng phoneme mnemonics (pauses excluded) -> ARPAbet phones.

    An unknown mnemonic falls back to its longest known prefix ("@3" -> "@"), so a new
    espeak-ng release degrades a pronunciation instead of failing it.
    """
    out: list[str] = []
    for raw in phones:
        name = _STRESS.sub("", raw)
        while name and name not in _ESPEAK_TO_ARPABET:
            name = name[:-1]
        out.extend(_ESPEAK_TO_ARPABET.get(name, ()))
    return tuple(out)


@cache
def espeak_pronunciation(word: str, voice: str = "en-us") -> tuple[str, ...]:
    """ARPAbet phones of ``word`` as espeak-ng speaks it."""

    utterance = synthesize(word, voice=voice)
    phones = espeak_to_arpabet([p.phone for p in utterance.phones if not p.is_pause])
    if not phones:
        raise PronunciationError(f"no pronunciation for {word!r}: espeak-ng ({voice}) produced no phonemes")
    return phones


def out_of_dictionary(words: tuple[str, ...]) -> dict[str, tuple[str, ...]]:
    """Pronunciations from espeak-ng for the words the CMU dictionary lacks."""
    known = cmu_words()
    return {w: espeak_pronunciation(w) for w in dict.fromkeys(words) if w not in known}
