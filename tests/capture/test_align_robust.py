"""Alignment on voices, rates, pads and sample rates the rig does not use (issue 23)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.io import wavfile

from capture.align.alignment import Alignment, Interval
from capture.align.config import AlignConfig
from capture.align.forced import align_pocketsphinx
from capture.align.mismatch import MismatchConfig, judge
from capture.align.steps import SpeechFileError, read_speech
from capture.align.take import align_text
from capture.align.vad import Segment
from capture.prompts import prompt_by_id
from synth.speech_takes import Condition, make_take


def _errors_ms(take, alignment: Alignment) -> np.ndarray:
    return np.array([(alignment.words[k].start_s - t) * 1000.0 for k, t in take.onsets])


def test_a_failing_phone_pass_falls_back_instead_of_raising() -> None:
    # pocketsphinx's phone pass fails on this take ("Alignment failed in frame N"): end_utt
    # raised an uncaught RuntimeError after the word pass had succeeded.
    prompt = prompt_by_id("SX10")
    take = make_take(prompt.text, Condition("en+f3", 120, lead_s=0.05, tail_s=0.15))
    a = align_pocketsphinx(take.samples, take.sample_rate, prompt.words)
    assert [w.label for w in a.words] == list(prompt.words)
    assert np.median(np.abs(_errors_ms(take, a))) < 40


def test_48_khz_audio_aligns_like_16_khz() -> None:
    prompt = prompt_by_id("SA1")
    results = []
    for rate in (16000, 48000):
        take = make_take(prompt.text, Condition("en-us", 160, sample_rate=rate))
        r = align_text(take.samples, take.sample_rate, prompt.text, AlignConfig())
        assert r.alignment is not None and not r.verdict.flagged, r.verdict.reason
        results.append(np.array([w.start_s for w in r.alignment.words]))
    assert np.abs(results[0] - results[1]).max() < 0.02


def test_read_speech_resamples_and_refuses_low_rates(tmp_path: Path) -> None:
    t = np.arange(48000) / 48000
    wavfile.write(tmp_path / "speech48.wav", 48000, (0.3 * np.sin(2 * np.pi * 440 * t)).astype(np.float32))
    samples, rate = read_speech(tmp_path / "speech48.wav")
    assert rate == 16000 and samples.shape == (16000,) and samples.dtype == np.float32
    wavfile.write(tmp_path / "speech8.wav", 8000, np.zeros(8000, np.int16))
    with pytest.raises(SpeechFileError, match=r"speech8\.wav.*8000 Hz.*16000"):
        read_speech(tmp_path / "speech8.wav")


def test_alignment_does_not_depend_on_what_was_aligned_before() -> None:
    takes = [make_take(prompt_by_id(pid).text, Condition(voice, rate, noise="white", snr_db=20.0))
             for pid, voice, rate in (("SA2", "en-gb-x-rp", 140), ("SX3", "en+m7", 200), ("SA1", "en-us", 160))]

    def run(order: list[int]) -> dict[int, tuple]:
        out = {}
        for i in order:
            r = align_text(takes[i].samples, takes[i].sample_rate, takes[i].prompt_text, AlignConfig())
            out[i] = tuple((w.start_s, w.end_s) for w in r.alignment.words), r.verdict.score
        return out

    assert run([0, 1, 2]) == run([2, 1, 0])


def test_a_slowly_spoken_long_word_is_not_stretched() -> None:
    # At 120 wpm "representation" (13 phones) lasts 1.32 s; the take's other words are as slow.
    def take(durations: list[tuple[str, float]]) -> Alignment:
        words, t = [], 0.5
        for label, d in durations:
            words.append(Interval(label, t, t + d))
            t += d
        return Alignment("pocketsphinx", tuple(words), ())

    slow = take([("their", 0.3), ("representation", 1.32), ("was", 0.3), ("unconventional", 1.25)])
    speech = (Segment(0.5, slow.offset_s),)
    assert not judge(slow, speech, MismatchConfig()).flagged
    stretched = take([("their", 0.2), ("representation", 2.8), ("was", 0.15), ("unconventional", 0.8)])
    verdict = judge(stretched, (Segment(0.5, stretched.offset_s),), MismatchConfig())
    assert verdict.flagged and "stretched word" in verdict.reason


def test_comma_pause_and_short_tail_are_not_unaligned_speech() -> None:
    text = "Before the storm, the villagers gathered their animals."
    take = make_take(text, Condition("en+f3", 120, lead_s=0.3, tail_s=0.12, noise="white", snr_db=20.0))
    r = align_text(take.samples, take.sample_rate, text, AlignConfig())
    assert not r.verdict.flagged, r.verdict.reason
    assert r.verdict.statistics["unaligned_speech_s"] < 0.1


def test_dtw_first_word_after_a_short_lead_in() -> None:
    prompt = prompt_by_id("SA1")
    take = make_take(prompt.text, Condition("en-gb-x-rp", 160, lead_s=0.05, tail_s=0.3))
    r = align_text(take.samples, take.sample_rate, prompt.text, AlignConfig(method="dtw"))
    errors = _errors_ms(take, r.alignment)
    assert abs(errors[0]) < 40 and np.median(np.abs(errors)) < 40


@pytest.mark.parametrize("text, voice, rate, word", [
    # The word after the comma absorbed the pause: its onset lay 140 ms inside the silence.
    ("If Carol comes tomorrow, have her arrange for a meeting at two.", "en", 180, "have"),
    # The aligner's pause swallowed the soft start of "it" (a vowel): onset 345 ms late.
    ("In the long run, it pays to buy quality clothing.", "en+m7", 120, "it"),
], ids=["absorbed-pause", "late-start"])
def test_onset_after_a_comma_pause(text: str, voice: str, rate: int, word: str) -> None:
    take = make_take(text, Condition(voice, rate, lead_s=0.05, tail_s=0.15))
    r = align_text(take.samples, take.sample_rate, text, AlignConfig())
    k = [w.label for w in r.alignment.words].index(word)
    truth = dict(take.onsets)[k]
    assert abs(r.alignment.words[k].start_s - truth) < 0.04, (r.alignment.words[k], truth)


@pytest.mark.parametrize("pid, voice, rate, rate_hz", [("SX161", "en", 120, 48000), ("SX53", "en", 240, 16000)])
def test_first_word_keeps_its_onset_before_its_own_closure(pid: str, voice: str, rate: int, rate_hz: int) -> None:
    # "Nonprofit", "Bagpipes": a stop closure inside the first word is a silence too; the
    # onset is the end of the lead-in, not of that closure (+260 ms, +113 ms seen).
    prompt = prompt_by_id(pid)
    take = make_take(prompt.text, Condition(voice, rate, lead_s=1.5, tail_s=0.6, sample_rate=rate_hz))
    r = align_text(take.samples, take.sample_rate, prompt.text, AlignConfig())
    assert abs(r.alignment.words[0].start_s - take.onsets[0][1]) < 0.04, (r.alignment.words[0], take.onsets[0])
