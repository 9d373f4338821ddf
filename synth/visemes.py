"""Visemes of the synthetic speaker: which mouth shape each espeak-ng phoneme asks for.

A viseme is a class of phonemes that look alike on the face. Each has a target pose (jaw
opening as a fraction of ``JAW_OPEN_MAX_RAD`` and weights of the lip expression components)
and a dominance for coarticulation (Cohen & Massaro 1993): how strongly the segment pulls
the mouth towards its target during its own interval (``dominance``) and how fast that pull
fades outside it (``reach_s``, the time constant of the exponential decay). Lip consonants
(p b m, f v) are visible articulations the speaker must complete whatever the neighbours, so
they have a high dominance and a short reach; tongue consonants (t d n s k g h) barely
constrain the lips and take the neighbouring vowels' shape, so theirs is low.

Phone names are espeak-ng's ASCII mnemonics as ``gsdata.media.tts`` reports them: an
optional stress mark (``'`` primary, ``,`` secondary) and the phoneme, e.g. ``'aI``, ``D``,
``@L``, ``_:``. Diphthongs and r-coloured vowels map to two or three visemes that share the
phone's interval in order (``aI`` opens then spreads). Names starting with ``_`` are pauses
and map to rest. An unknown name maps to ``NEUTRAL`` and logs a warning once per name.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from enum import StrEnum
from functools import cache

import numpy as np

from synth.expressions import N_EXPR, Expr

logger = logging.getLogger(__name__)

STRESS_MARKS = "',"
"""espeak prefixes of a stressed phone: ``'`` primary, ``,`` secondary."""


class Viseme(StrEnum):
    """Mouth-shape classes of the synthetic speaker."""

    REST = "rest"
    """Mouth closed and relaxed: pauses and idle time."""
    NEUTRAL = "neutral"
    """Slightly open, no lip shaping: phonemes this table does not know."""
    BILABIAL = "bilabial"
    """p b m: lips pressed together, jaw nearly closed."""
    LABIODENTAL = "labiodental"
    """f v: lower lip tucked under the upper teeth."""
    DENTAL = "dental"
    """th (T D): tongue between the teeth, lips slightly parted."""
    ALVEOLAR = "alveolar"
    """t d n s z: teeth close, lips follow the vowels."""
    POSTALVEOLAR = "postalveolar"
    """sh zh ch j (S Z tS dZ): lips pushed forward and a little rounded."""
    VELAR = "velar"
    """k g ng: tongue back, lips follow the vowels."""
    GLOTTAL = "glottal"
    """h and the glottal stop: no oral articulation at all."""
    LATERAL = "lateral"
    """l and syllabic l."""
    RHOTIC = "rhotic"
    """r and r-coloured vowels: lips slightly rounded."""
    OPEN_VOWEL = "open_vowel"
    """ah, a (father, cat, US lot): jaw wide open."""
    MID_VOWEL = "mid_vowel"
    """e, schwa, uh (bed, about, cup): jaw half open."""
    OPEN_ROUNDED_VOWEL = "open_rounded_vowel"
    """aw, o (thought, often, start of go): jaw open, lips rounded."""
    ROUNDED_VOWEL = "rounded_vowel"
    """oo, w (food, foot, we): lips rounded and protruded, jaw nearly closed."""
    SPREAD_VOWEL = "spread_vowel"
    """ee, i, y (see, sit, yes): corners spread, jaw nearly closed."""


@dataclass(frozen=True)
class VisemeTarget:
    """The mouth pose a viseme aims at and how it coarticulates.

    ``jaw_open`` is a fraction of ``JAW_OPEN_MAX_RAD``; the lip weights are expression
    component weights (1.0 is the full natural extent).
    """

    jaw_open: float
    lips_open: float
    lips_round: float
    lips_spread: float
    lips_press: float
    lower_lip_tuck: float
    dominance: float
    """Pull towards this target during the segment's interval (relative to other segments)."""
    reach_s: float
    """Time constant of the dominance's exponential decay outside the interval."""

    def pose(self) -> np.ndarray:
        """float64 (1 + N_EXPR,): jaw fraction, then the expression weights of the lips."""
        pose = np.zeros(1 + N_EXPR)
        pose[0] = self.jaw_open
        pose[1 + Expr.LIPS_OPEN] = self.lips_open
        pose[1 + Expr.LIPS_ROUND] = self.lips_round
        pose[1 + Expr.LIPS_SPREAD] = self.lips_spread
        pose[1 + Expr.LIPS_PRESS] = self.lips_press
        pose[1 + Expr.LOWER_LIP_TUCK] = self.lower_lip_tuck
        return pose


def _target(
    jaw: float,
    open_: float = 0.0,
    round_: float = 0.0,
    spread: float = 0.0,
    press: float = 0.0,
    tuck: float = 0.0,
    *,
    dominance: float,
    reach_s: float,
) -> VisemeTarget:
    return VisemeTarget(jaw, open_, round_, spread, press, tuck, dominance, reach_s)


TARGETS: dict[Viseme, VisemeTarget] = {
    Viseme.REST: _target(0.0, dominance=2.0, reach_s=0.030),
    Viseme.NEUTRAL: _target(0.20, 0.20, dominance=0.5, reach_s=0.025),
    Viseme.BILABIAL: _target(0.02, press=1.0, dominance=10.0, reach_s=0.010),
    Viseme.LABIODENTAL: _target(0.08, 0.05, tuck=1.0, dominance=6.0, reach_s=0.010),
    Viseme.DENTAL: _target(0.15, 0.30, spread=0.10, dominance=2.0, reach_s=0.015),
    Viseme.ALVEOLAR: _target(0.12, 0.15, spread=0.10, dominance=0.6, reach_s=0.020),
    Viseme.POSTALVEOLAR: _target(0.10, 0.20, round_=0.60, dominance=3.0, reach_s=0.015),
    Viseme.VELAR: _target(0.18, 0.20, dominance=0.5, reach_s=0.020),
    Viseme.GLOTTAL: _target(0.25, 0.25, dominance=0.2, reach_s=0.020),
    Viseme.LATERAL: _target(0.18, 0.25, spread=0.05, dominance=0.6, reach_s=0.020),
    Viseme.RHOTIC: _target(0.12, 0.15, round_=0.45, dominance=1.5, reach_s=0.020),
    Viseme.OPEN_VOWEL: _target(0.80, 0.60, spread=0.10, dominance=1.0, reach_s=0.040),
    Viseme.MID_VOWEL: _target(0.40, 0.35, spread=0.10, dominance=0.8, reach_s=0.040),
    Viseme.OPEN_ROUNDED_VOWEL: _target(0.50, 0.35, round_=0.55, dominance=1.0, reach_s=0.040),
    Viseme.ROUNDED_VOWEL: _target(0.15, 0.10, round_=1.0, dominance=1.5, reach_s=0.035),
    Viseme.SPREAD_VOWEL: _target(0.15, 0.20, spread=0.80, dominance=1.0, reach_s=0.035),
}
"""Target and dominance of every viseme."""

_V = Viseme
PHONE_VISEMES: dict[str, tuple[Viseme, ...]] = {
    # Consonants.
    "p": (_V.BILABIAL,),
    "b": (_V.BILABIAL,),
    "m": (_V.BILABIAL,),
    "f": (_V.LABIODENTAL,),
    "v": (_V.LABIODENTAL,),
    "T": (_V.DENTAL,),
    "D": (_V.DENTAL,),
    "t": (_V.ALVEOLAR,),
    "t#": (_V.ALVEOLAR,),  # flapped t (water)
    "t2": (_V.ALVEOLAR,),  # unreleased t before a vowel (get you)
    "t[": (_V.ALVEOLAR,),  # dental t (en-029); the tongue, not the lips, differs
    "d": (_V.ALVEOLAR,),
    "n": (_V.ALVEOLAR,),
    "n-": (_V.ALVEOLAR,),  # syllabic n (garten)
    "s": (_V.ALVEOLAR,),
    "z": (_V.ALVEOLAR,),
    "S": (_V.POSTALVEOLAR,),
    "Z": (_V.POSTALVEOLAR,),
    "tS": (_V.POSTALVEOLAR,),
    "dZ": (_V.POSTALVEOLAR,),
    "k": (_V.VELAR,),
    "g": (_V.VELAR,),
    "N": (_V.VELAR,),
    "x": (_V.VELAR,),  # loch (en-gb-scotland)
    "h": (_V.GLOTTAL,),
    "?": (_V.GLOTTAL,),  # glottal stop (kinder-garten)
    "l": (_V.LATERAL,),
    "@L": (_V.LATERAL,),  # syllabic l (critical)
    "r": (_V.RHOTIC,),
    "r-": (_V.RHOTIC,),  # linking r (water all)
    "j": (_V.SPREAD_VOWEL,),
    ";": (_V.SPREAD_VOWEL,),  # y-glide between vowels (carry an, the ocean)
    "w": (_V.ROUNDED_VOWEL,),
    "w#": (_V.ROUNDED_VOWEL,),  # voiceless wh (en-gb-scotland)
    # Monophthongs.
    "i:": (_V.SPREAD_VOWEL,),
    "i": (_V.SPREAD_VOWEL,),
    "I": (_V.SPREAD_VOWEL,),
    "I#": (_V.SPREAD_VOWEL,),  # reduced i (before, review)
    "I2": (_V.SPREAD_VOWEL,),  # unstressed i (the before a vowel)
    "E": (_V.MID_VOWEL,),
    "e": (_V.MID_VOWEL,),
    "@": (_V.MID_VOWEL,),
    "@2": (_V.MID_VOWEL,),
    "@-": (_V.MID_VOWEL,),  # very short schwa (-tion)
    "@5": (_V.MID_VOWEL,),  # final schwa (en-gb-x-rp)
    "a#": (_V.MID_VOWEL,),  # reduced a (an, a)
    "V": (_V.MID_VOWEL,),
    "3": (_V.RHOTIC,),  # r-coloured schwa (shimmers)
    "3:": (_V.RHOTIC,),  # nurse (earn, working)
    "a": (_V.OPEN_VOWEL,),
    "aa": (_V.OPEN_VOWEL,),
    "A:": (_V.OPEN_VOWEL,),
    "0": (_V.OPEN_VOWEL,),  # lot; unrounded in US English (dark wash)
    "O:": (_V.OPEN_ROUNDED_VOWEL,),
    "O": (_V.OPEN_ROUNDED_VOWEL,),
    "O2": (_V.OPEN_ROUNDED_VOWEL,),  # often, on
    "u:": (_V.ROUNDED_VOWEL,),
    "U": (_V.ROUNDED_VOWEL,),
    # Diphthongs and r-coloured vowels: the visemes share the phone's interval in order.
    "eI": (_V.MID_VOWEL, _V.SPREAD_VOWEL),
    "aI": (_V.OPEN_VOWEL, _V.SPREAD_VOWEL),
    "aU": (_V.OPEN_VOWEL, _V.ROUNDED_VOWEL),
    "oU": (_V.OPEN_ROUNDED_VOWEL, _V.ROUNDED_VOWEL),
    "OI": (_V.OPEN_ROUNDED_VOWEL, _V.SPREAD_VOWEL),
    "i@": (_V.SPREAD_VOWEL, _V.MID_VOWEL),
    "I@": (_V.SPREAD_VOWEL, _V.MID_VOWEL),
    "e@": (_V.MID_VOWEL, _V.RHOTIC),
    "U@": (_V.ROUNDED_VOWEL, _V.RHOTIC),
    "A@": (_V.OPEN_VOWEL, _V.RHOTIC),
    "O@": (_V.OPEN_ROUNDED_VOWEL, _V.RHOTIC),
    "o@": (_V.OPEN_ROUNDED_VOWEL, _V.RHOTIC),
    "i@3": (_V.SPREAD_VOWEL, _V.MID_VOWEL, _V.RHOTIC),
    "aI@": (_V.OPEN_VOWEL, _V.SPREAD_VOWEL, _V.MID_VOWEL),
    "aI3": (_V.OPEN_VOWEL, _V.SPREAD_VOWEL, _V.RHOTIC),
    "aU@": (_V.OPEN_VOWEL, _V.ROUNDED_VOWEL, _V.MID_VOWEL),
    # en-gb-scotland's vowels.
    "aI2": (_V.MID_VOWEL, _V.SPREAD_VOWEL),
    "VR": (_V.MID_VOWEL, _V.RHOTIC),
    "IR": (_V.SPREAD_VOWEL, _V.RHOTIC),
}
"""Stress-free espeak-ng mnemonic -> the visemes spoken over its interval, in order."""


def strip_stress(phone: str) -> str:
    """``'aI`` -> ``aI``: the mnemonic without its stress mark."""
    return phone.lstrip(STRESS_MARKS)


def is_primary_stressed(phone: str) -> bool:
    """Whether espeak marks the phone as carrying the word's primary stress."""
    return phone.startswith("'")


def is_known(phone: str) -> bool:
    """Whether the table covers ``phone`` (pauses included)."""
    return phone.startswith("_") or strip_stress(phone) in PHONE_VISEMES


def visemes_of(phone: str) -> tuple[Viseme, ...]:
    """The visemes of an espeak phone, in order; unknown names give ``(NEUTRAL,)``."""
    if phone.startswith("_"):
        return (Viseme.REST,)
    found = PHONE_VISEMES.get(strip_stress(phone))
    if found is None:
        _warn_unknown(phone)
        return (Viseme.NEUTRAL,)
    return found


@cache
def _warn_unknown(phone: str) -> None:
    logger.warning("viseme table: unknown espeak phoneme %r, using the neutral viseme", phone)
