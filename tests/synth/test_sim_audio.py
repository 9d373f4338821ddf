from __future__ import annotations

import numpy as np
import pytest

from synth.audio import (
    EXPOSURE_LEVEL,
    TRIGGER_LEVEL,
    AudioFormatError,
    trigger_pulse_train,
    trigger_times,
)

SR = 48000


def _rising_edges(signal: np.ndarray) -> np.ndarray:
    """Sub-sample edge times (in samples): each rise starts in one partly covered sample."""
    lit = signal > 1e-6
    start = np.flatnonzero(lit[1:] & ~lit[:-1]) + 1
    # Box filtering: the sample holding the edge at j + f has the value (1 - f) * full level.
    return start + 1.0 - signal[start] / (TRIGGER_LEVEL + EXPOSURE_LEVEL)


def _threshold_crossings(signal: np.ndarray, threshold: float) -> np.ndarray:
    above = signal >= threshold
    return np.flatnonzero(above[1:] & ~above[:-1]) + 1


def test_edges_are_found_where_offset_and_drift_put_them():
    n_frames, fps = 300, 30.0
    signal = trigger_pulse_train(n_frames, fps, SR, offset_s=0.0123, drift_ppm=37.0)
    assert signal.dtype == np.float32
    expected = trigger_times(n_frames, fps, 0.0123, 37.0) * SR
    crossings = _threshold_crossings(signal, 0.5 * (TRIGGER_LEVEL + EXPOSURE_LEVEL))
    assert len(crossings) == n_frames
    assert np.abs(crossings - expected).max() <= 1.0
    edges = _rising_edges(signal)
    assert len(edges) == n_frames
    assert np.abs(edges - expected).max() < 1e-3
    first_sample = np.flatnonzero(signal > 0)[0]
    assert first_sample == int(np.floor(0.0123 * SR))
    # Without the drift the last edges would be off by more than a sample: the test has teeth.
    assert np.abs(edges - trigger_times(n_frames, fps, 0.0123, 0.0) * SR).max() > 10.0


def test_pulse_and_exposure_levels():
    signal = trigger_pulse_train(3, 30.0, SR, offset_s=0.0, drift_ppm=0.0, pulse_ms=1.0, exposure_ms=3.0)
    assert len(signal) == SR // 10
    assert np.allclose(signal[1:47], TRIGGER_LEVEL + EXPOSURE_LEVEL)
    assert np.allclose(signal[49:143], EXPOSURE_LEVEL)
    assert np.allclose(signal[145:1599], 0.0)
    assert signal[1600] == pytest.approx(TRIGGER_LEVEL + EXPOSURE_LEVEL)


def test_bad_parameters_raise():
    with pytest.raises(AudioFormatError, match="offset_s"):
        trigger_pulse_train(10, 30.0, offset_s=-0.1)
    with pytest.raises(AudioFormatError, match="exposure_ms"):
        trigger_pulse_train(10, 30.0, exposure_ms=40.0)
