"""Alignment beyond the rig's voice, and the aligners' real-time factor.

The sweep: espeak-ng voices and variants x rates x noise (clean, white and reverberant room
noise at 30 / 20 / 10 dB SNR), each take with a short or a long lead-in and tail, at 16 or
48 kHz, one prompt per condition (cycling through the corpus); plus mismatched takes (another
sentence, words dropped, words inserted) per voice and rate. Reported per noise condition,
per voice and per rate: takes, aligned (none raised), word onset error median / p95 / max
(ms, against espeak's own schedule), mismatch recall and false-alarm rate. Determinism: a
subset is aligned again in reverse order in the same process and compared exactly.
The goal (issue 23) holds for 20 dB SNR or better; 10 dB is reported only.

Onset errors are also grouped by word kind (where the word stands: first, after a pause of
50 ms or more in espeak's schedule, or inside continuous speech; and the class of its first
phone), and the worst errors are listed, to show which words carry the tail.

``python -m benchmarks.bench_align --quick`` keeps every voice, rate, noise, pad, sample
rate and mismatch kind but a third of the takes (for iterating; the figures to report come
from the full sweep).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from capture.align.config import AlignConfig
from capture.align.lexicon import pronunciation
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
PAUSE_S = 0.05
"""A word whose unit follows at least this much silence counts as after a pause."""
PHONE_CLASSES = {**dict.fromkeys("P B T D K G CH JH".split(), "stop"), **dict.fromkeys("M N NG".split(), "nasal"),
                 **dict.fromkeys("F V TH DH S Z SH ZH HH".split(), "fricative"),
                 **dict.fromkeys("L R W Y".split(), "approximant")}


@dataclass
class Outcome:
    take: SpeechTake
    raised: str
    flagged: bool
    errors_ms: list[float]
    words: tuple[tuple[str, float, float], ...]
    score: float = float("inf")
    reason: str = ""
    kinds: list[str] = field(default_factory=list)
    """Per onset error: where the word stands and the class of its first phone."""
    statistics: dict = field(default_factory=dict)
    method: str = ""


def word_kind(label: str, index: int, pause_before_s: float) -> str:
    """``first`` / ``after-pause`` / ``continuous``, then the class of the word's first phone."""
    where = "first" if index == 0 else "after-pause" if pause_before_s >= PAUSE_S else "continuous"
    first = pronunciation(label)[:1]
    return f"{where}/{PHONE_CLASSES.get(first[0], 'vowel') if first else 'unknown'}"


def _align(take: SpeechTake) -> Outcome:
    try:
        r = align_text(take.samples, take.sample_rate, take.prompt_text, AlignConfig())
    except Exception as exc:
        return Outcome(take, f"{type(exc).__name__}: {exc}", True, [], ())
    words = tuple((w.label, w.start_s, w.end_s) for w in r.alignment.words) if r.alignment else ()
    errors = [(words[k][1] - t) * 1000.0 for k, t in take.onsets] if words else []
    kinds = [word_kind(words[k][0], n, pause) for n, ((k, _), pause) in enumerate(zip(take.onsets, take.pauses_before))]
    return Outcome(take, "", r.verdict.flagged, errors, words, r.verdict.score, r.verdict.reason,
                   kinds if words else [], r.verdict.statistics, r.alignment.method if r.alignment else "none")


def _takes(quick: bool = False) -> tuple[list[SpeechTake], list[SpeechTake]]:
    """The sweep's correct and mismatched takes; ``quick`` keeps, per voice and rate, two of
    the six noise conditions and one mismatch kind, in turn, so each still occurs."""
    texts = [p.text for p in load_prompts() if len(p.words) >= 6][:200]
    good, bad, i = [], [], 0
    for v, voice in enumerate(VOICES):
        for r, rate in enumerate(RATES):
            for n, (noise, snr) in enumerate(NOISES):
                short = i % 2 == 0
                c = Condition(voice, rate, 0.05 if short else 1.5, 0.15 if i % 3 else 0.6, noise, snr,
                              sample_rate=48000 if i % 4 == 1 else 16000)
                if not quick or (v + r + n) % 3 == 0:
                    good.append(make_take(texts[(7 * i) % len(texts)], c))
                i += 1
            for k, kind in enumerate(MISMATCHES):
                c = Condition(voice, rate, 0.3, 0.3, "white", 20.0)
                prompt = texts[(11 * i + k) % len(texts)]
                if not quick or (v + r + k) % 3 == 0:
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


def _by_word_kind(outcomes: list[Outcome]) -> dict:
    errors: dict[str, list[float]] = {}
    for o in outcomes:
        for kind, e in zip(o.kinds, o.errors_ms):
            errors.setdefault(kind, []).append(e)
    return {kind: {"words": len(e), "median_ms": round(float(np.median(e)), 1),
                   "p95_abs_ms": round(float(np.percentile(np.abs(e), 95)), 1),
                   "over_40ms": int(np.sum(np.abs(e) >= 40.0))} for kind, e in sorted(errors.items())}


def _worst(outcomes: list[Outcome], n: int = 25) -> list[str]:
    rows = [(abs(e), f"{e:+.0f} ms {o.take.condition.name} {o.words[k][0]!r} ({kind}) in {o.take.prompt_text[:40]!r}")
            for o in outcomes for (k, _), e, kind in zip(o.take.onsets, o.errors_ms, o.kinds)]
    return [text for _, text in sorted(rows, key=lambda r: -r[0])[:n]]


def _noise_name(c: Condition) -> str:
    return "clean" if c.noise == "none" else f"{c.noise}-{c.snr_db:g}dB"


def _sweep(quick: bool = False) -> dict:
    good, bad = _takes(quick)
    started = time.perf_counter()
    outcomes = [_align(t) for t in good + bad]
    seconds = time.perf_counter() - started
    subset = outcomes[:: max(1, len(outcomes) // 12)]
    again = [_align(o.take) for o in reversed(subset)][::-1]
    identical = sum(a.words == o.words and a.flagged == o.flagged for a, o in zip(again, subset))
    goal = [o for o in outcomes if o.take.condition.noise == "none" or o.take.condition.snr_db >= GOAL_SNR_DB]
    failures = [f"{o.take.condition.name} {o.take.mismatch} {o.method}: {o.raised or o.reason or 'missed'} "
                f"({o.score:.2f}; {', '.join(f'{k} {v:.2f}' for k, v in o.statistics.items())})"
                for o in outcomes if o.raised or o.flagged != (o.take.mismatch != "none")]
    return {
        "goal_snr_20db_or_better": _summary(goal),
        "all": _summary(outcomes),
        "by_noise": _grouped(outcomes, _noise_name),
        "by_voice": _grouped(goal, lambda c: c.voice),
        "by_rate_wpm": _grouped(goal, lambda c: str(c.rate_wpm)),
        "by_sample_rate": _grouped(goal, lambda c: str(c.sample_rate)),
        "by_lead_s": _grouped(goal, lambda c: f"{c.lead_s:g}"),
        "by_word_kind": _by_word_kind(goal),
        "worst_onsets": _worst(goal),
        "deterministic": {"realigned": len(subset), "identical": identical},
        "wrong_verdicts": failures[:60],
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


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_align")
    parser.add_argument("--quick", action="store_true", help="a third of the takes, every condition kept")
    args = parser.parse_args([] if argv is None else argv)
    return _real_time_factor() | {"quick": args.quick, "conditions": _sweep(args.quick)}


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:]), indent=2))
