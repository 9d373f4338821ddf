"""Plots of what no stage draws itself: the sync waveform, the words over the speech, per-frame
tracking QA. Matplotlib with the Agg backend (no display); every plot is a PNG file."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gsdata.media.wav import read_audio
from gsdata.records.alignment import Word
from gsdata.records.sequence import SequenceMeta

WORDS_DPI = 100


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def read_wav(path: Path) -> tuple[int, np.ndarray]:
    """(rate, (N, C) float32 samples) of a PCM or float WAV file (gsdata.media.wav.read_audio)."""
    audio = read_audio(path)
    return audio.sample_rate, audio.channels.T


def wav_seconds(path: Path) -> float:
    """Duration of a WAV file from its header."""
    import wave

    try:
        with wave.open(str(path)) as w:
            return w.getnframes() / w.getframerate()
    except wave.Error:  # float WAV (format 3), which the wave module refuses
        rate, data = read_wav(path)
        return len(data) / rate


def _envelope(x: np.ndarray, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Min and max of `x` over `bins` equal chunks: a waveform drawn at screen resolution."""
    n = len(x) // bins * bins
    chunks = x[:n].reshape(bins, -1) if n else np.zeros((bins, 1), np.float32)
    return chunks.min(axis=1), chunks.max(axis=1)


def sync_plot(out: Path, meta: SequenceMeta, wav: Path) -> None:
    """Speech and trigger channels over time, the fitted video start (offset) and each dropped or
    corrupt frame at its time on the audio clock."""
    plt = _pyplot()
    rate, audio = read_wav(wav)
    t = np.arange(len(audio)) / rate
    fig, (a_speech, a_sync) = plt.subplots(2, 1, figsize=(10, 3.6), sharex=True)
    lo, hi = _envelope(audio[:, int(meta.audio["speech_channel"])], 2000)
    edges = np.linspace(0, t[-1] if len(t) else 0, len(lo))
    a_speech.fill_between(edges, lo, hi, color="#3465a4", lw=0)
    a_speech.set_ylabel("speech")
    a_sync.plot(t, audio[:, int(meta.audio["sync_channel"])], color="#555", lw=0.5)
    a_sync.set_ylabel("trigger")
    a_sync.set_xlabel("audio time (s)")
    if meta.sync is not None:
        offset, drift = meta.sync.offset_s, 1.0 + meta.sync.drift_ppm * 1e-6
        frame_t = lambda f: offset + f / meta.fps * drift  # noqa: E731
        for ax in (a_speech, a_sync):
            ax.axvline(offset, color="#4e9a06", lw=1.5, label=f"video frame 0 at {offset:.3f} s")
            ax.axvline(frame_t(meta.n_frames - 1), color="#4e9a06", lw=1, ls="--")
        for kind, colour in (("dropped", "#cc0000"), ("corrupt", "#f57900")):
            frames = sorted({i.frame for _, i in meta.frame_issues if i.kind == kind})
            for k, f in enumerate(frames):
                a_sync.axvline(frame_t(f), color=colour, lw=1.2, label=f"{kind} frames" if k == 0 else None)
        title = f"offset {offset:.4f} s, drift {meta.sync.drift_ppm:.1f} ppm"
    else:
        title = "no sync fit in meta.json"
    a_speech.set_title(title, fontsize=9)
    a_sync.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)


def words_plot(out: Path, wav: Path, words: list[Word]) -> float:
    """The speech waveform edge to edge (x pixel = time / duration, for the page's word overlay),
    words shaded; returns the duration in seconds."""
    plt = _pyplot()
    rate, audio = read_wav(wav)
    duration = len(audio) / rate
    fig = plt.figure(figsize=(10, 1.6))
    ax = fig.add_axes((0, 0, 1, 1))
    lo, hi = _envelope(audio[:, 0], 1000)
    ax.fill_between(np.linspace(0, duration, len(lo)), lo, hi, color="#3465a4", lw=0)
    for k, w in enumerate(words):
        ax.axvspan(w.start_s, w.end_s, color="#fce94f" if k % 2 == 0 else "#e9b96e", alpha=0.35, lw=0)
    ax.set_xlim(0, duration)
    ax.set_axis_off()
    fig.savefig(out, dpi=WORDS_DPI)
    plt.close(fig)
    return duration


def qa_plot(out: Path, per_frame: dict[str, list[float | None]], flagged: list[int]) -> None:
    """Per-frame tracking QA values (one row each), frames failing a threshold marked."""
    plt = _pyplot()
    names = [k for k, v in per_frame.items() if v]
    fig, axes = plt.subplots(len(names), 1, figsize=(10, 1.3 * len(names) + 0.5), sharex=True, squeeze=False)
    for ax, name in zip(axes[:, 0], names):
        values = np.array([np.nan if v is None else v for v in per_frame[name]], float)
        ax.plot(values, color="#204a87", lw=1)
        for f in flagged:
            ax.axvline(f, color="#cc0000", lw=0.8, alpha=0.6)
        ax.set_ylabel(name, fontsize=8)
    axes[-1, 0].set_xlabel(f"frame ({len(flagged)} flagged, red)")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
