from __future__ import annotations

import numpy as np
import pytest

from gsdata.media.wav import WavFormatError, read_wav, write_wav
from synth.audio import trigger_pulse_train


@pytest.mark.parametrize("bits", [16, 24])
def test_wav_round_trip(tmp_path, bits):
    rng = np.random.default_rng(0)
    channels = np.stack([rng.uniform(-1, 1, 4800), trigger_pulse_train(4, 30.0, 36000)[:4800]]).astype(np.float32)
    path = tmp_path / "take.wav"
    write_wav(path, channels, 48000, bits=bits)
    audio = read_wav(path)
    assert audio.sample_rate == 48000 and audio.bits == bits and audio.channels.shape == channels.shape
    step = 1.0 / ((1 << (bits - 1)) - 1)
    assert np.abs(audio.channels - channels).max() <= 0.5 * step + 1e-7
    assert path.stat().st_size == 44 + channels.size * bits // 8


def test_wav_errors_name_the_file(tmp_path):
    path = tmp_path / "short.wav"
    write_wav(path, np.zeros((2, 1000), np.float32), 48000)
    path.write_bytes(path.read_bytes()[:-30])
    with pytest.raises(WavFormatError, match="short.wav"):
        read_wav(path)
    (tmp_path / "junk.wav").write_bytes(b"not a wav file at all")
    with pytest.raises(WavFormatError, match="junk.wav"):
        read_wav(tmp_path / "junk.wav")
    with pytest.raises(WavFormatError, match="bits"):
        write_wav(tmp_path / "x.wav", np.zeros((1, 10), np.float32), 48000, bits=20)


def test_read_audio_reads_every_wav_kind_the_same_way(tmp_path):
    """PCM of every width, float, mono and stereo, as the rig, ingest and users write them: one scale."""
    from scipy.io import wavfile

    from gsdata.media.wav import read_audio, read_mono

    t = np.linspace(0, 1, 8000, endpoint=False)
    x = 0.5 * np.sin(2 * np.pi * 220 * t)
    write_wav(tmp_path / "pcm24.wav", np.stack([x, -x]).astype(np.float32), 8000, bits=24)
    wavfile.write(tmp_path / "f32.wav", 8000, x.astype(np.float32))
    wavfile.write(tmp_path / "i16.wav", 8000, np.round(x * 32767).astype(np.int16))
    wavfile.write(tmp_path / "u8.wav", 8000, np.round(x * 127 + 128).astype(np.uint8))
    rig = read_wav(tmp_path / "pcm24.wav")
    pcm24 = read_audio(tmp_path / "pcm24.wav")
    assert pcm24.channels.shape == (2, 8000) and np.allclose(pcm24.channels, rig.channels, atol=1e-6)
    for name, tol in (("f32.wav", 1e-7), ("i16.wav", 1e-4), ("u8.wav", 1e-2)):
        audio = read_audio(tmp_path / name)
        assert audio.sample_rate == 8000 and audio.channels.shape == (1, 8000), name
        assert np.abs(audio.channels[0] - x).max() < tol, name
    mono, rate = read_mono(tmp_path / "pcm24.wav", 16000)
    assert rate == 16000 and len(mono) == 16000 and np.abs(mono).max() < 1e-5  # x and -x average out
    (tmp_path / "junk.wav").write_bytes(b"RIFF....WAVEjunk")
    wavfile.write(tmp_path / "nan.wav", 8000, np.array([0.0, np.nan], np.float32))
    wavfile.write(tmp_path / "empty.wav", 8000, np.zeros(0, np.int16))
    for name, what in (("junk.wav", "not a readable WAV"), ("nan.wav", "not finite"), ("empty.wav", "no samples")):
        with pytest.raises(WavFormatError, match=f"{name}.*{what}"):
            read_audio(tmp_path / name)
