"""Goodness of pronunciation: local acoustic deficits of the prompt's path flag dropped and
inserted words that no duration or voice-activity test sees (issue 23)."""

from __future__ import annotations

import numpy as np
import pytest

from capture.align.config import AlignConfig
from capture.align.goodness import worst_deficit
from capture.align.take import align_text
from capture.prompts import prompt_by_id
from synth.speech_takes import Condition, make_take

NOISY = dict(lead_s=0.3, tail_s=0.3, noise="white", snr_db=20.0)


def test_worst_deficit_is_local_and_relative_to_the_take() -> None:
    forced = np.full(300, -50.0)
    loop = forced + 5.0
    loop[100:130] += 80.0  # one 0.3 s stretch the prompt explains far worse than free phones
    assert worst_deficit(forced, loop, (0, 299), 30) == pytest.approx(85.0 / 50.0)
    # the take-level mean is diluted below any threshold the local window clears
    assert float(np.mean(loop - forced)) / 50.0 < 0.3
    # the same take with a voice the model fits ten times worse: the same statistic
    assert worst_deficit(10 * forced, 10 * loop, (0, 299), 30) == pytest.approx(85.0 / 50.0)
    # frames outside the words' span do not count
    assert worst_deficit(forced, loop, (140, 299), 30) == pytest.approx(5.0 / 50.0)


@pytest.mark.parametrize(("pid", "voice", "rate", "kind"), [
    ("SX79", "en+m7", 180, "dropped"),
    ("SX190", "en", 180, "dropped"),
])
def test_words_the_other_tests_miss_are_flagged_by_their_deficit(pid: str, voice: str, rate: int, kind: str) -> None:
    text = prompt_by_id(pid).text
    bad = align_text(*_audio(make_take(text, Condition(voice, rate, **NOISY), kind)), text, AlignConfig())
    # flagged by the deficit alone: the duration and voice-activity tests pass this take
    assert bad.verdict.reason.startswith("pronunciation deficit") and ";" not in bad.verdict.reason, \
        bad.verdict.reason
    good = align_text(*_audio(make_take(text, Condition(voice, rate, **NOISY))), text, AlignConfig())
    assert not good.verdict.flagged, good.verdict.reason
    assert good.verdict.statistics["deficit"] < 0.8 < bad.verdict.statistics["deficit"]


def _audio(take) -> tuple[np.ndarray, int]:
    return take.samples, take.sample_rate
