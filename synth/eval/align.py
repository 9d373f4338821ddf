"""`gsdata eval --stage align`: word and phone onsets against espeak-ng's own timings,
mismatch detection against the injected mismatched takes, and the splitter's boundaries on a
continuous recording made from the takes (one read twice, one skipped).

espeak-ng reports some function words as one word unit ("on the"); an onset is compared
where a truth unit starts: at the aligned word of the unit's first token. Phones are compared
within a word whose espeak phone count equals the aligned one (the phone sets differ).
Truth times are video seconds; the take's true sync maps them to the audio clock.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from capture.align.splitting import split_recording
from capture.align.steps import read_speech
from capture.ingest.source import source_of
from capture.prompts import normalise_words, prompt_by_id
from gsdata import schema
from gsdata.layout import Layout
from gsdata.step import ItemFilter
from synth.truth import TruthLayout


def _audio_time(t_video: float, sync: dict) -> float:
    return sync["offset_s"] + t_video * (1.0 + sync["drift_ppm"] * 1e-6)


def onset_errors(truth: dict, sync: dict, alignment: dict) -> tuple[list[float], list[float]]:
    """(word, phone) onset errors in ms of one take (aligned minus true)."""
    words = alignment["words"]
    word_err: list[float] = []
    phone_err: list[float] = []
    k = 0
    truth_phones = [p for p in truth["phones"] if not p["pause"]]
    for unit in truth["words"]:
        tokens = normalise_words(unit["word"])
        if not tokens or k + len(tokens) > len(words):
            break
        aligned = words[k]
        word_err.append((aligned["start_s"] - _audio_time(unit["start_s"], sync)) * 1000.0)
        if len(tokens) == 1:
            mine = [p for p in alignment["phones"]
                    if aligned["start_s"] - 1e-6 <= p["start_s"] < aligned["end_s"] - 1e-6]
            theirs = [p for p in truth_phones if unit["start_s"] - 1e-6 <= p["start_s"] < unit["end_s"] - 1e-6]
            if mine and len(mine) == len(theirs):
                phone_err += [(m["start_s"] - _audio_time(t["start_s"], sync)) * 1000.0 for m, t in zip(mine, theirs)]
        k += len(tokens)
    return word_err, phone_err


def _split_boundaries(layout: Layout, truth: TruthLayout, takes: list[tuple[str, str, str]]) -> float:
    """Largest boundary error (ms) of the splitter on the takes' speech read as one recording:
    take 1, take 1 again, then takes 3.. (take 2 skipped)."""

    if len(takes) < 2:
        return float("nan")
    order = [takes[0], takes[0], *takes[2:]] if len(takes) >= 3 else [takes[0], takes[0], takes[1]]
    pieces, bounds, at = [], [], 0.0
    rate = 16000
    for take, subject, sequence in order:
        samples, rate = read_speech(layout.audio_speech(subject, sequence))
        t = json.loads(truth.timings(take).read_text())
        sync = json.loads(truth.sync(take).read_text())
        spoken = [w for w in t["words"]]
        bounds.append((at + _audio_time(spoken[0]["start_s"], sync), at + _audio_time(spoken[-1]["end_s"], sync)))
        pieces.append(samples)
        at += samples.size / rate
    prompts = [prompt_by_id(json.loads(truth.timings(take).read_text())["spoken_id"]) for take, _, _ in takes]
    found = split_recording(np.concatenate(pieces), rate, prompts)
    matched = [p for p in found if p.prompt_id is not None]
    if len(matched) != len(order):
        return float("inf")
    errors = [max(abs(p.start_s - a), abs(p.end_s - b)) for p, (a, b) in zip(matched, bounds)]
    return 1000.0 * max(errors)


def evaluate(layout: Layout, gt: Path, flt: ItemFilter) -> dict[str, float | bool]:
    truth = TruthLayout(Path(gt))
    faults = json.loads(truth.faults.read_text())["faults"]
    mismatched = {f["take"] for f in faults if f["fault"] == "mismatched-take"}
    word_err: list[float] = []
    phone_err: list[float] = []
    flagged: dict[str, bool] = {}
    methods: list[str] = []
    good_takes: list[tuple[str, str, str]] = []
    for subject in layout.subjects():
        if flt.subjects and subject not in flt.subjects or not layout.ingest_source(subject).exists():
            continue
        for take in source_of(layout, subject).takes_of("sequence"):
            path = layout.alignment_file(subject, take.sequence)
            if (flt.sequences and take.sequence not in flt.sequences) or not path.exists():
                continue
            alignment = schema.read(path, "alignment")
            flagged[take.take] = alignment["mismatch"]["flagged"]
            methods.append(alignment["method"])
            if take.take in mismatched:
                continue
            good_takes.append((take.take, subject, take.sequence))
            w, p = onset_errors(json.loads(truth.timings(take.take).read_text()),
                                json.loads(truth.sync(take.take).read_text()), alignment)
            word_err += w
            phone_err += p
    injected = [t for t in flagged if t in mismatched]
    clean = [t for t in flagged if t not in mismatched]
    abs_w, abs_p = np.abs(word_err), np.abs(phone_err)
    nan = float("nan")
    return {
        "word_onset_err_ms_median": float(np.median(abs_w)) if abs_w.size else nan,
        "word_onset_err_ms_p95": float(np.percentile(abs_w, 95)) if abs_w.size else nan,
        "words_compared": int(abs_w.size),
        "phone_onset_err_ms_median": float(np.median(abs_p)) if abs_p.size else nan,
        "phones_compared": int(abs_p.size),
        "mismatch_injected": len(injected),
        "mismatch_recall": sum(flagged[t] for t in injected) / len(injected) if injected else nan,
        "mismatch_false_rate": sum(flagged[t] for t in clean) / len(clean) if clean else nan,
        "pocketsphinx_fraction": methods.count("pocketsphinx") / len(methods) if methods else nan,
        "split_boundary_err_ms_max": _split_boundaries(layout, truth, good_takes),
    }
