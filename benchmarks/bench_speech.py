"""Speech model speed on this machine's cores, at the paper's sizes (5431 vertices, latent 64 / 128,
4 heads, feed-forward 1024): audio -> vertices real-time factor (with the wav2vec2 conv stack alone timed
in the same run as its baseline), audio -> shaded frames real-time factor, seconds per training iteration
(conv stack trained, and frozen with cached features)."""

from __future__ import annotations

import time

import numpy as np

RATE, FPS = 16_000, 30.0
N_VERTICES, N_LIPS, N_EXPR = 5431, 103, 13
AUDIO_S = 10.0
TRAIN_S = 3.0


def _seconds(fn, repeat: int = 2) -> float:
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> dict:
    import torch

    from training.speech.config import SpeechAudioConfig, SpeechConfig, SpeechScheduleConfig
    from training.speech.data import SpeechSequence, SubjectModel
    from training.speech.model import Sizes
    from training.speech.train import Stats, _iteration, build_model, frozen_features, predict_offsets

    rng = np.random.default_rng(0)
    wave = (0.1 * rng.normal(size=int(AUDIO_S * RATE))).astype(np.float32)
    n = int(AUDIO_S * FPS)
    sizes = Sizes(N_VERTICES, N_LIPS, 16, N_EXPR)
    model = build_model(sizes, SpeechConfig(), 0).eval()
    with torch.no_grad():
        conv_s = _seconds(lambda: model.audio(torch.from_numpy(wave)[None], n))
    full_s = _seconds(lambda: predict_offsets(model, wave, n))

    from training.speech.animate import shaded_frames, virtual_view

    template = rng.normal(0, 0.05, (N_VERTICES, 3)).astype(np.float32)
    faces = rng.integers(0, N_VERTICES, (10_000, 3))
    verts = template[None] + predict_offsets(model, wave[:RATE], 30)
    render_s = _seconds(lambda: shaded_frames(verts, faces, virtual_view(template.mean(0), 30, False)), 1)

    t = int(TRAIN_S * FPS)
    seq = SpeechSequence("bench", wave[: int(TRAIN_S * RATE)], np.arange(t),
                         np.repeat(template[None], t, 0), rng.normal(size=(t, N_EXPR)).astype(np.float32),
                         rng.normal(size=(t, 16)).astype(np.float32))
    subject = SubjectModel(template, faces, np.arange(N_LIPS), np.arange(200, 400), True)
    per_iter = {}
    for name, train_encoder in (("trained_conv", None), ("frozen_conv", False)):
        cfg = SpeechConfig(audio=SpeechAudioConfig(train_encoder=train_encoder),
                           schedule=SpeechScheduleConfig(encoder_iterations=2, vertex_iterations=2))
        m = build_model(sizes, cfg, 0)
        stats = Stats.of([seq], 16)
        cache = frozen_features(m, [seq])
        opts = (torch.optim.Adam([p for x in m.encoders() for p in x.parameters()]),
                torch.optim.Adam([p for x in m.motion_modules() for p in x.parameters()]), None)
        per_iter[name] = {phase: _seconds(lambda i=i: _iteration(i, m, [seq], subject, stats, FPS, cfg, None, opts,
                                                                 cache), 2)
                          for phase, i in (("encoders", 0), ("vertices", 3))}
    return {"threads": torch.get_num_threads(), "audio_s": AUDIO_S,
            "audio_to_vertices_s": full_s, "audio_to_vertices_rtf": AUDIO_S / full_s,
            "conv_stack_alone_s": conv_s, "full_over_conv": full_s / conv_s,
            "audio_to_shaded_frames_rtf": 1.0 / (render_s + full_s / AUDIO_S),
            "train_seconds_per_iteration_3s_sequence": per_iter}


if __name__ == "__main__":
    import json

    print(json.dumps(main(), indent=2))
