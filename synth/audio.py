"""The rig's audio side: the camera trigger pulse train on a spare channel.

Trigger channel. The camera clock fires frame k at t_video = k / fps. The audio recorder has its own
clock, so the same instant lands at t_audio = offset_s + t_video * (1 + drift_ppm * 1e-6). Each
trigger line pulse is the sum of two levels, both timed by the camera clock:
- TRIGGER_LEVEL for pulse_ms from the trigger (the rising edge marks the frame trigger);
- EXPOSURE_LEVEL for exposure_ms from the trigger (the cameras' exposure-active output, wired onto
  the same line), so the exposure window is visible as a lower step after the pulse.
Samples are box-filtered: sample n holds the mean level over [n, n+1) / sample_rate, so an edge at
a fractional sample position shows as one intermediate sample and its time can be recovered below
one sample. The line is DC-coupled (no high-pass).

The take's WAV file itself is written with gsdata.media.wav.
"""

from __future__ import annotations

import math

import numpy as np

TRIGGER_LEVEL = 0.5
EXPOSURE_LEVEL = 0.25


class AudioFormatError(ValueError):
    """Bad pulse-train parameters."""


def trigger_times(n_frames: int, fps: float, offset_s: float = 0.0, drift_ppm: float = 0.0) -> np.ndarray:
    """Audio-clock time (s) of each frame trigger: (n_frames,) float64."""
    return offset_s + np.arange(n_frames, dtype=np.float64) / fps * (1.0 + drift_ppm * 1e-6)


def trigger_pulse_train(n_frames: int, fps: float, sample_rate: int = 48000, offset_s: float = 0.0,
                        drift_ppm: float = 0.0, pulse_ms: float = 1.0, exposure_ms: float = 3.0) -> np.ndarray:
    """The trigger channel as the audio recorder samples it: (N,) float32.

    N covers the offset plus n_frames whole frame periods (audio clock), rounded up.
    """
    if n_frames < 1 or fps <= 0 or sample_rate <= 0:
        raise AudioFormatError(f"trigger_pulse_train: need n_frames >= 1, fps > 0, sample_rate > 0, "
                               f"got {n_frames}, {fps}, {sample_rate}")
    if offset_s < 0:
        raise AudioFormatError(f"trigger_pulse_train: offset_s must be >= 0 (audio starts first), got {offset_s}")
    if not 0 < pulse_ms <= exposure_ms < 1000.0 / fps:
        raise AudioFormatError(f"trigger_pulse_train: need 0 < pulse_ms <= exposure_ms < frame period, "
                               f"got {pulse_ms}, {exposure_ms} at {fps} fps")
    scale = 1.0 + drift_ppm * 1e-6
    n_samples = math.ceil((offset_s + n_frames / fps * scale) * sample_rate)
    starts = trigger_times(n_frames, fps, offset_s, drift_ppm) * sample_rate
    steps = np.zeros(n_samples + 2, dtype=np.float64)
    for duration_ms, level in ((pulse_ms, TRIGGER_LEVEL), (exposure_ms, EXPOSURE_LEVEL)):
        ends = starts + duration_ms * 1e-3 * scale * sample_rate
        _add_steps(steps, starts, level)
        _add_steps(steps, ends, -level)
    return np.cumsum(steps)[:n_samples].astype(np.float32)


def _add_steps(steps: np.ndarray, positions: np.ndarray, level: float) -> None:
    """Add box-filtered steps of ``level`` at fractional sample ``positions`` to a difference array."""
    index = np.floor(positions).astype(np.int64)
    fraction = positions - index
    np.add.at(steps, index, level * (1.0 - fraction))
    np.add.at(steps, index + 1, level * fraction)
