"""The synthetic speaker's performance: FLAME parameter trajectories for one spoken take.

Timeline of a take: its audio starts at time 0 with ``idle_before_s`` of silence, then the
utterance (all its timings shifted by ``speech_offset_s = idle_before_s``), then
``idle_after_s`` of silence. Frame ``i`` is the camera exposure centred at ``i / fps`` on that
clock, so frame 0 is exposed at the first audio sample; the take has
``ceil(duration_s * fps)`` frames, the last one exposed before the audio ends. Every
trajectory is a continuous function of time sampled at those exposure centres.

Speech: each phone becomes one segment per viseme (diphthongs split their interval), pauses
of at least ``MIN_PAUSE_S`` and the idle stretches become rest segments. The mouth pose
(jaw opening and lip expressions) is the Cohen-Massaro blend of the segment targets: a
segment's dominance is its ``dominance`` inside its interval and decays as
``exp(-distance / reach_s)`` outside it; the pose is the dominance-weighted mean of targets.
Lip consonants have a high dominance and a short reach, so they close or tuck the lips even
between open vowels, while tongue consonants take their neighbours' shape.

Around the speech, seeded by ``seed`` (one independent random stream per behaviour): blinks
of both eyes at random intervals, smooth small head motion (global rotation, neck and
translation), small saccades of both eyes, occasional brow raises on stressed words, and a
light smile after the last word.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from gsdata.media.tts import Utterance
from synth.expressions import JAW_OPEN_MAX_RAD, N_EXPR, Expr
from synth.visemes import TARGETS, Viseme, is_primary_stressed, visemes_of

MIN_PAUSE_S = 0.040
"""Shorter pause phones (espeak's word-boundary markers, 0-8 ms) are not rests."""

BLINK_INTERVAL_S = (2.0, 6.0)
"""Range of the time between the starts of two blinks."""
BLINK_DURATION_S = (0.150, 0.250)
"""Range of a blink's duration, lid closing (40 %) then opening (60 %)."""
FIRST_BLINK_S = (0.2, 2.5)
"""Range of the first blink's start, so takes longer than a few seconds always blink."""

HEAD_ROTATION_AMPLITUDE_DEG = (1.4, 1.4, 0.7)
"""Bound of the global rotation's axis-angle components (pitch, yaw, roll)."""
NECK_AMPLITUDE_DEG = (0.5, 0.5, 0.25)
"""Bound of the neck pose's components; with the global rotation under 3 degrees in all."""
HEAD_TRANSLATION_AMPLITUDE_M = (0.0025, 0.002, 0.0025)
"""Bound of the translation components; their norm stays under 5 mm."""
HEAD_MOTION_HZ = (0.05, 0.6)
"""Frequency range of the sinusoids summed into the head motion."""

GAZE_SD_DEG = (1.5, 2.5)
"""Spread of the fixation targets (pitch, yaw); clipped at twice that."""
FIXATION_S = (0.4, 2.0)
"""Range of the time between saccades."""

BROW_RAISE_PROBABILITY = 0.25
"""Chance that a word carrying a primary stress raises the brows."""
BROW_RAISE_GAP_S = 1.5
"""Least time between the end of one brow raise and the start of the next."""
BROW_RAISE_WEIGHT = (0.3, 0.7)
BROW_RISE_S = 0.15
BROW_FALL_S = 0.35

SMILE_WEIGHT = (0.2, 0.35)
"""Range of the smile's final weight after the last word."""
SMILE_DELAY_S = 0.1
SMILE_RISE_S = 0.5


class MotionInputError(ValueError):
    """An argument of ``animate`` is out of range."""


@dataclass(frozen=True, eq=False)
class Performance:
    """Per-frame FLAME parameters of one take, in the GaussianAvatars / VHAP names and shapes.

    Rotations are axis-angle in radians; ``jaw_pose[:, 0]`` is the jaw pitch (positive
    opens, ``JAW_OPEN_MAX_RAD`` fully open); ``eyes_pose`` is left eye then right eye;
    ``translation`` (metres) is the offset from the head's rest placement. All per-frame
    arrays are float32 except ``frame_times_s`` (float64, seconds from the audio start).
    """

    fps: float
    frame_times_s: np.ndarray
    """(T,) exposure centre of each frame."""
    speech_offset_s: float
    """Time of the utterance's first sample in the take's audio."""
    duration_s: float
    """Length of the take's audio: idle, utterance, idle."""
    jaw_pose: np.ndarray
    """(T, 3)"""
    expr: np.ndarray
    """(T, N_EXPR), columns in ``Expr`` order."""
    rotation: np.ndarray
    """(T, 3) global head rotation."""
    neck_pose: np.ndarray
    """(T, 3)"""
    eyes_pose: np.ndarray
    """(T, 6)"""
    translation: np.ndarray
    """(T, 3)"""

    def __post_init__(self) -> None:
        n = self.frame_times_s.shape[0]
        shapes = {
            "jaw_pose": (n, 3),
            "expr": (n, N_EXPR),
            "rotation": (n, 3),
            "neck_pose": (n, 3),
            "eyes_pose": (n, 6),
            "translation": (n, 3),
        }
        for name, shape in shapes.items():
            array = getattr(self, name)
            if array.shape != shape or array.dtype != np.float32:
                raise ValueError(
                    f"Performance.{name}: expected float32 {shape}, got {array.dtype} {array.shape}"
                )

    @property
    def n_frames(self) -> int:
        return self.frame_times_s.shape[0]

    @property
    def jaw_open(self) -> np.ndarray:
        """(T,) jaw opening as a fraction of ``JAW_OPEN_MAX_RAD``."""
        return self.jaw_pose[:, 0] / np.float32(JAW_OPEN_MAX_RAD)


@dataclass(frozen=True, eq=False)
class Segments:
    """Coarticulation segments on the take's clock: S intervals with their viseme targets."""

    start_s: np.ndarray
    """(S,)"""
    end_s: np.ndarray
    """(S,)"""
    pose: np.ndarray
    """(S, 1 + N_EXPR) jaw fraction then expression weights, see ``VisemeTarget.pose``."""
    dominance: np.ndarray
    """(S,)"""
    reach_s: np.ndarray
    """(S,)"""


def speech_segments(utterance: Utterance, offset_s: float, take_end_s: float) -> Segments:
    """Segments of the utterance placed at ``offset_s``, with rest before and after it.

    A phone of k visemes is cut into k equal consecutive intervals.
    """
    intervals: list[tuple[float, float, Viseme]] = []
    speech_end_s = offset_s + utterance.duration_s
    if offset_s > 0.0:
        intervals.append((0.0, offset_s, Viseme.REST))
    for phone in utterance.phones:
        if phone.is_pause and phone.end_s - phone.start_s < MIN_PAUSE_S:
            continue
        visemes = visemes_of(phone.phone)
        edges = np.linspace(phone.start_s, phone.end_s, len(visemes) + 1) + offset_s
        intervals.extend(zip(edges[:-1], edges[1:], visemes, strict=True))
    if take_end_s > speech_end_s:
        intervals.append((speech_end_s, take_end_s, Viseme.REST))
    targets = [TARGETS[viseme] for _, _, viseme in intervals]
    return Segments(
        start_s=np.array([start for start, _, _ in intervals]),
        end_s=np.array([end for _, end, _ in intervals]),
        pose=np.stack([target.pose() for target in targets]),
        dominance=np.array([target.dominance for target in targets]),
        reach_s=np.array([target.reach_s for target in targets]),
    )


def blend(segments: Segments, times_s: np.ndarray) -> np.ndarray:
    """(T,) times -> (T, 1 + N_EXPR) dominance-weighted mean of the segment targets."""
    t = times_s[:, None]
    distance = np.maximum(np.maximum(segments.start_s - t, t - segments.end_s), 0.0)
    # Subtracting each time's largest exponent keeps its largest weight at 1: no underflow
    # however far a time lies from every segment.
    exponent = np.log(segments.dominance) - distance / segments.reach_s
    weights = np.exp(exponent - exponent.max(axis=1, keepdims=True))
    return (weights @ segments.pose) / weights.sum(axis=1, keepdims=True)


def smoothstep(x: np.ndarray) -> np.ndarray:
    """Raised-cosine ramp: 0 for x <= 0, 1 for x >= 1, smooth in between; any shape."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(x, 0.0, 1.0))


def pulse(
    times_s: np.ndarray, start_s: float, rise_s: float, hold_end_s: float, fall_s: float
) -> np.ndarray:
    """(T,) 0 before ``start_s``, ramps to 1, holds until ``hold_end_s``, ramps back to 0."""
    rising = smoothstep((times_s - start_s) / rise_s)
    falling = 1.0 - smoothstep((times_s - hold_end_s) / fall_s)
    return np.minimum(rising, falling)


def blinks(rng: np.random.Generator, times_s: np.ndarray, duration_s: float) -> np.ndarray:
    """(T,) eyelid closure in [0, 1] of both eyes."""
    closure = np.zeros_like(times_s)
    start = rng.uniform(*FIRST_BLINK_S)
    while start < duration_s:
        length = rng.uniform(*BLINK_DURATION_S)
        closing = 0.4 * length
        shape = pulse(times_s, start, closing, start + closing, length - closing)
        closure = np.maximum(closure, shape)
        start += rng.uniform(*BLINK_INTERVAL_S)
    return closure


def smooth_noise(
    rng: np.random.Generator, times_s: np.ndarray, amplitude: tuple[float, ...]
) -> np.ndarray:
    """(T,) -> (T, len(amplitude)) sums of three random sinusoids, |column k| <= amplitude[k].

    The amplitudes of a column's sinusoids sum to between half and all of its bound.
    """
    columns = []
    for bound in amplitude:
        freq = rng.uniform(*HEAD_MOTION_HZ, size=3)
        phase = rng.uniform(0.0, 2.0 * np.pi, size=3)
        share = rng.dirichlet(np.ones(3)) * bound * rng.uniform(0.5, 1.0)
        waves = np.sin(2.0 * np.pi * freq * times_s[:, None] + phase)
        columns.append(waves @ share)
    return np.stack(columns, axis=1)


def saccades(rng: np.random.Generator, times_s: np.ndarray, duration_s: float) -> np.ndarray:
    """(T,) -> (T, 2) gaze pitch and yaw (radians) of both eyes: fixations joined by saccades.

    A saccade lasts 21 ms plus 2.2 ms per degree (the main sequence of human saccades).
    """
    sd = np.radians(GAZE_SD_DEG)

    def fixation() -> np.ndarray:
        return np.clip(rng.normal(0.0, sd), -2.0 * sd, 2.0 * sd)

    gaze = np.tile(fixation(), (times_s.shape[0], 1))
    current = gaze[0].copy()
    start = rng.uniform(*FIXATION_S)
    while start < duration_s:
        target = fixation()
        length = 0.021 + 0.0022 * float(np.degrees(np.linalg.norm(target - current)))
        gaze += smoothstep((times_s - start) / length)[:, None] * (target - current)
        current = target
        start += rng.uniform(*FIXATION_S)
    return gaze


def brow_raises(
    rng: np.random.Generator, utterance: Utterance, offset_s: float, times_s: np.ndarray
) -> np.ndarray:
    """(T,) BROW_RAISE weight: some words with a primary stress raise the brows.

    A raise starts rising before the word, holds to the end of its stressed phone and falls.
    """
    weight = np.zeros_like(times_s)
    free_from_s = -math.inf
    for word in utterance.words:
        stressed = [
            p
            for p in utterance.phones
            if is_primary_stressed(p.phone) and word.start_s <= p.start_s < word.end_s
        ]
        draw = rng.uniform()
        amplitude = rng.uniform(*BROW_RAISE_WEIGHT)
        if not stressed or draw >= BROW_RAISE_PROBABILITY or word.start_s < free_from_s:
            continue
        start = offset_s + word.start_s - BROW_RISE_S
        hold_end = offset_s + stressed[0].end_s
        raise_ = amplitude * pulse(times_s, start, BROW_RISE_S, hold_end, BROW_FALL_S)
        weight = np.maximum(weight, raise_)
        free_from_s = stressed[0].end_s + BROW_FALL_S + BROW_RAISE_GAP_S
    return weight


def end_smile(rng: np.random.Generator, speech_end_s: float, times_s: np.ndarray) -> np.ndarray:
    """(T,) SMILE weight: a light smile that rises after the last word and stays."""
    amplitude = rng.uniform(*SMILE_WEIGHT)
    return amplitude * smoothstep((times_s - speech_end_s - SMILE_DELAY_S) / SMILE_RISE_S)


def _last_spoken_phone_end_s(utterance: Utterance) -> float:
    spoken = [p.end_s for p in utterance.phones if not p.is_pause]
    return max(spoken) if spoken else 0.0


def animate(
    utterance: Utterance,
    fps: float = 30.0,
    idle_before_s: float = 0.5,
    idle_after_s: float = 0.5,
    seed: int = 0,
) -> Performance:
    """The performance of one take speaking ``utterance`` (see the module doc for the clock)."""
    if not (math.isfinite(fps) and fps > 0.0):
        raise MotionInputError(f"animate: fps must be positive, got {fps}")
    for name, value in (("idle_before_s", idle_before_s), ("idle_after_s", idle_after_s)):
        if not (math.isfinite(value) and value >= 0.0):
            raise MotionInputError(f"animate: {name} must be >= 0 seconds, got {value}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise MotionInputError(f"animate: seed must be a non-negative integer, got {seed!r}")
    if not utterance.phones:
        raise MotionInputError(f"animate: utterance {utterance.text[:60]!r} has no phones")
    duration_s = idle_before_s + utterance.duration_s + idle_after_s
    times = np.arange(math.ceil(duration_s * fps)) / fps
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(7)]
    blink_rng, rotation_rng, neck_rng, translation_rng, gaze_rng, brow_rng, smile_rng = streams

    mouth = blend(speech_segments(utterance, idle_before_s, duration_s), times)
    jaw_pose = np.zeros((times.shape[0], 3))
    jaw_pose[:, 0] = mouth[:, 0] * JAW_OPEN_MAX_RAD
    expr = mouth[:, 1:].copy()
    closure = blinks(blink_rng, times, duration_s)
    expr[:, Expr.BLINK_LEFT] = closure
    expr[:, Expr.BLINK_RIGHT] = closure
    expr[:, Expr.BROW_RAISE] = brow_raises(brow_rng, utterance, idle_before_s, times)
    speech_end_s = idle_before_s + _last_spoken_phone_end_s(utterance)
    expr[:, Expr.SMILE] = end_smile(smile_rng, speech_end_s, times)

    gaze = saccades(gaze_rng, times, duration_s)
    eye = Rotation.from_euler("xy", gaze).as_rotvec()

    def f32(array: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(array, dtype=np.float32)

    return Performance(
        fps=fps,
        frame_times_s=times,
        speech_offset_s=idle_before_s,
        duration_s=duration_s,
        jaw_pose=f32(jaw_pose),
        expr=f32(expr),
        rotation=f32(smooth_noise(rotation_rng, times, _radians(HEAD_ROTATION_AMPLITUDE_DEG))),
        neck_pose=f32(smooth_noise(neck_rng, times, _radians(NECK_AMPLITUDE_DEG))),
        eyes_pose=f32(np.concatenate([eye, eye], axis=1)),
        translation=f32(smooth_noise(translation_rng, times, HEAD_TRANSLATION_AMPLITUDE_M)),
    )


def _radians(degrees: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(math.radians(d) for d in degrees)


def mouth_opening(perf: Performance) -> np.ndarray:
    """(T,) float32 how open the mouth looks: see `mouth_opening_from`."""
    return mouth_opening_from(perf.jaw_pose, perf.expr)


def mouth_opening_from(jaw_pose: np.ndarray, expr: np.ndarray) -> np.ndarray:
    """(T,) float32 from (T, 3) jaw poses and (T, N_EXPR) expressions:
    ``jaw + 0.5 LIPS_OPEN - LIPS_PRESS - 0.5 LOWER_LIP_TUCK``, floored at 0: about 1 for a
    wide-open vowel, 0 for closed or pressed lips (jaw as a fraction of JAW_OPEN_MAX_RAD).
    """
    opening = (
        jaw_pose[:, 0] / JAW_OPEN_MAX_RAD
        + 0.5 * expr[:, Expr.LIPS_OPEN]
        - expr[:, Expr.LIPS_PRESS]
        - 0.5 * expr[:, Expr.LOWER_LIP_TUCK]
    )
    return np.maximum(opening, 0.0).astype(np.float32)
