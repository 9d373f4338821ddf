"""Multichannel PCM WAV files as the rig's audio recorder writes them (16 or 24 bit).

Written and read with the standard ``wave`` module. Float samples map to integers by
x * (2**(bits-1) - 1), rounded and clipped, and back by the same factor, so a round trip is
exact to half a quantisation step.
"""

from __future__ import annotations

import math
import wave
from dataclasses import dataclass
from pathlib import Path

import numpy as np

WAV_BITS = (16, 24)


class WavFormatError(ValueError):
    """Bad channel arrays or WAV files (the message names the file)."""


@dataclass(frozen=True)
class WavAudio:
    """Audio read from a WAV file: channels (C,N) float32 in [-1, 1] and the sample rate."""

    channels: np.ndarray
    sample_rate: int
    bits: int


def write_wav(path: Path, channels: np.ndarray, sample_rate: int, bits: int = 24) -> None:
    """Write channels (C,N) float32 in [-1, 1] as interleaved PCM WAV (24-bit by default, or 16-bit)."""
    path = Path(path)
    data = np.asarray(channels)
    if data.ndim != 2 or data.shape[0] < 1:
        raise WavFormatError(f"{path}: channels must have shape (C, N) with C >= 1, got {data.shape}")
    if bits not in WAV_BITS:
        raise WavFormatError(f"{path}: bits must be one of {WAV_BITS}, got {bits}")
    if not np.all(np.isfinite(data)):
        raise WavFormatError(f"{path}: channels contain NaN or infinity")
    full_scale = (1 << (bits - 1)) - 1
    ints = np.clip(np.rint(data.astype(np.float64) * full_scale), -full_scale, full_scale).astype("<i4")
    interleaved = np.ascontiguousarray(ints.T)
    if bits == 16:
        frames = interleaved.astype("<i2").tobytes()
    else:
        frames = interleaved.view(np.uint8).reshape(-1, 4)[:, :3].tobytes()
    with wave.open(str(path), "wb") as handle:
        handle.setnchannels(data.shape[0])
        handle.setsampwidth(bits // 8)
        handle.setframerate(int(sample_rate))
        handle.writeframes(frames)


def wav_header(path: Path) -> tuple[int, int]:
    """(channels, sample rate) of a PCM WAV file, reading only its header."""
    try:
        with wave.open(str(path), "rb") as handle:
            return handle.getnchannels(), handle.getframerate()
    except (wave.Error, EOFError) as error:
        raise WavFormatError(f"{path}: not a readable PCM WAV file: {error}") from error


def read_wav(path: Path) -> WavAudio:
    """Read a 16- or 24-bit PCM WAV file into channels (C,N) float32."""
    path = Path(path)
    try:
        with wave.open(str(path), "rb") as handle:
            n_channels, width = handle.getnchannels(), handle.getsampwidth()
            sample_rate, n_frames = handle.getframerate(), handle.getnframes()
            raw = handle.readframes(n_frames)
    except (wave.Error, EOFError) as error:
        raise WavFormatError(f"{path}: not a readable PCM WAV file: {error}") from error
    bits = 8 * width
    if bits not in WAV_BITS:
        raise WavFormatError(f"{path}: {bits}-bit samples, expected one of {WAV_BITS}")
    if len(raw) != n_frames * n_channels * width:
        raise WavFormatError(f"{path}: truncated data: {len(raw)} bytes for {n_frames} frames "
                               f"of {n_channels} x {width} bytes")
    if bits == 16:
        ints = np.frombuffer(raw, dtype="<i2").astype(np.int32)
    else:
        b = np.frombuffer(raw, dtype=np.uint8).reshape(-1, 3).astype(np.int32)
        ints = b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16)
        ints = (ints ^ 0x800000) - 0x800000
    full_scale = (1 << (bits - 1)) - 1
    samples = (ints.reshape(n_frames, n_channels).T / full_scale).astype(np.float32)
    return WavAudio(channels=np.ascontiguousarray(samples), sample_rate=sample_rate, bits=bits)


def resample(samples: np.ndarray, rate: int, target: int) -> np.ndarray:
    """Mono float32 at `target` Hz from `rate` Hz (polyphase, in float64): ingest's 16 kHz speech and the
    aligner's input are made the same way."""
    from scipy.signal import resample_poly

    g = math.gcd(rate, target)
    return resample_poly(samples.astype(np.float64), target // g, rate // g).astype(np.float32)


def read_audio(path: Path) -> WavAudio:
    """Any WAV file scipy reads (PCM 8 / 16 / 24 / 32-bit, float 32 / 64; any rate and channel count): the
    rig's PCM recordings, ingest's float32 16 kHz speech, a user's audio for `gsdata animate`. Channels (C,N)
    float32; integer samples scaled as `read_wav` does (x / (2**(bits-1) - 1), unsigned 8-bit centred on 128),
    float samples as stored. `bits` is 32 or 64 for float files. A file that is no WAV, empty of samples or
    not finite raises WavFormatError naming it."""
    from scipy.io import wavfile

    path = Path(path)
    try:
        rate, data = wavfile.read(path)
    except (ValueError, OSError, EOFError) as error:
        raise WavFormatError(f"{path}: not a readable WAV file: {error}") from error
    data = np.asarray(data)
    if data.size == 0:
        raise WavFormatError(f"{path}: the audio has no samples")
    data = data.reshape(len(data), -1)
    if data.dtype.kind == "u":
        bits, samples = 8, (data.astype(np.float64) - 128.0) / 127.0
    elif data.dtype.kind == "i":
        bits = 8 * data.dtype.itemsize
        # scipy returns 24-bit samples left-justified in int32: their scale is that of 32-bit ones
        samples = data.astype(np.float64) / float((1 << (bits - 1)) - 1)
    elif data.dtype.kind == "f":
        bits, samples = 8 * data.dtype.itemsize, data.astype(np.float64)
        if not np.all(np.isfinite(samples)):
            raise WavFormatError(f"{path}: float samples that are not finite (NaN or infinity)")
    else:
        raise WavFormatError(f"{path}: samples of type {data.dtype}, expected PCM or float")
    return WavAudio(channels=np.ascontiguousarray(samples.T.astype(np.float32)), sample_rate=int(rate), bits=bits)


def read_mono(path: Path, rate: int | None = None) -> tuple[np.ndarray, int]:
    """(N,) float32 of a WAV file's channels averaged, resampled to `rate` Hz when given, and its rate."""
    audio = read_audio(path)
    mono = audio.channels.astype(np.float64).mean(axis=0)
    if rate is not None and rate != audio.sample_rate:
        return resample(mono, audio.sample_rate, rate), rate
    return mono.astype(np.float32), audio.sample_rate
