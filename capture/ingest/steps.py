"""The ingest steps of the DAG: colour from the chart, session captures, then every sequence
(sync, frames, audio, metadata), then the subject's checksummed manifest.

Raw files are only read. A frame that cannot be decoded is reported with its file, marked
invalid in the sequence's meta.json, and the rest of the sequence goes on.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING

from capture.ingest.config import IngestConfig
from capture.ingest.outputs import Manifest, load_corrections, write_png_frame
from capture.ingest.source import IngestSource, read_source, source_of
from gsdata import console, schema
from gsdata.dataset import now_iso
from gsdata.errors import GsdataError
from gsdata.layout import Layout
from gsdata.registry import Stage
from gsdata.rig import Rig
from gsdata.step import Item, RunContext, Step

if TYPE_CHECKING:
    import numpy as np



def take_inputs(source: IngestSource, take: str, cameras: Iterable[str], audio: bool) -> list[Path]:
    rec = source.layout
    paths = [rec.camera_dir(take, s) for s in cameras]
    if audio:
        paths.append(rec.audio(take))
    return paths


def ingested_subjects(layout: Layout) -> Iterable[Item]:
    """Subjects that came from a recording (ingest writes their source.json first)."""
    for subject in layout.subjects():
        if layout.ingest_source(subject).exists():
            yield Item(subject=subject)


class IngestColour(Step):
    name = "ingest-colour"
    help = "fit each camera's colour correction to the colour chart take"
    version = "1"
    """Bump when this step's outputs change for the same inputs and params."""
    axes = ("subject",)
    config = IngestConfig

    def items(self, layout: Layout, params: IngestConfig) -> Iterable[Item]:
        return ingested_subjects(layout)

    def inputs(self, layout: Layout, item: Item, params: IngestConfig) -> list[Path]:
        source = source_of(layout, item.subject)
        paths = [layout.ingest_source(item.subject)]
        for take in source.takes_of("colorchart"):
            paths += take_inputs(source, take.take, take.cameras, audio=False)
        return paths

    def outputs(self, layout: Layout, item: Item, params: IngestConfig) -> list[Path]:
        return [layout.colour_calibration_file(item.subject), layout.capture_dir(item.subject, "colorchart")]

    def run(self, ctx: RunContext) -> None:
        from capture.colour import calibrate_colours

        layout, subject, p = ctx.layout, ctx.item.subject, ctx.params
        source = source_of(layout, subject)
        charts = source.takes_of("colorchart")
        manifest = Manifest(layout, source)
        images: dict[str, np.ndarray] = {}
        warnings: list[str] = []
        for take in charts[:1]:
            for serial, index, frame, path in _frames(source, take.take, take.cameras, warnings):
                if frame is None or index != 0:
                    continue
                images[serial] = frame.linear
                write_png_frame(ctx, manifest, layout.capture_image(subject, "colorchart", serial, 0), frame.linear,
                                path,                            frame.source_sha256)
        if not charts:
            warnings.append("no colour chart take: cameras keep their own colour (identity correction)")
        calibration = calibrate_colours(images, model=p.colour_model) if images and p.colour_model != "none" else None
        doc = calibration.to_json() if calibration is not None else {"model": "none", "cameras": {}}
        if calibration is not None:
            warnings += [f"camera {f.serial}: colour chart not usable: {f.reason}" for f in calibration.failures]
        ctx.out(layout.capture_dir(subject, "colorchart")).mkdir(parents=True, exist_ok=True)
        schema.write(ctx.out(layout.colour_calibration_file(subject)), "color-calibration", doc, fsync=False)
        metrics: dict[str, float | int | None] = {"cameras_corrected": len(doc.get("cameras", {}))}
        if calibration is not None:
            metrics["delta_e_between_before"] = calibration.delta_e_between_before
            metrics["delta_e_between_after"] = calibration.delta_e_between_after
        ctx.report(metrics=metrics, warnings=warnings, details={"files": manifest.files})


class IngestCaptures(Step):
    name = "ingest-captures"
    help = "decode the ChArUco and background-plate takes (colour corrected)"
    version = "1"
    axes = ("subject",)
    config = IngestConfig
    after = ("ingest-colour",)

    def items(self, layout: Layout, params: IngestConfig) -> Iterable[Item]:
        return ingested_subjects(layout)

    def inputs(self, layout: Layout, item: Item, params: IngestConfig) -> list[Path]:
        source = source_of(layout, item.subject)
        paths = [layout.ingest_source(item.subject), layout.colour_calibration_file(item.subject)]
        for take in source.takes_of("charuco") + source.takes_of("background"):
            paths += take_inputs(source, take.take, take.cameras, audio=False)
        return paths

    def outputs(self, layout: Layout, item: Item, params: IngestConfig) -> list[Path]:
        return [layout.capture_dir(item.subject, "charuco"), layout.capture_dir(item.subject, "background")]

    def run(self, ctx: RunContext) -> None:
        layout, subject = ctx.layout, ctx.item.subject
        source = source_of(layout, subject)
        colour = load_corrections(layout.colour_calibration_file(subject))
        manifest = Manifest(layout, source)
        warnings: list[str] = []
        counts = {}
        for kind in ("charuco", "background"):
            ctx.out(layout.capture_dir(subject, kind)).mkdir(parents=True, exist_ok=True)
            for take in source.takes_of(kind):
                for serial, index, frame, path in _frames(source, take.take, take.cameras, warnings):
                    if frame is None:
                        continue
                    linear = colour.apply(serial, frame.linear)
                    write_png_frame(ctx, manifest, layout.capture_image(subject, kind, serial, index), linear, path,
                               frame.source_sha256)
                    counts[kind] = counts.get(kind, 0) + 1
        ctx.report(metrics={f"{k}_frames": v for k, v in counts.items()}, warnings=warnings,
                   details={"files": manifest.files})


class IngestSequence(Step):
    name = "ingest-sequence"
    help = "sync audio and cameras, decode, colour-correct and pyramid every frame, resample speech"
    version = "1"
    axes = ("subject", "sequence")
    config = IngestConfig
    after = ("ingest-colour",)

    def items(self, layout: Layout, params: IngestConfig) -> Iterable[Item]:
        for subject in layout.subjects():
            if layout.ingest_source(subject).exists():
                for take in source_of(layout, subject).takes_of("sequence"):
                    yield Item(subject=subject, sequence=take.sequence)

    def inputs(self, layout: Layout, item: Item, params: IngestConfig) -> list[Path]:
        source = source_of(layout, item.subject)
        take = source.sequence_take(item.sequence)
        return [layout.ingest_source(item.subject), layout.colour_calibration_file(item.subject),
                *take_inputs(source, take.take, take.cameras, audio=True)]

    def outputs(self, layout: Layout, item: Item, params: IngestConfig) -> list[Path]:
        s, q = item.subject, item.sequence
        return [layout.sequence_meta(s, q), layout.sequence_manifest(s, q), layout.audio_dir(s, q),
                *(layout.images_root(s, q, ds) for ds in params.downscales)]

    def run(self, ctx: RunContext) -> None:
        from capture.ingest.sequence import ingest_sequence

        ingest_sequence(ctx, source_of(ctx.layout, ctx.item.subject))


class IngestManifest(Step):
    name = "ingest-manifest"
    help = "every ingested file of a subject with its SHA-256 and source"
    version = "1"
    axes = ("subject",)
    config = IngestConfig
    after = ("ingest-colour", "ingest-captures", "ingest-sequence")

    def items(self, layout: Layout, params: IngestConfig) -> Iterable[Item]:
        return ingested_subjects(layout)

    def inputs(self, layout: Layout, item: Item, params: IngestConfig) -> list[Path]:
        source = source_of(layout, item.subject)
        return [layout.ingest_source(item.subject), layout.report("ingest-colour", item.subject),
                layout.report("ingest-captures", item.subject),
                *(layout.sequence_manifest(item.subject, t.sequence) for t in source.takes_of("sequence"))]

    def outputs(self, layout: Layout, item: Item, params: IngestConfig) -> list[Path]:
        return [layout.ingest_manifest(item.subject)]

    def run(self, ctx: RunContext) -> None:
        layout, subject = ctx.layout, ctx.item.subject
        source = source_of(layout, subject)
        files: list[dict] = []
        for step in ("ingest-colour", "ingest-captures"):
            report = schema.read(layout.report(step, subject), "stage-report")
            files += report.get("details", {}).get("files", [])
        for take in source.takes_of("sequence"):
            files += schema.read(layout.sequence_manifest(subject, take.sequence), "ingest-manifest")["files"]
        doc = {"subject": subject, "sequence": None, "recording": str(source.recording), "updated": now_iso(),
               "files": sorted(files, key=lambda f: f["path"])}
        schema.write(ctx.out(layout.ingest_manifest(subject)), "ingest-manifest", doc, fsync=False)
        ctx.report(metrics={"files": len(files), "bytes": sum(f["size"] for f in files)})


def _frames(source: IngestSource, take: str, cameras: Iterable[str], warnings: list[str]):
    """(serial, position, LoadedFrame or None, path) for every frame of a capture take; a frame
    whose size is not the camera's in the recording's rig.json is refused (None)."""
    from capture.drivers import FrameReadError, frame_path, load_frame
    from capture.recording import read_frames_csv
    from gsdata.rig import read_rig

    rec = source.layout
    rig = read_rig(rec.rig_file)
    for serial in cameras:
        csv_path = rec.frames_csv(take, serial)
        for position, row in enumerate(read_frames_csv(csv_path)):
            path = rec.camera_dir(take, serial) / row.file
            try:
                path, warning = frame_path(rec.camera_dir(take, serial), row.file, csv_path)
                warnings += [warning] if warning else []
                yield serial, position, load_frame(path, rig.size_of(serial)), path
            except FrameReadError as exc:
                warnings.append(str(exc))
                yield serial, position, None, path


STEPS = (IngestColour(), IngestCaptures(), IngestSequence(), IngestManifest())


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", type=Path,
                        help="the recording folder rig software wrote (rig.json, manifest.json, takes/)")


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
        raise GsdataError(f"{args.recording}: no subject {', '.join(unknown)} in the recording; "
                          f"it has {', '.join(sorted(sources))}")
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
    path = layout.ingest_source(source.subject)
    try:
        old = read_source(path) if path.exists() else None
    except GsdataError:
        return
    keep = {t.sequence for t in source.takes if t.sequence}
    for take in old.takes if old else ():
        if not take.sequence or take.sequence in keep or not layout.sequence_dir(source.subject,
                                                                                 take.sequence).exists():
            continue
        folder = layout.sequence_dir(source.subject, take.sequence)
        trash = layout.state_dir / "trash"
        trash.mkdir(parents=True, exist_ok=True)
        os.replace(folder, Path(tempfile.mkdtemp(prefix=f"{source.subject}.{take.sequence}.",
                                                 dir=trash)) / take.sequence)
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


STAGE = Stage(description="Turn one rig recording into the dataset layout: audio-video sync, "
              "demosaic, colour correction from the chart, image pyramids, 16 kHz speech, SHA-256 manifest.",
              config=IngestConfig, steps=STEPS, add_arguments=_arguments, prepare=_prepare)
