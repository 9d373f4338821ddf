"""Alignment beyond the rig's voice, and the aligners' real-time factor.

The sweep: espeak-ng voices and variants x rates x noise (clean, white and reverberant room
noise at 30 / 20 / 10 dB SNR), each take with a short or a long lead-in and tail, at 16 or
48 kHz, one prompt per condition (cycling through the corpus); plus mismatched takes (another
sentence, words dropped, words inserted) per voice and rate. Reported per noise condition,
per voice and per rate: takes, aligned (none raised), word onset error median / p95 / max
(ms, against espeak's own schedule), mismatch recall and false-alarm rate. Determinism: a
subset is aligned again in reverse order in the same process and compared exactly.
The goal (issue 23) holds for 20 dB SNR or better; 10 dB is reported only.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from capture.align.config import AlignConfig
from capture.align.take import align_text
from capture.prompts import load_prompts, prompt_by_id
from gsdata.media.tts import synthesize
from synth.speech_takes import Condition, SpeechTake, make_take

PROMPTS = ("SA1", "SA2", "SI263", "SX3")
VOICES = ("en-us", "en", "en-gb-x-rp", "en+f3", "en+m7", "en-us+m3")
RATES = (120, 180, 240)
NOISES = (("none", 30.0), ("white", 30.0), ("white", 20.0), ("room", 20.0), ("white", 10.0), ("room", 10.0))
MISMATCHES = ("other-sentence", "dropped", "inserted")
GOAL_SNR_DB = 20.0


@dataclass
class Outcome:
    take: SpeechTake
    raised: str
    flagged: bool
    errors_ms: list[float]
    words: tuple[tuple[str, float, float], ...]
    score: float = float("inf")
    reason: str = ""


def _align(take: SpeechTake) -> Outcome:
    try:
        r = align_text(take.samples, take.sample_rate, take.prompt_text, AlignConfig())
    except Exception as exc:
        return Outcome(take, f"{type(exc).__name__}: {exc}", True, [], ())
    words = tuple((w.label, w.start_s, w.end_s) for w in r.alignment.words) if r.alignment else ()
    errors = [(words[k][1] - t) * 1000.0 for k, t in take.onsets] if words else []
    return Outcome(take, "", r.verdict.flagged, errors, words, r.verdict.score, r.verdict.reason)


def _takes() -> tuple[list[SpeechTake], list[SpeechTake]]:
    texts = [p.text for p in load_prompts() if len(p.words) >= 6][:200]
    good, bad, i = [], [], 0
    for voice in VOICES:
        for rate in RATES:
            for noise, snr in NOISES:
                short = i % 2 == 0
                c = Condition(voice, rate, 0.05 if short else 1.5, 0.15 if i % 3 else 0.6, noise, snr,
                              sample_rate=48000 if i % 4 == 1 else 16000)
                good.append(make_take(texts[(7 * i) % len(texts)], c))
                i += 1
            for k, kind in enumerate(MISMATCHES):
                c = Condition(voice, rate, 0.3, 0.3, "white", 20.0)
                prompt = texts[(11 * i + k) % len(texts)]
                bad.append(make_take(prompt, c, kind, other_text=texts[(13 * i + k + 5) % len(texts)]))
            i += 1
    return good, bad


def _summary(outcomes: list[Outcome]) -> dict:
    good = [o for o in outcomes if o.take.mismatch == "none"]
    bad = [o for o in outcomes if o.take.mismatch != "none"]
    err = np.abs([e for o in good for e in o.errors_ms])
    out: dict = {"takes": len(outcomes), "aligned": sum(not o.raised and bool(o.words) for o in outcomes),
                 "raised": sum(bool(o.raised) for o in outcomes)}
    if err.size:
        out |= {"onset_ms_median": round(float(np.median(err)), 1),
                "onset_ms_p95": round(float(np.percentile(err, 95)), 1),
                "onset_ms_max": round(float(err.max()), 1), "words": int(err.size)}
    if bad:
        out["mismatch_recall"] = round(sum(o.flagged for o in bad) / len(bad), 3)
        out["mismatch_score_min"] = round(min(o.score for o in bad), 3)
    if good:
        out["false_alarm_rate"] = round(sum(o.flagged for o in good) / len(good), 3)
        out["correct_score_max"] = round(max(o.score for o in good), 3)
    return out


def _grouped(outcomes: list[Outcome], key) -> dict:
    groups: dict[str, list[Outcome]] = {}
    for o in outcomes:
        groups.setdefault(key(o.take.condition), []).append(o)
    return {name: _summary(items) for name, items in groups.items()}


def _noise_name(c: Condition) -> str:
    return "clean" if c.noise == "none" else f"{c.noise}-{c.snr_db:g}dB"


def _sweep() -> dict:
    good, bad = _takes()
    started = time.perf_counter()
    outcomes = [_align(t) for t in good + bad]
    seconds = time.perf_counter() - started
    subset = outcomes[:: max(1, len(outcomes) // 12)]
    again = [_align(o.take) for o in reversed(subset)][::-1]
    identical = sum(a.words == o.words and a.flagged == o.flagged for a, o in zip(again, subset))
    goal = [o for o in outcomes if o.take.condition.noise == "none" or o.take.condition.snr_db >= GOAL_SNR_DB]
    failures = [f"{o.take.condition.name} {o.take.mismatch}: {o.raised or o.reason or 'missed'} ({o.score:.2f})"
                for o in outcomes if o.raised or o.flagged != (o.take.mismatch != "none")]
    return {
        "goal_snr_20db_or_better": _summary(goal),
        "all": _summary(outcomes),
        "by_noise": _grouped(outcomes, _noise_name),
        "by_voice": _grouped(goal, lambda c: c.voice),
        "by_rate_wpm": _grouped(goal, lambda c: str(c.rate_wpm)),
        "by_sample_rate": _grouped(goal, lambda c: str(c.sample_rate)),
        "by_lead_s": _grouped(goal, lambda c: f"{c.lead_s:g}"),
        "deterministic": {"realigned": len(subset), "identical": identical},
        "wrong_verdicts": failures[:30],
        "sweep_seconds": round(seconds, 1),
    }


def _real_time_factor() -> dict:
    audio = []
    for pid in PROMPTS:
        u = synthesize(prompt_by_id(pid).text, sample_rate=16000)
        audio.append(np.concatenate([np.zeros(8000, np.float32), u.samples, np.zeros(8000, np.float32)]))
    seconds = sum(a.size for a in audio) / 16000
    align_text(audio[0], 16000, prompt_by_id(PROMPTS[0]).text, AlignConfig())  # loads the models
    out: dict = {"audio_s": round(seconds, 3)}
    for method in ("pocketsphinx", "dtw", "auto"):
        start = time.perf_counter()
        for pid, samples in zip(PROMPTS, audio):
            align_text(samples, 16000, prompt_by_id(pid).text, AlignConfig(method=method))
        out[f"align_rtf_{method}"] = round((time.perf_counter() - start) / seconds, 4)
    return out


def main() -> dict:
    return _real_time_factor() | {"conditions": _sweep()}
