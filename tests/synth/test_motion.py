from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capture.prompts import load_prompts, prompt_by_id
from gsdata.media.tts import PhoneTiming, Utterance, synthesize
from synth.expressions import N_EXPR, Expr
from synth.motion import (
    MotionInputError,
    Performance,
    animate,
    mouth_opening,
)
from synth.visemes import Viseme, is_known, is_primary_stressed, visemes_of

logger = logging.getLogger(__name__)

LIPS = [Expr.LIPS_OPEN, Expr.LIPS_ROUND, Expr.LIPS_SPREAD, Expr.LIPS_PRESS, Expr.LOWER_LIP_TUCK]
# Anticipation: the lips start moving towards the first phone up to ~100 ms before it sounds.
ANTICIPATION_S = 0.1


@pytest.fixture(scope="module")
def corpus() -> list[Utterance]:
    """All 414 prompts spoken (about 5 s)."""
    return [synthesize(p.text) for p in load_prompts()]


@pytest.fixture(scope="module")
def takes() -> list[tuple[Utterance, Performance]]:
    """Ten prompts spread over the corpus, with their default performances."""
    utterances = [synthesize(p.text) for p in load_prompts()[::41][:10]]
    return [(u, animate(u)) for u in utterances]


def _centre_frame(perf: Performance, phone: PhoneTiming) -> int:
    centre = perf.speech_offset_s + 0.5 * (phone.start_s + phone.end_s)
    return int(np.argmin(np.abs(perf.frame_times_s - centre)))


def _spoken_span_s(utterance: Utterance, perf: Performance) -> tuple[float, float]:
    spoken = [p for p in utterance.phones if not p.is_pause]
    return (
        perf.speech_offset_s + spoken[0].start_s,
        perf.speech_offset_s + spoken[-1].end_s,
    )


def test_every_prompt_phoneme_has_a_viseme(corpus) -> None:
    unknown: dict[str, str] = {}
    for utterance in corpus:
        for phone in utterance.phones:
            if not is_known(phone.phone):
                unknown.setdefault(phone.phone, utterance.text)
    assert unknown == {}, f"phonemes missing from the viseme table (first prompt): {unknown}"


def test_every_bilabial_of_the_corpus_closes_the_lips(corpus) -> None:
    failures = []
    for utterance in corpus:
        perf = animate(utterance)
        for phone in utterance.phones:
            if visemes_of(phone.phone) == (Viseme.BILABIAL,):
                i = _centre_frame(perf, phone)
                if not (perf.expr[i, Expr.LIPS_PRESS] > 0.6 and perf.jaw_open[i] < 0.15):
                    failures.append((utterance.text, phone))
    assert failures == []


def test_unknown_phoneme_maps_to_neutral_with_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="synth.visemes"):
        assert visemes_of("'Qx7") == (Viseme.NEUTRAL,)
    assert "Qx7" in caplog.text
    assert visemes_of("_:") == (Viseme.REST,)
    assert visemes_of("'aI") == (Viseme.OPEN_VOWEL, Viseme.SPREAD_VOWEL)


def test_bilabials_press_the_lips_and_close_the_jaw(takes) -> None:
    checked = 0
    for utterance, perf in takes:
        for phone in utterance.phones:
            if visemes_of(phone.phone) != (Viseme.BILABIAL,):
                continue
            i = _centre_frame(perf, phone)
            where = f"{utterance.text!r} {phone}"
            assert perf.expr[i, Expr.LIPS_PRESS] > 0.6, where
            assert perf.jaw_open[i] < 0.15, where
            assert mouth_opening(perf)[i] == 0.0, where
            checked += 1
    assert checked >= 20


def test_labiodentals_tuck_the_lower_lip(takes) -> None:
    checked = 0
    for utterance, perf in takes:
        for phone in utterance.phones:
            if visemes_of(phone.phone) == (Viseme.LABIODENTAL,):
                i = _centre_frame(perf, phone)
                assert perf.expr[i, Expr.LOWER_LIP_TUCK] > 0.6, f"{utterance.text!r} {phone}"
                checked += 1
    assert checked >= 5


def test_open_vowels_open_the_jaw(takes) -> None:
    # Shorter ones (unstressed "has a") sit within a frame of their neighbours.
    checked = 0
    for utterance, perf in takes:
        for phone in utterance.phones:
            is_open = visemes_of(phone.phone) == (Viseme.OPEN_VOWEL,)
            if is_open and phone.end_s - phone.start_s >= 0.08:
                i = _centre_frame(perf, phone)
                assert perf.jaw_open[i] > 0.4, f"{utterance.text!r} {phone}"
                checked += 1
    assert checked >= 10


def test_mouth_rests_while_idle(takes) -> None:
    for utterance, perf in takes:
        first_s, last_s = _spoken_span_s(utterance, perf)
        times = perf.frame_times_s
        before = times < first_s - ANTICIPATION_S
        after = times > last_s + ANTICIPATION_S
        assert before.sum() >= 10 and after.sum() >= 10
        for idle in (before, after):
            assert perf.jaw_open[idle].max() < 0.05, utterance.text
            assert np.abs(perf.expr[idle][:, LIPS]).max() < 0.05, utterance.text


def test_mouth_closes_in_a_sentence_pause() -> None:
    utterance = synthesize("I came home late. Then I slept.")
    pauses = [p for p in utterance.phones if p.is_pause and p.end_s - p.start_s > 0.25]
    perf = animate(utterance)
    assert pauses
    for pause in pauses:
        assert perf.jaw_open[_centre_frame(perf, pause)] < 0.05


def test_trajectories_are_smooth(takes) -> None:
    steps = []
    for utterance, perf in takes[:4]:
        steps.append(np.abs(np.diff(perf.jaw_open)).max())
        # Continuity: ten times the frame rate gives steps about ten times smaller.
        dense = animate(utterance, fps=300.0)
        assert np.abs(np.diff(dense.jaw_open)).max() < 0.1
        assert np.abs(np.diff(dense.expr[:, LIPS], axis=0)).max() < 0.15
    logger.info("largest frame-to-frame jaw change at 30 fps: %.3f of max", max(steps))
    assert max(steps) < 0.6


def test_same_seed_same_arrays_other_seed_other_blinks(takes) -> None:
    utterance, perf = takes[0]
    again = animate(utterance, seed=0)
    for name in ("frame_times_s", "jaw_pose", "expr", "rotation", "neck_pose", "eyes_pose"):
        np.testing.assert_array_equal(getattr(perf, name), getattr(again, name), err_msg=name)
    np.testing.assert_array_equal(perf.translation, again.translation)
    other = animate(utterance, seed=1)
    assert not np.array_equal(perf.expr[:, Expr.BLINK_LEFT], other.expr[:, Expr.BLINK_LEFT])
    assert not np.array_equal(perf.rotation, other.rotation)
    # Speech does not depend on the seed.
    np.testing.assert_array_equal(perf.jaw_pose, other.jaw_pose)


def test_shapes_dtypes_and_clock(takes) -> None:
    utterance, perf = takes[0]
    n = math.ceil((0.5 + utterance.duration_s + 0.5) * 30.0)
    assert perf.n_frames == n
    assert perf.speech_offset_s == 0.5
    assert perf.duration_s == pytest.approx(1.0 + utterance.duration_s)
    expected = {
        "jaw_pose": (n, 3),
        "expr": (n, N_EXPR),
        "rotation": (n, 3),
        "neck_pose": (n, 3),
        "eyes_pose": (n, 6),
        "translation": (n, 3),
    }
    for name, shape in expected.items():
        array = getattr(perf, name)
        assert array.shape == shape and array.dtype == np.float32, name
        assert np.isfinite(array).all(), name
    assert mouth_opening(perf).shape == (n,) and mouth_opening(perf).dtype == np.float32
    np.testing.assert_allclose(perf.frame_times_s, np.arange(n) / 30.0)
    assert perf.frame_times_s[-1] < perf.duration_s
    np.testing.assert_array_equal(perf.jaw_pose[:, 1:], 0.0)
    assert perf.jaw_pose[:, 0].min() >= 0.0

    shifted = animate(utterance, fps=25.0, idle_before_s=1.0, idle_after_s=0.0)
    assert shifted.n_frames == math.ceil((1.0 + utterance.duration_s) * 25.0)
    assert shifted.speech_offset_s == 1.0


def test_head_and_eye_motion_stay_small(takes) -> None:
    utterance, _ = takes[0]
    for seed in range(8):
        perf = animate(utterance, seed=seed, idle_after_s=10.0)
        head = Rotation.from_rotvec(perf.rotation) * Rotation.from_rotvec(perf.neck_pose)
        assert np.degrees(head.magnitude()).max() < 3.0
        assert np.linalg.norm(perf.translation, axis=1).max() < 0.005
        np.testing.assert_array_equal(perf.eyes_pose[:, :3], perf.eyes_pose[:, 3:])
        gaze_deg = np.degrees(np.linalg.norm(perf.eyes_pose[:, :3], axis=1))
        assert gaze_deg.max() < 6.0 and np.ptp(gaze_deg) > 0.1
        assert np.degrees(np.abs(np.diff(perf.rotation, axis=0))).max() < 0.2


def test_blinks_have_human_rhythm() -> None:
    utterance = synthesize(prompt_by_id("SA1").text)
    perf = animate(utterance, fps=1000.0, idle_after_s=30.0, seed=3)
    closure = perf.expr[:, Expr.BLINK_LEFT]
    np.testing.assert_array_equal(closure, perf.expr[:, Expr.BLINK_RIGHT])
    closed = closure > 0.0
    onsets = np.flatnonzero(closed[1:] & ~closed[:-1]) + 1
    offsets = np.flatnonzero(closed[:-1] & ~closed[1:]) + 1
    assert len(onsets) >= 5 and len(onsets) == len(offsets)
    durations_s = (offsets - onsets) / perf.fps
    intervals_s = np.diff(onsets) / perf.fps
    assert durations_s.min() >= 0.145 and durations_s.max() <= 0.25
    assert intervals_s.min() >= 2.0 and intervals_s.max() <= 6.0
    assert closure.max() == pytest.approx(1.0, abs=1e-3)


def test_brow_raises_sit_on_stressed_words() -> None:
    utterance = synthesize(prompt_by_id("SI288").text)
    raised = 0
    for seed in range(10):
        perf = animate(utterance, seed=seed)
        brow = perf.expr[:, Expr.BROW_RAISE]
        if brow.max() == 0.0:
            continue
        raised += 1
        assert 0.3 <= brow.max() <= 0.7
        peak_s = perf.frame_times_s[np.argmax(brow)] - perf.speech_offset_s
        stressed = [
            w
            for w in utterance.words
            if w.start_s - 0.2 <= peak_s <= w.end_s + 0.2
            and any(
                is_primary_stressed(p.phone) and w.start_s <= p.start_s < w.end_s
                for p in utterance.phones
            )
        ]
        assert stressed, f"seed {seed}: brow peak at {peak_s:.2f} s is on no stressed word"
    assert 1 <= raised <= 9


def test_smile_comes_after_the_last_word(takes) -> None:
    for utterance, perf in takes[:3]:
        _, last_s = _spoken_span_s(utterance, perf)
        smile = perf.expr[:, Expr.SMILE]
        assert smile[perf.frame_times_s <= last_s].max() == 0.0
        assert 0.15 < smile[-1] < 0.4


def _energy_at_frames(utterance: Utterance, perf: Performance) -> np.ndarray:
    """(T,) RMS of the take's audio over one frame period centred on each exposure."""
    rate = utterance.sample_rate
    lead = np.zeros(round(perf.speech_offset_s * rate), np.float32)
    tail = np.zeros(round(perf.duration_s * rate) - lead.size - utterance.samples.size, np.float32)
    audio = np.concatenate([lead, utterance.samples, tail])
    half = round(rate / perf.fps / 2)
    centres = np.round(perf.frame_times_s * rate).astype(int)
    return np.array(
        [np.sqrt(np.mean(audio[max(c - half, 0) : c + half] ** 2)) for c in centres]
    )


def test_mouth_opening_follows_the_audio_energy(takes) -> None:
    opening, energy, speech_r = [], [], []
    for utterance, perf in takes[:5]:
        o, e = mouth_opening(perf), _energy_at_frames(utterance, perf)
        first_s, last_s = _spoken_span_s(utterance, perf)
        speaking = (perf.frame_times_s >= first_s) & (perf.frame_times_s <= last_s)
        speech_r.append(np.corrcoef(o[speaking], e[speaking])[0, 1])
        opening.append(o)
        energy.append(e)
    r = np.corrcoef(np.concatenate(opening), np.concatenate(energy))[0, 1]
    logger.info("mouth opening vs audio RMS: r %.3f (all frames), %s (speech only)", r, speech_r)
    assert r > 0.3


@pytest.mark.parametrize(
    "kwargs",
    [
        {"fps": 0.0},
        {"fps": math.nan},
        {"idle_before_s": -0.1},
        {"idle_after_s": math.inf},
        {"seed": -1},
        {"seed": 1.5},
    ],
)
def test_bad_arguments_are_refused(takes, kwargs) -> None:
    with pytest.raises(MotionInputError):
        animate(takes[0][0], **kwargs)
