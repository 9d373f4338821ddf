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
    max_word_s: float = 1.3
    """Mismatch: longest a single word may take."""
    max_warp_cost: float = 0.6
    """Mismatch (dtw): largest relative warp cost of a take that is its prompt."""
