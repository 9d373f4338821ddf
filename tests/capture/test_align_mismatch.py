"""Mismatch detection: another sentence, a restart and a long hesitation are flagged."""

from __future__ import annotations

import re

import numpy as np
import pytest

from capture.align.alignment import Alignment, Interval
from capture.align.config import AlignConfig
from capture.align.mismatch import MismatchConfig, judge
from capture.align.take import align_text
from capture.align.vad import Segment
from capture.prompts import prompt_by_id
from gsdata.media.tts import synthesize

PROMPT = prompt_by_id("SA1")


def _say(*parts: str | float) -> np.ndarray:
    """Speech of the text parts with silences (float seconds) between them."""
    out = [np.zeros(8000, np.float32)]
    for part in parts:
        out.append(np.zeros(int(part * 16000), np.float32) if isinstance(part, float)
                   else synthesize(part, sample_rate=16000).samples)
    out.append(np.zeros(8000, np.float32))
    return np.concatenate(out)


@pytest.mark.parametrize("audio, reason", [
    (_say(prompt_by_id("SA2").text), ""),
    # With a low silence prior the aligner may fit the restart into the words, stretching one.
    (_say("She had your.", "She had your dark suit in greasy wash water all year."), "unaligned speech|stretched word"),
    (_say("She had your dark suit in greasy", 1.6, "wash water all year."), "long pause"),
], ids=["another-sentence", "restart", "hesitation"])
def test_mismatches_are_flagged(audio: np.ndarray, reason: str) -> None:
    result = align_text(audio, 16000, PROMPT.text, AlignConfig())
    assert result.verdict.flagged and result.verdict.score >= 1.0
    assert re.search(reason, result.verdict.reason), result.verdict.reason


def test_the_prompt_itself_is_not_flagged() -> None:
    result = align_text(_say(PROMPT.text), 16000, PROMPT.text, AlignConfig())
    assert not result.verdict.flagged and result.verdict.score < 1.0
    assert result.alignment.method == "pocketsphinx"


def test_score_is_the_worst_ratio_to_its_threshold() -> None:
    words = (Interval("a", 1.0, 1.5), Interval("b", 2.5, 3.0))
    verdict = judge(Alignment("dtw", words, (), cost=0.3), (Segment(1.0, 1.5), Segment(2.5, 3.0)),
                    MismatchConfig(max_pause_s=0.5, max_warp_cost=0.6))
    assert verdict.score == pytest.approx(2.0) and verdict.flagged and "long pause" in verdict.reason
    assert verdict.statistics["warp_cost"] == pytest.approx(0.3)
    failed = judge(None, (), MismatchConfig(), "no speech")
    assert failed.flagged and failed.to_json()["score"] is None
