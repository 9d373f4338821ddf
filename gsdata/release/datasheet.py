"""DATASHEET.md: the Datasheets for Datasets questions answered from a release's metadata."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from gsdata.layout import Layout
from gsdata.records.sequence import read_sequence_meta
from gsdata.release.config import ReleaseConfig
from gsdata.rig import read_rig


@dataclass
class SubjectFacts:
    """What the datasheet says of one released subject."""

    subject: str
    sequences: int = 0
    frames: int = 0
    seconds: float = 0.0
    cameras: int = 0
    fps: set[float] = field(default_factory=set)
    sizes: set[tuple[int, int]] = field(default_factory=set)
    audio_rates: set[int] = field(default_factory=set)
    splits: dict[str, int] = field(default_factory=dict)
    defects: Counter = field(default_factory=Counter)
    flagged_takes: list[str] = field(default_factory=list)
    tracking_models: set[str] = field(default_factory=set)


def subject_facts(layout: Layout, subject: str) -> SubjectFacts:
    facts = SubjectFacts(subject)
    if layout.rig_file(subject).exists():
        facts.cameras = len(read_rig(layout.rig_file(subject)).cameras)
    for q in layout.sequences(subject):
        if not layout.sequence_meta(subject, q).exists():
            continue
        meta = read_sequence_meta(layout, subject, q)
        facts.sequences += 1
        facts.frames += meta.n_frames
        facts.seconds += meta.n_frames / meta.fps
        facts.fps.add(meta.fps)
        if meta.image_size:
            facts.sizes.add((meta.image_size.width, meta.image_size.height))
        if meta.audio.get("sample_rate"):
            facts.audio_rates.add(int(meta.audio["sample_rate"]))
        for frames in meta.frames.values():
            facts.defects.update(i.kind for i in frames.issues)
        if meta.flags:
            facts.flagged_takes.append(f"{q} ({', '.join(meta.flags)})")
        tracking = layout.tracking_manifest(subject, q)
        if tracking.exists():
            doc = json.loads(tracking.read_text())
            facts.tracking_models.add(str(doc.get("flame_version")))
            facts.defects["tracking-flagged-frame"] += len(doc.get("qa", {}).get("flagged_frames", ()))
    if layout.splits_file(subject).exists():
        doc = json.loads(layout.splits_file(subject).read_text())
        facts.splits = {k: len(doc.get(k, ())) for k in ("avatar", "train", "val", "test")}
    return facts


def _fmt(values: set[Any], none: str = "unknown") -> str:
    return ", ".join(str(v) for v in sorted(values)) or none


def datasheet(layout: Layout, config: ReleaseConfig, body: dict[str, Any]) -> str:
    """The datasheet of a release whose manifest body (archives, excluded, ...) is `body`."""
    facts = [subject_facts(layout, s) for s in body["subjects"]]
    size = sum(a["size"] for a in body["archives"])
    lines = [f"# Datasheet: {config.name} {body['version']}", "",
             f"Written by gsdata {body['gsdata_version']} from the dataset's metadata on {body['created']}.", "",
             "## Motivation", "", f"- Purpose: {config.describe.intended_uses}",
             f"- Maintained by {config.describe.maintainer}.", "",
             "## Composition", "",
             f"- Subjects: {len(facts)}; sequences: {sum(f.sequences for f in facts)}; "
             f"frames per camera: {sum(f.frames for f in facts)}; minutes per camera: "
             f"{sum(f.seconds for f in facts) / 60:.2f}.",
             f"- Parts: {', '.join(body['parts'])}.", "",
             "| subject | sequences | minutes per camera | cameras | resolution (full) | fps | audio Hz | "
             "splits (avatar/train/val/test) | tracking model |", "|---|---|---|---|---|---|---|---|---|"]
    for f in facts:
        splits = "/".join(str(f.splits.get(k, 0)) for k in ("avatar", "train", "val", "test")) if f.splits else "none"
        sizes = _fmt({f"{w}x{h}" for w, h in f.sizes})
        model = _fmt(f.tracking_models, "not tracked")
        lines.append(f"| {f.subject} | {f.sequences} | {f.seconds / 60:.2f} | {f.cameras} | {sizes} | {_fmt(f.fps)} "
                     f"| {_fmt(f.audio_rates)} (16000 speech channel) | {splits} | {model} |")
    lines += ["", "## Known defects", ""]
    defects = [f"- {f.subject}: " + ", ".join(f"{n} {k}" for k, n in sorted(f.defects.items()))
               for f in facts if f.defects]
    takes = [f"- {f.subject} flagged takes: {'; '.join(f.flagged_takes)}" for f in facts if f.flagged_takes]
    lines += defects + takes or ["- none recorded"]
    lines += [f"- Frame issues are listed one by one in manifest.json (dropped_frames: {len(body['dropped_frames'])})."]
    if any("synthetic" in f.tracking_models for f in facts):
        lines.append("- Tracking fitted the synthetic FLAME-format head model, not FLAME.")
    lines += ["", "## Collection process", "",
              "- A synchronised multi-camera rig with a microphone; the trigger pulse train is recorded on an audio "
              "channel and cross-checked with each camera's frame counter (per-frame validity in meta.json).", "",
              "## Preprocessing", "",
              "- Demosaic, colour correction in linear light, image pyramids (1, 1/2, 1/4), 16 kHz speech channel, "
              "prompt alignment, mattes, landmarks and FLAME tracking by gsdata; each file's producing step and code "
              "version is in manifest.json.", "",
              "## Consent and licence", ""]
    lines += [f"- {s}: {lic}" for s, lic in sorted(body["licences"].items())] or ["- no subject released"]
    lines += [f"- Left out: {e['subject']} ({', '.join(e['parts'])}): {e['reason']}" for e in body["excluded"]]
    lines += [f"- Removed since {body['previous']}: {r['path']} ({r['reason']})" for r in body["removed"]]
    lines += ["", "## Uses", "", f"- Intended: {config.describe.intended_uses}",
              f"- Out of scope: {config.describe.out_of_scope_uses}", "",
              "## Distribution", "",
              f"- {len(body['archives'])} archives, {size / 1e6:.1f} MB, POSIX tar (zstandard where it pays), "
              "byte-reproducible; every archive and member has a SHA-256 in manifest.json.",
              "- Check with `gsdata release verify DIR`; unpack with `gsdata release extract DIR --to ROOT`.", "",
              "## Maintenance", "",
              f"- {config.describe.maintainer} publishes new versions; a withdrawn subject is removed from the next "
              "version and listed under 'removed' in its manifest.", ""]
    return "\n".join(lines)
