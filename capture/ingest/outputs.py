"""What ingest writes, shared by its steps: the image pyramid encoder, the SHA-256 manifest, staged writes
and the colour corrections of the colour step."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

from capture.ingest.config import IngestConfig
from capture.ingest.source import IngestSource
from gsdata import schema
from gsdata.dataset import now_iso
from gsdata.layout import Layout
from gsdata.media.image import encode_png
from gsdata.step import RunContext

if TYPE_CHECKING:
    import numpy as np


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
        return {"subject": subject, "sequence": sequence, "recording": str(self.recording), "updated": now_iso(),
                "files": sorted(self.files, key=lambda f: f["path"])}


def write(ctx: RunContext, final: Path, data: bytes) -> None:
    path = ctx.out(final)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)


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


def write_png_frame(ctx: RunContext, manifest: Manifest, final: Path, linear: np.ndarray, source: Path,
                    source_sha: str) -> None:
    """An sRGB PNG of a linear frame (a capture take's image), written and added to the manifest."""
    from capture.demosaic import linear_to_srgb8

    data = encode_png(linear_to_srgb8(linear), final)
    write(ctx, final, data)
    manifest.add(final, data, source, source_sha)
