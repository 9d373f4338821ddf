"""What the viewer shows of one sequence, read from the layout: cameras, frames, 3D landmarks,
the tracked mesh per frame, and a trained avatar's Gaussians when one exists."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsdata.errors import GsdataError
from gsdata.geometry.camera import CalibratedCamera
from gsdata.layout import Layout
from gsdata.media.splat_ply import SplatPly
from gsdata.records.cameras import read_cameras_json
from gsdata.records.sequence import read_sequence_meta
from gsdata.view.splats import read_splats


@dataclass(frozen=True)
class Mesh:
    vertices: np.ndarray
    """(T, V, 3) metres, world."""
    faces: np.ndarray
    """(F, 3)."""
    frames: np.ndarray
    """(T,) the sequence frame of each row."""


@dataclass(frozen=True)
class SequenceScene:
    subject: str
    sequence: str
    n_frames: int
    fps: float
    cameras: dict[str, CalibratedCamera]
    """The calibrated cameras that filmed the sequence, by serial."""
    landmarks: np.ndarray | None
    """(T, 68, 3) metres (NaN where not triangulated)."""
    mesh: Mesh | None
    splats: SplatPly | None
    splats_file: Path | None
    notes: list[str]
    """What is absent and why (printed, and shown in the viewer's panel)."""


def pick(layout: Layout, subjects: tuple[str, ...], sequences: tuple[str, ...]) -> tuple[str, str]:
    """The (subject, sequence) to show: the first asked for, else the first in the root."""
    candidates = [(s, q) for s in (subjects or layout.subjects()) for q in layout.sequences(s)
                  if not sequences or q in sequences]
    if not candidates:
        raise GsdataError(f"{layout.root}: no sequence matches subject {list(subjects) or 'any'} and sequence "
                          f"{list(sequences) or 'any'} (subjects here: {', '.join(layout.subjects()) or 'none'})")
    return candidates[0]


def _npz(path: Path, *keys: str) -> list[np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as npz:
            return [np.asarray(npz[k]) for k in keys]
    except (OSError, KeyError, ValueError) as e:
        raise GsdataError(f"{path}: expected an npz with {', '.join(keys)} ({e})") from e


def avatar_ply(layout: Layout, subject: str) -> Path | None:
    """The newest point_cloud.ply a training run of the subject wrote."""
    base = layout.trainings_dir(subject)
    found = sorted(base.glob("*/**/point_cloud.ply"), key=lambda p: p.stat().st_mtime) if base.is_dir() else []
    return found[-1] if found else None


def load_scene(layout: Layout, subject: str, sequence: str) -> SequenceScene:
    s, q = subject, sequence
    notes: list[str] = []
    meta = read_sequence_meta(layout, s, q)
    cameras: dict[str, CalibratedCamera] = {}
    if layout.cameras_file(s).is_file():
        cameras = {serial: c for serial, c in sorted(read_cameras_json(layout.cameras_file(s)).items())
                   if serial in meta.cameras}
    else:
        notes.append(f"no calibration ({layout.cameras_file(s)}): run `gsdata calibrate`")
    landmarks = None
    if layout.landmarks_3d(s, q).is_file():
        (landmarks,) = _npz(layout.landmarks_3d(s, q), "points")
    else:
        notes.append(f"no 3D landmarks ({layout.landmarks_3d(s, q)})")
    mesh = None
    if layout.tracking_mesh(s, q).is_file():
        mesh = Mesh(*_npz(layout.tracking_mesh(s, q), "vertices", "faces", "frames"))
    else:
        notes.append(f"no tracked mesh ({layout.tracking_mesh(s, q)}): run `gsdata track`")
    ply = avatar_ply(layout, s)
    splats = read_splats(ply) if ply is not None else None
    if ply is None:
        notes.append(f"no trained avatar (no point_cloud.ply under {layout.trainings_dir(s)})")
    return SequenceScene(s, q, meta.n_frames, meta.fps, cameras, landmarks, mesh, splats, ply, notes)
