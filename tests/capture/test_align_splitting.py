"""Splitting a continuous recording into sentences matched to the prompts read in order."""

from __future__ import annotations

import numpy as np

from capture.align.splitting import chunks_of, split_recording
from capture.align.vad import Segment
from capture.prompts import prompt_by_id
from gsdata.media.tts import synthesize


def test_chunks_join_short_pauses() -> None:
    segs = (Segment(0.0, 1.0), Segment(1.2, 2.0), Segment(3.0, 4.0))
    assert chunks_of(segs, 0.6) == [Segment(0.0, 2.0), Segment(3.0, 4.0)]


def test_repeat_and_skip_are_recovered() -> None:
    prompts = [prompt_by_id(p) for p in ("SA1", "SA2", "SX3")]
    read = [prompts[0], prompts[0], prompts[2]]  # SA1 twice, SA2 skipped
    parts, truth, at = [], [], 0.0
    for prompt in read:
        u = synthesize(prompt.text, voice="en-us+f3", sample_rate=16000)
        gap = np.zeros(16000, np.float32)
        truth.append((at + 1.0 + u.words[0].start_s, at + 1.0 + u.words[-1].end_s))
        parts += [gap, u.samples]
        at += 1.0 + u.duration_s
    audio = np.concatenate(parts + [np.zeros(16000, np.float32)])
    pieces = split_recording(audio, 16000, prompts)
    assert [(p.prompt_id, p.occurrence) for p in pieces] == [("SA1", 0), ("SA1", 1), ("SX3", 0)]
    for piece, (start, end) in zip(pieces, truth):
        # another voice than the DTW reference: its last word ends are warped less precisely
        assert abs(piece.start_s - start) < 0.06 and abs(piece.end_s - end) < 0.2
