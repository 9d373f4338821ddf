"""Goodness of pronunciation: how much better a free phone loop explains the take than the prompt.

The forced word pass scores each frame by the acoustic log likelihood of the prompt's best
path; a decode of the same audio with a loop over every phone (any sequence, no prompt) scores
each frame by the best path of any phones. Both decoders compute every senone in every frame
(``compallsen``), so both scores are relative to the same per-frame best senone and can be
subtracted. Where the speech is the prompt, the prompt's path is about as good as the loop's;
where words were dropped (the prompt's phones are squeezed into speech that lacks them) or
inserted (the prompt's phones are stretched over other words), the prompt's path is much worse
locally. A take-level mean dilutes that, so the statistic is the worst window's mean deficit,
over the take's own median score per frame (so it does not depend on how well the acoustic
model fits the voice, the noise or the rate).
"""

from __future__ import annotations

import os

import numpy as np

from capture.align.lexicon import ARPABET, model_dir

LOOP_PHONES = (*sorted(ARPABET), "SIL")
LOOP_WORD_PREFIX = "ph_"
"""Dictionary words of the loop, one per phone (no CMU word starts like this)."""
LOOP_BEAM, LOOP_WORD_BEAM = 1e-20, 1e-10
"""The loop's search beams. Wider beams (1e-48) made the loop 30x slower and changed its
total score by under 0.1%."""
WINDOW_S = 0.3
"""Length of the window the deficit is averaged over: two to four phones."""
_BOUNDARY = ("<s>", "</s>")


def loop_grammar() -> str:
    """A JSGF grammar: one or more of any phone."""
    phones = " | ".join(LOOP_WORD_PREFIX + p.lower() for p in LOOP_PHONES)
    return f"#JSGF V1.0;\ngrammar loop;\npublic <s> = <p>+;\n<p> = {phones};\n"


def frame_scores(decoder, n_frames: int) -> np.ndarray:
    """(n_frames,) acoustic log score per frame (logmath units) of the decoder's best path:
    each segment's score spread evenly over its frames; the utterance boundaries' transitions
    (a one-frame spike) are left out."""
    logmath = decoder.get_logmath()
    scores = np.zeros(n_frames)
    for seg in decoder.seg():
        if seg.word in _BOUNDARY or seg.end_frame < seg.start_frame:
            continue
        frames = seg.end_frame - seg.start_frame + 1
        scores[seg.start_frame:seg.end_frame + 1] += logmath.log(seg.ascore) / frames if seg.ascore > 0 else 0.0
    return scores


def phone_loop_scores(pcm: bytes, sample_rate: int, frame_rate: int) -> np.ndarray:
    """Per-frame acoustic scores of the best phone sequence in 16-bit ``pcm`` (see frame_scores)."""
    from pocketsphinx import Decoder

    model = model_dir()
    decoder = Decoder(hmm=os.fspath(model / "en-us"), dict=os.fspath(model / "cmudict-en-us.dict"), lm=None,
                      samprate=sample_rate, frate=frame_rate, loglevel="FATAL", beam=LOOP_BEAM, pbeam=LOOP_BEAM,
                      wbeam=LOOP_WORD_BEAM, compallsen=True)
    for i, phone in enumerate(LOOP_PHONES):
        decoder.add_word(LOOP_WORD_PREFIX + phone.lower(), phone, i == len(LOOP_PHONES) - 1)
    decoder.add_jsgf_string("loop", loop_grammar().encode())
    decoder.activate_search("loop")
    decoder.start_utt()
    decoder.process_raw(pcm, full_utt=True)
    decoder.end_utt()
    return frame_scores(decoder, decoder.n_frames())


def worst_deficit(forced: np.ndarray, loop: np.ndarray, span: tuple[int, int], window: int) -> float:
    """The largest mean of ``loop - forced`` over ``window`` consecutive frames of ``span``
    (first and last frame of the words, inclusive), over the median ``|forced|`` there."""
    first, last = span
    n = min(forced.size, loop.size, last + 1)
    deficit, reference = (loop[first:n] - forced[first:n]), np.abs(forced[first:n])
    if deficit.size == 0:
        return 0.0
    window = max(1, min(window, deficit.size))
    sums = np.convolve(deficit, np.ones(window), mode="valid") / window
    return float(sums.max() / max(float(np.median(reference)), 1.0))
