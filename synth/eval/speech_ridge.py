"""The baseline anyone could build: ridge regression from MFCC windows to vertex offsets."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_MFCC = 13
N_MELS = 40
WINDOW_S = 0.025
HOP_S = 0.010


def mfcc(samples: np.ndarray, rate: int) -> np.ndarray:
    """(N, 13) MFCCs at 100 Hz: 25 ms Hann windows, 40 mel bands, log energies, DCT-II."""
    from scipy.fft import dct

    win, hop = int(WINDOW_S * rate), int(HOP_S * rate)
    padded = np.pad(samples.astype(np.float64), (win // 2, win))
    n = len(samples) // hop + 1  # frame k is centred on sample k * hop
    frames = np.lib.stride_tricks.sliding_window_view(padded, win)[::hop][:n] * np.hanning(win)
    n_fft = 1 << (win - 1).bit_length()
    power = np.abs(np.fft.rfft(frames, n_fft)) ** 2
    mel = lambda f: 2595 * np.log10(1 + f / 700)  # noqa: E731
    edges = 700 * (10 ** (np.linspace(mel(0), mel(rate / 2), N_MELS + 2) / 2595) - 1)
    bins = np.fft.rfftfreq(n_fft, 1 / rate)
    lo, mid, hi = edges[:-2, None], edges[1:-1, None], edges[2:, None]
    bank = np.clip(np.minimum((bins - lo) / (mid - lo), (hi - bins) / (hi - mid)), 0, None)
    return dct(np.log(power @ bank.T + 1e-10), type=2, norm="ortho", axis=1)[:, :N_MFCC]


def frame_windows(samples: np.ndarray, rate: int, n_frames: int, fps: float, context: int) -> np.ndarray:
    """(T, (2 * context + 1) * 13 + 1): per video frame the MFCCs of the frames around it, and a bias."""
    m = mfcc(samples, rate)
    t = np.arange(n_frames) / fps
    per_frame = np.stack([np.interp(t / HOP_S, np.arange(len(m)), m[:, k]) for k in range(N_MFCC)], 1)
    padded = np.pad(per_frame, ((context, context), (0, 0)), mode="edge")
    rows = np.concatenate([padded[i:i + n_frames] for i in range(2 * context + 1)], 1)
    return np.concatenate([rows, np.ones((n_frames, 1))], 1)


@dataclass(frozen=True)
class RidgeBaseline:
    weights: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    context: int

    @staticmethod
    def fit(features: list[np.ndarray], offsets: list[np.ndarray], context: int, alpha: float) -> RidgeBaseline:
        x = np.concatenate(features)
        mean, std = x.mean(0), x.std(0) + 1e-8
        mean[-1], std[-1] = 0.0, 1.0
        x = (x - mean) / std
        y = np.concatenate([o.reshape(len(o), -1) for o in offsets])
        w = np.linalg.solve(x.T @ x + alpha * np.eye(x.shape[1]), x.T @ y)
        return RidgeBaseline(w, mean, std, context)

    def predict(self, features: np.ndarray) -> np.ndarray:
        return (((features - self.mean) / self.std) @ self.weights).reshape(len(features), -1, 3)
