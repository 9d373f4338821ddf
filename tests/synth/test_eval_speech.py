"""The speech evaluator's measures on hand-made motion whose answers are known."""

from __future__ import annotations

import numpy as np

from synth.eval.speech import best_lag, fdd, lip_axis, lip_opening, lve
from synth.eval.speech_ridge import RidgeBaseline, frame_windows, mfcc


def test_lve_takes_the_worst_lip_vertex_of_each_frame():
    gt = np.zeros((2, 4, 3))
    pred = gt.copy()
    pred[0, 1, 0] = 0.003  # 3 mm on one lip vertex in frame 0
    pred[1, 3, 0] = 0.010  # 10 mm on a vertex that is not a lip
    l2, sq = lve(pred, gt, np.array([0, 1, 2]))
    assert np.isclose(l2, 1.5) and np.isclose(sq, 4.5)


def test_fdd_is_truth_minus_prediction_of_upper_face_motion():
    template = np.zeros((3, 3))
    t = np.linspace(0, 1, 50)
    gt = np.zeros((50, 3, 3))
    gt[:, 0, 1] = 0.002 * np.sin(6 * t)
    still = np.zeros_like(gt)
    assert fdd(still, gt, template, np.array([0])) > 0
    assert np.isclose(fdd(gt, gt, template, np.array([0])), 0.0)


def test_lip_opening_and_the_lag_that_aligns_it():
    template = np.array([[-0.01, 0.005, 0], [0.0, 0.006, 0], [0.01, 0.005, 0],
                         [-0.01, -0.005, 0], [0.0, -0.006, 0], [0.01, -0.005, 0]])
    upper, lower = lip_axis(template, np.arange(6))
    assert list(upper) == [1] and list(lower) == [4]
    assert np.isclose(lip_opening(template[None], upper, lower)[0], 12.0)
    signal = np.sin(np.linspace(0, 12, 120)) + 0.3 * np.sin(np.linspace(0, 31, 120))
    assert best_lag(np.roll(signal, 3), signal) == 3
    assert best_lag(signal, signal) == 0


def test_ridge_on_mfcc_windows_fits_loudness_driven_motion():
    rate, fps = 16_000, 30.0
    rng = np.random.default_rng(0)
    feats, offs = [], []
    for i in range(4):
        env = np.clip(np.sin(np.linspace(0, 8, 60) + i), 0, None)
        t = np.arange(2 * rate) / rate
        wave = np.interp(t * fps, np.arange(60), env) * rng.normal(size=len(t))
        feats.append(frame_windows(wave, rate, 60, fps, 2))
        offs.append(env[:, None, None] * np.ones((60, 2, 3)) * 1e-3)
    assert mfcc(np.zeros(rate), rate).shape == (101, 13)
    ridge = RidgeBaseline.fit(feats[:3], offs[:3], 2, 1.0)
    pred = ridge.predict(feats[3])
    assert np.corrcoef(pred[:, 0, 0], offs[3][:, 0, 0])[0, 1] > 0.8
