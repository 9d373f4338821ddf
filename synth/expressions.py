"""The synthetic head's parameter space: what each shape and expression component means.

The head generator builds its bases in this order and the motion generator drives them by
these names, so the two agree without sharing code. Components are unit-scaled: weight 1.0 is
the full, natural extent of the movement (weights stay within about [-0.3, 1.2]).
"""

from __future__ import annotations

from enum import IntEnum

N_SHAPE = 20
"""Shape components: smooth, random identity deformations (per-subject seed)."""


class Expr(IntEnum):
    """Expression components of the synthetic head, in basis column order."""

    LIPS_OPEN = 0
    """Lips part beyond what the jaw rotation gives (vowels)."""
    LIPS_ROUND = 1
    """Lips pushed forward and rounded (oo, w, o)."""
    LIPS_SPREAD = 2
    """Mouth corners pulled sideways, lips thin (ee, i)."""
    LIPS_PRESS = 3
    """Lips pressed together, closing any gap (m, b, p)."""
    SMILE = 4
    """Corners up and back, cheeks raised; nasolabial folds deepen."""
    BROW_RAISE = 5
    """Both brows up; horizontal forehead lines appear."""
    BLINK_LEFT = 6
    """Left upper eyelid down to closed (the subject's left)."""
    BLINK_RIGHT = 7
    """Right upper eyelid down to closed."""
    LOWER_LIP_TUCK = 8
    """Lower lip up and in under the upper teeth (f, v)."""
    BROW_LOWER = 9
    """Brows down and together (frown)."""


N_EXPR = len(Expr)

JAW_OPEN_MAX_RAD = 0.35
"""Jaw pitch (rotation about the x axis of the jaw joint) at a fully open mouth."""
