"""The align and split stages' configs (flags and the [align] / [split] config sections)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class AlignConfig:
    """How prompts are aligned to the takes' speech and how a take is judged."""

    method: Literal["auto", "pocketsphinx", "dtw"] = "auto"
    """Aligner: pocketsphinx (en-us acoustic model), dtw (espeak-ng synthesis + MFCC warping),
    or auto: pocketsphinx, falling back to dtw where pocketsphinx cannot align."""
    refine_onsets: bool = True
    """Move the onsets of words after a silence to the silence's end in the short-time
    energy (capture.align.onsets)."""
    pad_s: float = 0.2
    """Kept before the speech onset and after its offset in the trimmed frame range."""
    vad_threshold: float = 0.5
    """silero-vad speech probability above which a 32 ms window is speech."""
    vad_min_silence_ms: int = 100
    """Shorter silences do not end a speech segment."""
    dtw_voice: str = "en-us"
    """espeak-ng voice that speaks the prompt for the dtw aligner."""
    dtw_band_fraction: float = 0.25
    """DTW band radius as a fraction of the longer signal (at least 0.5 s)."""
    max_unaligned_speech_s: float = 0.25
    """Mismatch: speech allowed outside the aligned words (a restart or extra words)."""
    max_pause_s: float = 1.0
    """Mismatch: longest silence allowed between two words (a hesitation)."""
    max_word_stretch: float = 3.0
    """Mismatch: largest ratio of a word's duration to its phone count times the take's median
    phone duration (the take's own speaking rate)."""
    edge_guard_s: float = 0.1
    """Mismatch: speech closer than this to an aligned word (reverberation, boundary error)
    is not counted as unaligned, seconds."""
    max_warp_cost: float = 0.6
    """Mismatch (dtw): largest relative warp cost of a take that is its prompt."""
    max_deficit: float = 1.0
    """Mismatch (pocketsphinx): largest pronunciation deficit of a take that is its prompt:
    the worst 0.3 s window's mean acoustic deficit of the prompt's path against a free phone
    loop, over the take's median frame score (capture.align.goodness); a ratio, below 0 where the
    prompt fits better than the loop."""
