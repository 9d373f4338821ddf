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
