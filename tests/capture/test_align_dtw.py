"""The model-free aligner: MFCCs, banded DTW, espeak-ng synthesis of the prompt."""

from __future__ import annotations

import numpy as np
import pytest

from capture.align.alignment import AlignmentError
from capture.align.dtw import align_dtw, banded_dtw, mfcc
from capture.prompts import prompt_by_id
from gsdata.media.tts import synthesize


def test_banded_dtw_follows_the_cheap_cells() -> None:
    n, m = 40, 60
    cost = np.ones((n, m))
    truth = np.round(np.linspace(0, m - 1, n)).astype(int)
    cost[np.arange(n), truth] = 0.0
    path = banded_dtw(cost, radius=10)
    assert tuple(path[0]) == (0, 0) and tuple(path[-1]) == (n - 1, m - 1)
    assert np.all(np.diff(path, axis=0) >= 0) and np.all(np.abs(np.diff(path, axis=0)).sum(1) >= 1)
    on_truth = {(i, j) for i, j in path}
    assert all((i, truth[i]) in on_truth for i in range(n))


def test_banded_dtw_matches_full_dtw_cost() -> None:
    rng = np.random.default_rng(0)
    cost = rng.random((25, 30))
    full = np.full((26, 31), np.inf)
    full[0, 0] = 0
    for i in range(1, 26):
        for j in range(1, 31):
            full[i, j] = cost[i - 1, j - 1] + min(full[i - 1, j - 1], full[i - 1, j], full[i, j - 1])
    path = banded_dtw(cost, radius=100)
    assert cost[path[:, 0], path[:, 1]].sum() == pytest.approx(full[-1, -1])


def test_mfcc_shape_and_normalisation() -> None:
    x = np.random.default_rng(0).normal(size=16000).astype(np.float32)
    c = mfcc(x, 16000)
    assert c.shape == (101, 13) and np.allclose(c.mean(0), 0, atol=1e-6)


def test_dtw_aligns_another_voice_and_rejects_another_sentence() -> None:
    prompt = prompt_by_id("SI263")
    u = synthesize(prompt.text, voice="en-gb", sample_rate=16000)
    audio = np.concatenate([np.zeros(8000, np.float32), u.samples])
    speech = (0.5 + u.phones[1].start_s, 0.5 + u.duration_s)
    a = align_dtw(audio, 16000, prompt.text, prompt.words, speech)
    errors = np.abs([w.start_s - (t.start_s + 0.5) for w, t in zip(a.words, u.words)
                     if len(t.word.split()) == 1 and w.label == t.word.lower().strip(".,")])
    assert errors.size >= 8 and np.median(errors) < 0.03
    other = synthesize(prompt_by_id("SA1").text, sample_rate=16000).samples
    wrong = align_dtw(np.concatenate([np.zeros(8000, np.float32), other]), 16000, prompt.text, prompt.words,
                      (0.5, 0.5 + other.size / 16000))
    assert wrong.cost > 0.6 > a.cost


def test_dtw_refuses_too_little_speech() -> None:
    prompt = prompt_by_id("SA1")
    with pytest.raises(AlignmentError, match="speech"):
        align_dtw(np.zeros(16000, np.float32), 16000, prompt.text, prompt.words, (0.5, 0.5))
