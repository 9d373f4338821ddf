"""`gsdata eval --stage ingest`: sync and fault detection against the synthetic rig's truth."""

from __future__ import annotations

import json
from pathlib import Path

from capture.ingest.source import source_of
from gsdata.layout import Layout
from gsdata.records.sequence import read_sequence_meta
from gsdata.step import ItemFilter
from synth.truth import TruthLayout


def evaluate(layout: Layout, gt: Path, flt: ItemFilter) -> dict[str, float | bool]:
    truth = TruthLayout(Path(gt))
    faults = json.loads(truth.faults.read_text())["faults"]
    subjects = [s for s in layout.subjects() if layout.ingest_source(s).exists()
                and (not flt.subjects or s in flt.subjects)]
    take_to_seq: dict[str, tuple[str, str]] = {}
    missing_reported: set[str] = set()
    for subject in subjects:
        source = source_of(layout, subject)
        missing_reported |= set(source.missing_cameras)
        for take in source.takes_of("sequence"):
            take_to_seq[take.take] = (subject, take.sequence)

    issues: dict[tuple[str, str, int], str] = {}
    offset_err, drift_err = 0.0, 0.0
    sample_rate = 48000
    for take, (subject, sequence) in take_to_seq.items():
        meta = read_sequence_meta(layout, subject, sequence)
        for serial, frames in meta.frames.items():
            for issue in frames.issues:
                issues[(take, serial, issue.frame)] = issue.kind
        sync = json.loads(truth.sync(take).read_text())
        sample_rate = sync["sample_rate"]
        offset_err = max(offset_err, abs(meta.sync.offset_s - sync["offset_s"]))
        drift_err = max(drift_err, abs(meta.sync.drift_ppm - sync["drift_ppm"]))

    drops = {(f["take"], f["camera"], f["frame"]) for f in faults if f["fault"] == "dropped-frame"
             and f["take"] in take_to_seq}
    found = {k for k, kind in issues.items() if kind == "dropped"}
    truncated = {(f["take"], f["camera"], f["frame"]) for f in faults if f["fault"] == "truncated-file"
                 and f["take"] in take_to_seq}
    missing = {f["camera"] for f in faults if f["fault"] == "missing-camera"}
    colour = {"colour_delta_e_before": float("nan"), "colour_delta_e_after": float("nan")}
    before, after = [], []
    for subject in subjects:
        path = layout.colour_calibration_file(subject)
        if path.exists():
            doc = json.loads(path.read_text())
            between = doc.get("delta_e_between_cameras", {})
            if between.get("before") is not None:
                before.append(between["before"])
                after.append(between["after"])
    if before:
        colour = {"colour_delta_e_before": sum(before) / len(before), "colour_delta_e_after": sum(after) / len(after)}
    return {
        "drops_injected": len(drops),
        "drops_found": len(drops & found),
        "drops_false": len(found - drops),
        "audio_offset_err_samples": offset_err * sample_rate,
        "drift_err_ppm": drift_err,
        "truncated_reported": all(issues.get(k) == "corrupt" for k in truncated) if truncated else True,
        "truncated_injected": len(truncated),
        "missing_camera_reported": missing <= missing_reported if missing else True,
        **colour,
    }
