from __future__ import annotations

import hashlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from capture.prompts import load_prompts, normalise_words, prompt_by_id
from gsdata.media.tts import (
    PhoneTiming,
    SpeechInputError,
    Utterance,
    list_voices,
    synthesize,
)

FRAME_S = 0.005


def _spoken_words(utterance: Utterance) -> tuple[str, ...]:
    return tuple(w for timing in utterance.words for w in normalise_words(timing.word))


def _envelope(utterance: Utterance) -> np.ndarray:
    """RMS per 5 ms frame: (N // hop,)."""
    hop = int(round(utterance.sample_rate * FRAME_S))
    n = utterance.samples.shape[0] // hop
    frames = utterance.samples[: n * hop].reshape(n, hop).astype(np.float64)
    return np.sqrt((frames**2).mean(axis=1))


def _digest(utterance: Utterance) -> str:
    return hashlib.sha256(utterance.samples.tobytes()).hexdigest()


def test_word_events_map_to_every_prompt_in_order() -> None:
    for prompt in load_prompts():
        utterance = synthesize(prompt.text)
        assert _spoken_words(utterance) == prompt.words, prompt.id
        for timing in utterance.words:
            assert prompt.text[timing.char_start :].startswith(timing.word), prompt.id


@pytest.mark.parametrize(
    ("pid", "expected"),
    [
        ("SX4", ("Bright", "sunshine", "shimmers", "on the", "ocean")),  # merged by espeak
        ("SX106", ("Too", "much", "curiosity", "can", "get", "you", "into", "trouble")),
        ("SA2", ("Don't", "ask", "me", "to", "carry", "an", "oily", "rag", "like", "that")),
    ],
)
def test_word_units(pid: str, expected: tuple[str, ...]) -> None:
    assert tuple(w.word for w in synthesize(prompt_by_id(pid).text).words) == expected


def test_character_offsets_count_characters_not_bytes() -> None:
    text = "Café au lait, señor."
    utterance = synthesize(text)
    assert [(w.word, w.char_start) for w in utterance.words] == [
        ("Café", 0), ("au", 5), ("lait", 8), ("señor", 14),
    ]  # fmt: skip


@pytest.mark.parametrize("pid", ["SA1", "SX200", "SI338", "SI387", "Q5"])
def test_timings_are_monotonic_and_inside_the_audio(pid: str) -> None:
    utterance = synthesize(prompt_by_id(pid).text)
    duration = utterance.duration_s
    words, phones = utterance.words, utterance.phones
    assert words and phones
    for word, following in zip(words, words[1:]):
        assert word.start_s <= word.end_s <= following.start_s
    assert 0.0 <= words[0].start_s and words[-1].end_s <= duration
    for phone, following in zip(phones, phones[1:]):
        assert phone.start_s <= phone.end_s == following.start_s
    assert phones[0].start_s >= 0.0 and phones[-1].end_s == pytest.approx(duration)
    for word in words:
        inside = [p for p in phones if not p.is_pause and word.start_s <= p.start_s < word.end_s]
        assert inside, f"{pid}: no phone inside {word}"


def test_pause_phones_are_kept_and_marked() -> None:
    utterance = synthesize(prompt_by_id("SA1").text)
    assert utterance.phones[-1].is_pause and utterance.phones[-1].phone.startswith("_")
    assert not PhoneTiming("'aa", 0.0, 0.1).is_pause
    last_word = utterance.words[-1]
    trailing = [p for p in utterance.phones if p.start_s >= last_word.end_s]
    assert trailing and all(p.is_pause for p in trailing)


@pytest.mark.parametrize(
    ("first", "second"), [("SA1", "SX4"), ("SX47", "SI263"), ("SX131", "SX242")]
)
def test_timings_agree_with_the_audio_energy(first: str, second: str) -> None:
    first_text, second_text = prompt_by_id(first).text, prompt_by_id(second).text
    utterance = synthesize(f"{first_text} {second_text}")
    envelope = _envelope(utterance)
    threshold = 0.005 * envelope.max()
    sentence_starts = [utterance.words[0]] + [
        w for w in utterance.words if w.char_start == len(first_text) + 1
    ]
    assert len(sentence_starts) == 2
    for word in sentence_starts:
        first_phone = next(
            p for p in utterance.phones if not p.is_pause and p.start_s >= word.start_s
        )
        i = int(round(word.start_s / FRAME_S))
        before = envelope[max(0, i - 20) : i]
        assert before.size == 0 or before.max() < threshold, f"sound before {word}"
        onset_s = (i + int(np.argmax(envelope[i:] > threshold))) * FRAME_S
        # voiceless stops open with a silent closure, so the sound may follow the WORD event
        # by a closure's length, but never the first phone by more than a frame or two
        assert word.start_s - FRAME_S <= onset_s <= first_phone.start_s + 0.030, word
        assert onset_s - word.start_s <= 0.070, word
    pause = [p for p in utterance.phones if p.is_pause and p.end_s - p.start_s > 0.15]
    assert pause, "no sentence pause between the two sentences"
    middle = slice(int(round((pause[0].start_s + 0.1) / FRAME_S)), int(pause[0].end_s / FRAME_S))
    assert envelope[middle].max() < threshold


def test_two_voices_differ_in_audio_but_not_in_words() -> None:
    prompt = prompt_by_id("SX3")
    us = synthesize(prompt.text, voice="en-us")
    gb = synthesize(prompt.text, voice="en-gb")
    female = synthesize(prompt.text, voice="en-us+f3")
    assert len({_digest(us), _digest(gb), _digest(female)}) == 3
    for utterance in (us, gb, female):
        assert _spoken_words(utterance) == prompt.words
    assert us.voice == "en-us" and gb.voice == "en-gb"


def test_same_input_gives_the_same_bytes() -> None:
    text = prompt_by_id("SX131").text
    first = synthesize(text)
    synthesize(text, voice="en-gb-scotland", rate_wpm=220, pitch=80)
    again = synthesize(text)
    assert _digest(first) == _digest(again)
    assert first.words == again.words and first.phones == again.phones


def test_concurrent_calls_match_sequential_ones() -> None:
    texts = [p.text for p in load_prompts()[:8]]
    sequential = [_digest(synthesize(t)) for t in texts]
    with ThreadPoolExecutor(max_workers=4) as pool:
        concurrent = list(pool.map(lambda t: _digest(synthesize(t)), texts))
    assert concurrent == sequential


def test_rate_and_pitch_change_the_speech() -> None:
    text = prompt_by_id("SA2").text
    normal = synthesize(text)
    fast = synthesize(text, rate_wpm=300)
    high = synthesize(text, pitch=90)
    assert fast.duration_s < 0.75 * normal.duration_s
    assert fast.words[-1].start_s < normal.words[-1].start_s
    assert _digest(high) != _digest(normal)


def test_resampling_keeps_timings_in_seconds() -> None:
    text = prompt_by_id("SI404").text
    native = synthesize(text)
    resampled = synthesize(text, sample_rate=16000)
    assert native.sample_rate == 22050 and resampled.sample_rate == 16000
    assert resampled.samples.dtype == np.float32 and resampled.samples.ndim == 1
    assert abs(resampled.samples.shape[0] - native.samples.shape[0] * 16000 / 22050) <= 1
    assert resampled.duration_s == pytest.approx(native.duration_s, abs=1e-4)
    assert resampled.words == native.words and resampled.phones == native.phones
    assert np.abs(native.samples).max() <= 1.0


def test_list_voices_gives_english_voices_that_speak() -> None:
    voices = list_voices()
    languages = {lang for v in voices for lang in v.languages}
    assert {"en-us", "en-gb"} <= languages
    assert all(any(lang.startswith("en") for lang in v.languages) for v in voices)
    for voice in voices:
        if voice.languages[0] != "en-shaw":  # reads the Shavian alphabet, not Latin letters
            spoken = _spoken_words(synthesize("Good morning.", voice=voice.name))
            assert spoken == ("good", "morning"), voice


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"text": "   "}, "empty"),
        ({"text": "Hello.", "voice": "xx-none"}, "xx-none"),
        ({"text": "Hello.", "voice": "en-us+nosuchvariant"}, "nosuchvariant"),
        ({"text": "Hello.", "rate_wpm": 20}, "rate_wpm"),
        ({"text": "Hello.", "pitch": 101}, "pitch"),
        ({"text": "Hello.", "sample_rate": 0}, "sample_rate"),
    ],
)
def test_bad_input_is_rejected(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(SpeechInputError, match=message):
        synthesize(**kwargs)  # type: ignore[arg-type]
