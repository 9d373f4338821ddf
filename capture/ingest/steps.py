"""The ingest steps of the DAG: colour from the chart, session captures, then every sequence
(sync, frames, audio, metadata), then the subject's checksummed manifest.

Raw files are only read. A frame that cannot be decoded is reported with its file, marked
invalid in the sequence's meta.json, and the rest of the sequence goes on.
"""

from __future__ import annotations

import datetime as dt
import functools
import hashlib
import json
import os
from pathlib import Path
from typing import Iterable


from capture.ingest.config import IngestConfig
from capture.ingest.source import IngestSource, read_source
from gsdata import schema
from gsdata.layout import Layout
from gsdata.step import Item, RunContext, Step

CODE_VERSION = "1"


@functools.lru_cache(maxsize=64)
def _source(path: str, mtime_ns: int) -> IngestSource:
    return read_source(Path(path))


def source_of(layout: Layout, subject: str) -> IngestSource:
    path = layout.ingest_source(subject)
    return _source(str(path), path.stat().st_mtime_ns)


def _now() -> str:
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")


class Encoder:
    """Writes one corrected linear frame as the image pyramid, recording every file's checksum."""

    def __init__(self, config: IngestConfig):
        import cv2
        self.config = config
        self.ext = config.image_format
        self.params = [cv2.IMWRITE_JPEG_QUALITY, config.jpeg_quality] if self.ext == "jpg" else []

    def encode(self, srgb8: np.ndarray) -> list[tuple[int, bytes]]:
        """(downscale, encoded bytes) per pyramid level of an (H, W, 3) RGB uint8 frame."""
        import cv2
        out = []
        bgr = cv2.cvtColor(srgb8, cv2.COLOR_RGB2BGR)
        for ds in self.config.downscales:
            img = bgr if ds == 1 else cv2.resize(bgr, (bgr.shape[1] // ds, bgr.shape[0] // ds),
                                                 interpolation=cv2.INTER_AREA)
            ok, buf = cv2.imencode(f".{self.ext}", img, self.params)
            if not ok:
                raise RuntimeError(f"OpenCV could not encode a {self.ext} image")
            out.append((ds, buf.tobytes()))
        return out


class Manifest:
    """Files an ingest item wrote, each with SHA-256, size and the raw file it came from."""

    def __init__(self, layout: Layout, source: IngestSource):
        self.layout = layout
        self.recording = source.recording
        self.files: list[dict] = []

    def add(self, final: Path, data: bytes, source: Path, source_sha256: str | None = None) -> None:
        entry = {"path": self.layout.relative(final), "sha256": hashlib.sha256(data).hexdigest(), "size": len(data),
                 "source": os.path.relpath(source, self.recording).replace(os.sep, "/")}
        if source_sha256:
            entry["source_sha256"] = source_sha256
        self.files.append(entry)

    def doc(self, subject: str, sequence: str | None) -> dict:
        return {"subject": subject, "sequence": sequence, "recording": str(self.recording), "updated": _now(),
                "files": sorted(self.files, key=lambda f: f["path"])}


def write(ctx: RunContext, final: Path, data: bytes) -> None:
    path = ctx.out(final)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)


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
    version = CODE_VERSION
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
        import numpy as np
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
                _write_png(ctx, manifest, layout.capture_image(subject, "colorchart", serial, 0), frame.linear, path,
                           frame.source_sha256)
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
    version = CODE_VERSION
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
                    _write_png(ctx, manifest, layout.capture_image(subject, kind, serial, index), linear, path,
                               frame.source_sha256)
                    counts[kind] = counts.get(kind, 0) + 1
        ctx.report(metrics={f"{k}_frames": v for k, v in counts.items()}, warnings=warnings,
                   details={"files": manifest.files})


class IngestSequence(Step):
    name = "ingest-sequence"
    help = "sync audio and cameras, decode, colour-correct and pyramid every frame, resample speech"
    version = CODE_VERSION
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
    version = CODE_VERSION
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
        doc = {"subject": subject, "sequence": None, "recording": str(source.recording), "updated": _now(),
               "files": sorted(files, key=lambda f: f["path"])}
        schema.write(ctx.out(layout.ingest_manifest(subject)), "ingest-manifest", doc, fsync=False)
        ctx.report(metrics={"files": len(files), "bytes": sum(f["size"] for f in files)})


class Corrections:
    """Per-camera colour corrections read from color_calibration.json (identity when absent)."""

    def __init__(self, doc: dict):
        import numpy as np
        self.cameras = {s: (np.asarray(c["matrix"], np.float32), np.asarray(c.get("offset", [0, 0, 0]), np.float32))
                        for s, c in doc.get("cameras", {}).items()}

    def apply(self, serial: str, linear: np.ndarray) -> np.ndarray:
        import numpy as np
        if serial not in self.cameras:
            return linear
        matrix, offset = self.cameras[serial]
        return np.clip(linear @ matrix.T + offset, 0.0, 1.0).astype(np.float32)


def load_corrections(path: Path) -> Corrections:
    """color_calibration.json, checked against its schema (a file from before the schema existed,
    without a "schema" field, is checked as the current version)."""
    doc = json.loads(Path(path).read_text())
    if isinstance(doc, dict) and "schema" not in doc:
        schema.validate({"schema": str(schema.current("color-calibration")), **doc}, path)
        return Corrections(doc)
    return Corrections(schema.read(path, "color-calibration"))


def _frames(source: IngestSource, take: str, cameras: Iterable[str], warnings: list[str]):  # noqa: ANN202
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


def _write_png(ctx: RunContext, manifest: Manifest, final: Path, linear: np.ndarray, source: Path, source_sha: str) -> None:
    import cv2
    from capture.demosaic import linear_to_srgb8

    ok, buf = cv2.imencode(".png", cv2.cvtColor(linear_to_srgb8(linear), cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError(f"OpenCV could not encode {final}")
    data = buf.tobytes()
    write(ctx, final, data)
    manifest.add(final, data, source, source_sha)


STEPS = (IngestColour(), IngestCaptures(), IngestSequence(), IngestManifest())
