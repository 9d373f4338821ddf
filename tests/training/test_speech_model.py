"""The speech model: its masks, that a tiny config learns audio-driven lip motion, resume, audio input."""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from training.speech import train as train_mod
from training.speech.audio import load_waveform
from training.speech.checkpoint import CheckpointError, load
from training.speech.config import SpeechAudioConfig, SpeechConfig, SpeechModelConfig, SpeechScheduleConfig
from training.speech.data import SpeechSequence, SubjectModel, frame_clock_audio
from training.speech.masks import alignment_mask, causal_mask
from training.speech.model import MotionDecoder

RATE, FPS, V = 16_000, 30.0, 120
LIPS = np.arange(16)

TINY = SpeechModelConfig(lip_dim=16, wrinkle_dim=16, expr_dim=16, decoder_dim=32, feedforward=64,
                         encoder_layers=1, decoder_layers=1)


def tiny_config(encoders: int = 30, vertices: int = 30, every: int = 10) -> SpeechConfig:
    return SpeechConfig(model=TINY, audio=SpeechAudioConfig(train_encoder=False),
                        schedule=SpeechScheduleConfig(encoder_iterations=encoders, vertex_iterations=vertices,
                                                      alternating_iterations=0, learning_rate=1e-3,
                                                      checkpoint_every=every))


def toy_data(n: int = 5, frames: int = 45):
    """Sentences whose loudness drives the lips open: a model that ignores the audio cannot fit them."""
    rng = np.random.default_rng(0)
    template = rng.normal(0, 0.05, (V, 3)).astype(np.float32)
    opening = np.zeros((V, 3), np.float32)
    opening[LIPS, 1] = 0.01
    seqs = []
    for i in range(n):
        env = np.clip(np.sin(np.linspace(0, rng.uniform(4, 9), frames) + i), 0, None).astype(np.float32)
        t = np.arange(int(frames / FPS * RATE)) / RATE
        wave = np.interp(t * FPS, np.arange(frames), env) * np.sin(2 * np.pi * 220 * t) + 0.01 * rng.normal(size=len(t))
        verts = template[None] + env[:, None, None] * opening[None]
        seqs.append(SpeechSequence(f"q{i}", wave.astype(np.float32), np.arange(frames), verts.astype(np.float32),
                                   np.stack([env, env ** 2], 1), None))
    return seqs, SubjectModel(template, np.zeros((1, 3), np.int64), LIPS, np.arange(60, 90), True)


def test_masks_block_the_future_and_all_but_the_same_frame():
    c = causal_mask(4)
    assert not c[2, :3].any() and c[2, 3]
    a = alignment_mask(3, 3)
    assert (~a).sum() == 3 and not a[1, 1] and a[1, 0]
    with pytest.raises(ValueError, match="frame rate"):
        alignment_mask(3, 4)


@pytest.mark.parametrize("aligned", [True, False])
def test_decoder_never_reads_later_frames_through_the_alignment_mask(aligned):
    torch.manual_seed(0)
    dec = MotionDecoder(8, 5, SpeechModelConfig(decoder_dim=16, heads=2, feedforward=32, decoder_layers=1,
                                                alignment_mask=aligned))
    torch.nn.init.normal_(dec.mapper[-1].weight)
    x = torch.randn(1, 10, 8)
    y = x.clone()
    y[0, 6] += 1.0
    early = (dec(x) - dec(y))[0, :6].abs().max().item()
    if aligned:
        assert early < 1e-6
    else:  # without M, cross-attention reads frame 6 from every earlier frame
        assert early > 1e-4


def test_tiny_model_learns_lip_motion_from_audio(tmp_path):
    seqs, subject = toy_data()
    model, _, result = train_mod.train(seqs, subject, FPS, tiny_config(encoders=20, vertices=60), tmp_path / "ck.pt")
    still = np.mean([np.linalg.norm(q.vertices - subject.template, axis=-1).mean() for q in seqs])
    pred = np.mean([np.linalg.norm(subject.template + train_mod.predict_offsets(model, q.waveform, q.n_frames)
                                   - q.vertices, axis=-1).mean() for q in seqs])
    assert pred < 0.7 * still, (pred, still)
    assert set(result.losses) == {"lip", "expr", "vertices"}


def test_a_killed_run_resumes_to_the_same_weights(tmp_path, monkeypatch):
    seqs, subject = toy_data(n=2, frames=20)
    config = tiny_config(encoders=4, vertices=4, every=3)
    straight, _, _ = train_mod.train(seqs, subject, FPS, config, tmp_path / "a.pt")
    real = train_mod._iteration

    def dies_at_7(i, *args):
        if i == 7:
            raise KeyboardInterrupt
        return real(i, *args)

    monkeypatch.setattr(train_mod, "_iteration", dies_at_7)
    with pytest.raises(KeyboardInterrupt):
        train_mod.train(seqs, subject, FPS, config, tmp_path / "b.pt")
    monkeypatch.setattr(train_mod, "_iteration", real)
    resumed, _, result = train_mod.train(seqs, subject, FPS, config, tmp_path / "b.pt")
    assert result.resumed_from == 6
    for (k, a), b in zip(straight.state_dict().items(), resumed.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-5), k


def test_checkpoints_holding_code_are_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("ran",))

    path = tmp_path / "evil.pt"
    buf = io.BytesIO()
    torch.save({"x": Evil()}, buf, pickle_module=pickle)
    path.write_bytes(buf.getvalue())
    with pytest.raises(CheckpointError, match="evil.pt"):
        load(path)


def test_any_wav_becomes_mono_16k(tmp_path: Path):
    from scipy.io import wavfile

    t = np.arange(44_100) / 44_100
    stereo = np.stack([np.sin(2 * np.pi * 440 * t), np.sin(2 * np.pi * 440 * t)], 1)
    wavfile.write(tmp_path / "s.wav", 44_100, (stereo * 20_000).astype(np.int16))
    mono = load_waveform(tmp_path / "s.wav", RATE)
    assert mono.shape == (16_000,) and 0.55 < np.abs(mono).max() < 0.65
    (tmp_path / "bad.wav").write_bytes(b"not a wav")
    with pytest.raises(ValueError, match="bad.wav"):
        load_waveform(tmp_path / "bad.wav", RATE)


def test_frame_clock_audio_undoes_the_sync_offset():
    samples = np.zeros(32_000, np.float32)
    samples[8_000] = 1.0  # audio time 0.5 s
    out = frame_clock_audio(samples, RATE, offset_s=0.2, drift_ppm=0.0, first_frame=0, n_frames=30, fps=FPS)
    assert len(out) == 16_000 and int(np.argmax(out)) == 4_800  # video time 0.3 s
