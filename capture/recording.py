"""The rig recording format: what rig software writes, read by ingest and written by the
synthetic rig (docs/recording-format.md describes it for people).

    RECORDING/
      rig.json                       cameras by serial, fps, exposure, audio channels (schema rig)
      manifest.json                  takes and every file with its size (schema recording-manifest)
      takes/<take>/audio.wav         sequence takes: channel roles as rig.json says
      takes/<take>/<serial>/frames.csv
      takes/<take>/<serial>/<counter:08d>.dng | .raw | .png | .jpg
      takes/<take>/tracking.npz      optional: the take's FLAME tracking, supplied (the synthetic speech rig)
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

FRAMES_CSV_COLUMNS = ("frame", "counter", "timestamp_ns", "exposure_us", "file")


@dataclass(frozen=True)
class FrameRecord:
    """One row of a camera's frames.csv: what the camera said about one exposure."""

    frame: int
    """Position in the camera's own stream for this take (0, 1, 2, ... as written)."""
    counter: int
    """Hardware frame counter: increments on every trigger, so gaps reveal lost frames."""
    timestamp_ns: int
    """Camera clock at exposure start."""
    exposure_us: int
    file: str
    """File name inside the camera folder."""


@dataclass(frozen=True)
class RecordingLayout:
    root: Path

    @property
    def rig_file(self) -> Path:
        return self.root / "rig.json"

    @property
    def manifest(self) -> Path:
        return self.root / "manifest.json"

    def take_dir(self, take: str) -> Path:
        return self.root / "takes" / take

    def audio(self, take: str) -> Path:
        return self.take_dir(take) / "audio.wav"

    def camera_dir(self, take: str, serial: str) -> Path:
        return self.take_dir(take) / serial

    def tracking(self, take: str) -> Path:
        """A sequence take's supplied FLAME tracking (NeRSemble tracking.npz; the synthetic speech rig's)."""
        return self.take_dir(take) / "tracking.npz"

    def frames_csv(self, take: str, serial: str) -> Path:
        return self.camera_dir(take, serial) / "frames.csv"


def write_frames_csv(path: Path, rows: list[FrameRecord]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(FRAMES_CSV_COLUMNS)
        for r in rows:
            w.writerow([r.frame, r.counter, r.timestamp_ns, r.exposure_us, r.file])


def read_frames_csv(path: Path) -> list[FrameRecord]:
    """Rows of a frames.csv; a malformed row raises ValueError naming the file and line."""
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None or tuple(header) != FRAMES_CSV_COLUMNS:
            raise ValueError(f"{path}: expected header {','.join(FRAMES_CSV_COLUMNS)}, got {header}")
        rows = []
        for line, row in enumerate(reader, start=2):
            try:
                frame, counter, ts, exp, name = row
                rows.append(FrameRecord(int(frame), int(counter), int(ts), int(exp), name))
            except ValueError as exc:
                raise ValueError(f"{path}:{line}: expected 5 fields frame,counter,timestamp_ns,exposure_us,file; "
                                 f"got {row}") from exc
    return rows
