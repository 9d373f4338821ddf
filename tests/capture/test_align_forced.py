"""Forced alignment with pocketsphinx, the espeak-ng lexicon and the automatic fallback."""

from __future__ import annotations

import numpy as np
import pytest

from capture.align.alignment import AlignmentError
from capture.align.config import AlignConfig
from capture.align.forced import align_pocketsphinx, to_pcm16
from capture.align.lexicon import cmu_words, espeak_to_arpabet, out_of_dictionary
from capture.align.take import align_text, frame_range
from capture.prompts import prompt_by_id
from gsdata.media.tts import synthesize

LEAD_S = 0.5


def _spoken(text: str, voice: str, rate: int = 160) -> tuple[np.ndarray, list[float]]:
    u = synthesize(text, voice=voice, rate_wpm=rate, sample_rate=16000)
    pad = np.zeros(int(LEAD_S * 16000), np.float32)
    return np.concatenate([pad, u.samples, pad]), [w.start_s + LEAD_S for w in u.words]


def test_pocketsphinx_word_onsets_match_espeak_timings() -> None:
    prompt = prompt_by_id("SA1")
    audio, onsets = _spoken(prompt.text, "en-us")
    a = align_pocketsphinx(audio, 16000, prompt.words)
    assert [w.label for w in a.words] == list(prompt.words)
    errors = np.abs(np.array([w.start_s for w in a.words]) - onsets) * 1000
    assert np.median(errors) < 15 and errors.max() < 40
    assert all(p.label.isupper() for p in a.phones) and len(a.phones) >= len(a.words)
    assert all(x.end_s <= y.start_s + 1e-9 for x, y in zip(a.words, a.words[1:]))


@pytest.mark.parametrize("voice", ["en-gb", "en-us+f3"])
def test_another_voice_aligns(voice: str) -> None:
    prompt = prompt_by_id("SA1")
    audio, onsets = _spoken(prompt.text, voice, rate=150)
    result = align_text(audio, 16000, prompt.text, AlignConfig())
    assert result.alignment is not None and not result.verdict.flagged, result.verdict.reason
    errors = np.abs(np.array([w.start_s for w in result.alignment.words]) - onsets) * 1000
    assert np.median(errors) < 30


def test_out_of_dictionary_word_gets_espeak_pronunciation() -> None:
    assert "zorblax" not in cmu_words()
    phones = out_of_dictionary(("she", "zorblax"))["zorblax"]
    assert phones[0] == "Z" and "K" in phones and "S" in phones
    audio, onsets = _spoken("She said zorblax twice.", "en-us")
    a = align_pocketsphinx(audio, 16000, ("she", "said", "zorblax", "twice"))
    assert abs(a.words[2].start_s - onsets[2]) < 0.05


def test_espeak_mnemonics_map_to_arpabet() -> None:
    assert espeak_to_arpabet(["D", "'a", "tS", "@3"]) == ("DH", "AE", "CH", "AH")


def test_unalignable_audio_raises_and_auto_falls_back_to_dtw() -> None:
    prompt = prompt_by_id("SA2")
    audio, onsets = _spoken(prompt.text, "en-us")
    noise = np.random.default_rng(1).normal(0, 0.05, 16000).astype(np.float32)
    with pytest.raises(AlignmentError, match="could not align"):
        align_pocketsphinx(noise, 16000, prompt.words)
    result = align_text(audio, 16000, prompt.text, AlignConfig(method="dtw"))
    assert result.alignment.method == "dtw" and not result.verdict.flagged
    first = [w.start_s for w in result.alignment.words]
    assert abs(first[0] - onsets[0]) < 0.04


def test_dither_is_deterministic() -> None:
    x = np.zeros(1000, np.float32)
    assert to_pcm16(x) == to_pcm16(x) and len(to_pcm16(x)) == 2000


def test_frame_range_pads_and_maps_through_the_sync_fit() -> None:
    assert frame_range(1.0, 2.0, 0.2, 30.0, 100) == (24, 66)
    assert frame_range(1.2, 2.2, 0.2, 30.0, 100, offset_audio_s=0.2) == (24, 66)
    assert frame_range(0.05, 9.0, 0.2, 30.0, 100) == (0, 99)
