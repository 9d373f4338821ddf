"""What each release part holds, per subject (calibration, splits, ...) or per subject x sequence
(images, audio, tracking, ...): root-relative files found through the layout."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from gsdata.layout import Layout
from gsdata.step import subject_cameras

Files = list[Path]


def _existing(*paths: Path) -> Files:
    return [p for p in paths if p.is_file()]


def _tree(*dirs: Path) -> Files:
    out: Files = []
    for d in dirs:
        for dirpath, dirnames, filenames in os.walk(d):
            dirnames.sort()
            out += [Path(dirpath) / n for n in sorted(filenames) if not n.startswith(".")]
    return out


@dataclass(frozen=True)
class Part:
    """A named slice of the dataset: its files for one subject, or for one sequence of a subject."""

    name: str
    description: str
    subject_files: Callable[[Layout, str], Files] | None = None
    sequence_files: Callable[[Layout, str, str], Files] | None = None


def _images(ds: int) -> Callable[[Layout, str, str], Files]:
    return lambda layout, s, q: _tree(layout.images_root(s, q, ds))


PARTS: tuple[Part, ...] = (
    Part("meta", "rig, ingest manifests and source, per-sequence meta.json (frames, validity, sync)",
         subject_files=lambda lo, s: _existing(lo.rig_file(s), lo.ingest_manifest(s), lo.ingest_source(s)),
         sequence_files=lambda lo, s, q: _existing(lo.sequence_meta(s, q), lo.sequence_manifest(s, q))),
    Part("images", "full-resolution frames", sequence_files=_images(1)),
    Part("images_ds2", "frames at 1/2 resolution", sequence_files=_images(2)),
    Part("images_ds4", "frames at 1/4 resolution", sequence_files=_images(4)),
    Part("mattes", "alpha mattes", sequence_files=lambda lo, s, q: _tree(
        *(lo.mattes_dir(s, q, c) for c in subject_cameras(lo, s)))),
    Part("audio", "audio as recorded and the 16 kHz speech channel",
         sequence_files=lambda lo, s, q: _existing(lo.audio_original(s, q), lo.audio_speech(s, q))),
    Part("alignment", "word and phone alignment (JSON and TextGrid)",
         sequence_files=lambda lo, s, q: _existing(lo.alignment_file(s, q), lo.textgrid_file(s, q))),
    Part("calibration", "cameras.json, colour calibration, COLMAP / NeRSemble / transforms exports",
         subject_files=lambda lo, s: _existing(lo.cameras_file(s), lo.colour_calibration_file(s)) + _tree(
             lo.export_dir(s, "colmap"), lo.export_dir(s, "nersemble"), lo.export_dir(s, "transforms"))),
    Part("captures", "calibration captures: ChArUco, background plates, colour chart",
         subject_files=lambda lo, s: _tree(*(lo.capture_dir(s, k) for k in ("charuco", "background", "colorchart")))),
    Part("landmarks", "2D landmarks per camera and triangulated 3D landmarks",
         sequence_files=lambda lo, s, q: _existing(
             *(lo.landmarks_2d(s, q, c) for c in subject_cameras(lo, s)), lo.landmarks_3d(s, q))),
    Part("tracking", "FLAME tracking: subject fit and canonical mesh (OBJ, PLY), NeRSemble tracking.npz, "
         "GaussianAvatars flame_param, meshes",
         subject_files=lambda lo, s: _existing(lo.subject_fit(s), lo.canonical_mesh(s, "obj"),
                                               lo.canonical_mesh(s, "ply")),
         sequence_files=lambda lo, s, q: _tree(lo.tracking_dir(s, q))),
    Part("gaussianavatars", "the GaussianAvatars-ready export (transforms, flame_param, images, fg_masks)",
         subject_files=lambda lo, s: _tree(lo.export_dir(s, "gaussianavatars"))),
    Part("splits", "avatar / train / val / test sequence lists",
         subject_files=lambda lo, s: _existing(lo.splits_file(s))),
    Part("avatar", "the trained Gaussian avatar (point_cloud.ply)",
         subject_files=lambda lo, s: [p for p in _tree(lo.training_dir(s, "avatar")) if p.name == "point_cloud.ply"]),
)

PART_NAMES: tuple[str, ...] = tuple(p.name for p in PARTS)
BY_NAME = {p.name: p for p in PARTS}


def check_parts(names: tuple[str, ...], where: str) -> tuple[str, ...]:
    """The names, each known; the error lists the known ones."""
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        from gsdata.errors import ConfigError
        raise ConfigError(f"{where}: unknown release part(s) {', '.join(unknown)}; known: {', '.join(PART_NAMES)}")
    return names
