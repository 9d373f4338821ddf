"""The `gsdata ingest RECORDING --root DATA` stage: the ingest steps of the DAG, fed from a
recording outside the root."""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path
from typing import Callable

from capture.ingest.config import IngestConfig
from capture.ingest.source import IngestSource
from capture.ingest.steps import STEPS
from gsdata import console, schema
from gsdata.errors import GsdataError
from gsdata.layout import Layout
from gsdata.registry import Stage
from gsdata.rig import Rig


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", type=Path, help="the recording folder rig software wrote (rig.json, manifest.json, takes/)")


def _prepare(args: argparse.Namespace, config: IngestConfig) -> Callable[[Layout], None]:
    """Create the root if needed; under the lock, write each subject's source.json and rig.json
    (only when they change, so a re-ingest of the same recording leaves every item fresh)."""
    from capture.ingest.source import sources_from_recording
    from gsdata.dataset import init_root

    if args.root is None:
        raise GsdataError("gsdata ingest: give --root DATA (or set GSDATA_ROOT)")
    rig, sources = sources_from_recording(args.recording)
    wanted = [s for v in (args.subject or []) for s in v.split(",") if s]
    unknown = sorted(set(wanted) - set(sources))
    if unknown:
        raise GsdataError(f"{args.recording}: no subject {', '.join(unknown)} in the recording; it has {', '.join(sorted(sources))}")
    init_root(args.root)

    def write_sources(layout: Layout) -> None:
        for subject, source in sorted(sources.items()):
            if wanted and subject not in wanted:
                continue
            _drop_orphans(layout, source)
            present = [c for c in rig.cameras if c.serial not in source.missing_cameras]
            subject_rig = Rig(rig.name, rig.fps, rig.exposure_ms, tuple(present), rig.sample_rate, rig.channels)
            _write_if_changed(layout.ingest_source(subject), "ingest-source", source.to_json())
            _write_if_changed(layout.rig_file(subject), "rig", subject_rig.to_json())
            for serial in source.missing_cameras:
                console.say(f"warning: subject {subject}: camera {serial} is in {args.recording}/rig.json "
                            f"but recorded nothing; it is left out of the dataset")
    return write_sources


def _drop_orphans(layout: Layout, source: IngestSource) -> None:
    """Move out the sequence folders the previous ingest of this subject made (its source.json
    lists them) that this recording no longer produces, so later steps stop planning them.
    They go to .gsdata/trash, which the next run empties; other folders are left alone."""
    from capture.ingest.source import read_source

    path = layout.ingest_source(source.subject)
    try:
        old = read_source(path) if path.exists() else None
    except GsdataError:
        return
    keep = {t.sequence for t in source.takes if t.sequence}
    for take in old.takes if old else ():
        if not take.sequence or take.sequence in keep or not layout.sequence_dir(source.subject, take.sequence).exists():
            continue
        folder = layout.sequence_dir(source.subject, take.sequence)
        trash = layout.state_dir / "trash"
        trash.mkdir(parents=True, exist_ok=True)
        os.replace(folder, Path(tempfile.mkdtemp(prefix=f"{source.subject}.{take.sequence}.", dir=trash)) / take.sequence)
        console.say(f"warning: subject {source.subject}: sequence {take.sequence} (take {take.take}) is no longer "
                    f"in {source.recording}; its folder {layout.relative(folder)} was removed")


def _write_if_changed(path: Path, kind: str, body: dict) -> None:
    if path.exists():
        try:
            old = json.loads(path.read_text())
            if {k: v for k, v in old.items() if k != "schema"} == body:
                return
        except json.JSONDecodeError:
            pass
    schema.write(path, kind, body)


def _evaluate(layout, gt, flt):  # noqa: ANN001, ANN202
    from capture.ingest.evaluate import evaluate

    return evaluate(layout, gt, flt)


STAGE = Stage(name="ingest", help="Turn one rig recording into the dataset layout: audio-video sync, "
              "demosaic, colour correction from the chart, image pyramids, 16 kHz speech, SHA-256 manifest.",
              config=IngestConfig, steps=STEPS, add_arguments=_arguments, prepare=_prepare, evaluate=_evaluate,
              eval_name="ingest")
