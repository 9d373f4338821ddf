"""The dataset layout: the one module that knows where every artifact lives.

No other code joins dataset paths by hand; it asks a `Layout` for them. docs/layout.md shows
the same tree for people. Identifiers (subject, sequence, camera serial) must be path-safe.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

from gsdata.errors import GsdataError

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")

# Image pyramids written by ingest: full resolution, /2 and /4 (as VHAP and NeRSemble use).
DOWNSCALES = (1, 2, 4)


def check_id(kind: str, value: str) -> str:
    """Refuse identifiers that could escape the layout or collide on case-insensitive disks."""
    if not _ID.match(value) or value in (".", ".."):
        raise GsdataError(
            f"invalid {kind} id {value!r}: use letters, digits, '.', '_' or '-' (not first), at most 128"
        )
    return value


@dataclass(frozen=True)
class Layout:
    """Paths of a dataset root. Everything is derived from `root`; nothing is created here."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root).absolute())

    def _path(self, *parts: str) -> Path:
        # One parse instead of a chain of '/' (no-op runs build 1e5 paths).
        return Path("/".join((self._prefix[:-1], *parts)))

    # -- pipeline state (not part of a released dataset) ------------------------------------
    @property
    def state_dir(self) -> Path:
        """Cache state, lock, staging and run records."""
        return self.root / ".gsdata"

    @property
    def state_db(self) -> Path:
        return self.state_dir / "state.sqlite"

    @property
    def lock_file(self) -> Path:
        return self.state_dir / "lock"

    @property
    def staging_dir(self) -> Path:
        """Step outputs are written here first and published into the tree by rename."""
        return self.state_dir / "staging"

    def run_dir(self, run_id: str) -> Path:
        """Effective config and command line of one run."""
        return self.state_dir / "runs" / run_id

    def executor_logs(self, run_id: str, step: str) -> Path:
        """Slurm / submitit job logs of one step of one run."""
        return self.state_dir / "logs" / run_id / step

    @property
    def root_config(self) -> Path:
        """Optional per-dataset config (TOML), loaded before --config files."""
        return self.root / "gsdata.toml"

    @property
    def dataset_file(self) -> Path:
        """Marks a directory as a gsdata root: format version and creation record."""
        return self.root / "dataset.json"

    # -- subjects ----------------------------------------------------------------------------
    @property
    def subjects_dir(self) -> Path:
        return self.root / "subjects"

    def subject_dir(self, subject: str) -> Path:
        return self._path("subjects", check_id("subject", subject))

    def rig_file(self, subject: str) -> Path:
        """The rig description (cameras by serial, audio channels) the subject was captured with."""
        return self.subject_dir(subject) / "rig.json"

    def ingest_manifest(self, subject: str) -> Path:
        """Every ingested file of the subject with its SHA-256 and source."""
        return self.subject_dir(subject) / "manifest.json"

    def ingest_source(self, subject: str) -> Path:
        """The recording the subject was ingested from, and which take became which sequence."""
        return self.subject_dir(subject) / "source.json"

    def calibration_dir(self, subject: str) -> Path:
        return self.subject_dir(subject) / "calibration"

    def cameras_file(self, subject: str) -> Path:
        """Intrinsics, distortion and world_2_cam (OpenCV) per camera serial."""
        return self.calibration_dir(subject) / "cameras.json"

    def colour_calibration_file(self, subject: str) -> Path:
        """Per-camera colour correction matrices, applied in linear light."""
        return self.calibration_dir(subject) / "color_calibration.json"

    def capture_dir(self, subject: str, kind: str) -> Path:
        """Session captures: 'charuco', 'background' or 'colorchart'."""
        if kind not in ("charuco", "background", "colorchart"):
            raise ValueError(f"unknown capture kind {kind!r}")
        return self.calibration_dir(subject) / "captures" / kind

    def capture_image(self, subject: str, kind: str, camera: str, index: int, ext: str = "png") -> Path:
        return self.capture_dir(subject, kind) / check_id("camera", camera) / f"{index:05d}.{ext}"

    def consent_file(self, subject: str) -> Path:
        """The subject's consent record (consent): which release parts may be published, until when, licence."""
        return self.subject_dir(subject) / "consent.json"

    def splits_file(self, subject: str) -> Path:
        """Avatar / train / val / test sequence lists."""
        return self.subject_dir(subject) / "splits.json"

    def subject_fit(self, subject: str) -> Path:
        """The subject's tracked shape, albedo and lighting, shared by all its sequences."""
        return self.subject_dir(subject) / "tracking" / "subject.npz"

    def canonical_mesh(self, subject: str, ext: str) -> Path:
        """The subject's fitted shape at neutral expression and zero pose ('obj' or 'ply')."""
        return self.subject_dir(subject) / "tracking" / f"canonical.{ext}"

    def export_dir(self, subject: str, fmt: str, sequence: str | None = None) -> Path:
        """Exports for other tools, e.g. fmt='gaussianavatars', 'colmap', 'nersemble'."""
        base = self.subject_dir(subject) / "export" / fmt
        return base / check_id("sequence", sequence) if sequence else base

    def colmap_export(self, subject: str) -> tuple[Path, Path]:
        """(binary model folder, text model folder) of the COLMAP export."""
        base = self.export_dir(subject, "colmap")
        return base / "sparse" / "0", base / "text"

    def nersemble_camera_params(self, subject: str) -> Path:
        """NeRSemble's calibration/camera_params.json, as their loader reads it."""
        return self.export_dir(subject, "nersemble") / "camera_params.json"

    # -- sequences ---------------------------------------------------------------------------
    def sequences_dir(self, subject: str) -> Path:
        return self.subject_dir(subject) / "sequences"

    def sequence_dir(self, subject: str, sequence: str) -> Path:
        return self._path("subjects", check_id("subject", subject), "sequences", check_id("sequence", sequence))

    def sequence_meta(self, subject: str, sequence: str) -> Path:
        """Prompt, frame range, cameras, per-frame validity and the audio-video sync fit."""
        return self.sequence_dir(subject, sequence) / "meta.json"

    def sequence_manifest(self, subject: str, sequence: str) -> Path:
        """The files ingest wrote for one sequence, with SHA-256 and source."""
        return self.sequence_dir(subject, sequence) / "manifest.json"

    def audio_dir(self, subject: str, sequence: str) -> Path:
        return self.sequence_dir(subject, sequence) / "audio"

    def audio_original(self, subject: str, sequence: str) -> Path:
        """The rig's audio as recorded (all channels, original rate)."""
        return self.sequence_dir(subject, sequence) / "audio" / "original.wav"

    def audio_speech(self, subject: str, sequence: str) -> Path:
        """Speech channel, 16 kHz mono float, for models."""
        return self.sequence_dir(subject, sequence) / "audio" / "speech_16k.wav"

    def images_root(self, subject: str, sequence: str, downscale: int = 1) -> Path:
        """All cameras' frames of a sequence at one scale (images, images_ds2, images_ds4)."""
        return self._images(subject, sequence, None, downscale)

    def images_dir(self, subject: str, sequence: str, camera: str, downscale: int = 1) -> Path:
        return self._images(subject, sequence, camera, downscale)

    def image(self, subject: str, sequence: str, camera: str, frame: int, downscale: int = 1,
              ext: str = "jpg") -> Path:
        return self._images(subject, sequence, camera, downscale, f"{frame:05d}.{ext}")

    def _images(self, subject: str, sequence: str, camera: str | None, downscale: int, *rest: str) -> Path:
        if downscale not in DOWNSCALES:
            raise ValueError(f"downscale must be one of {DOWNSCALES}, got {downscale}")
        name = "images" if downscale == 1 else f"images_ds{downscale}"
        parts = ["subjects", check_id("subject", subject), "sequences", check_id("sequence", sequence), name]
        if camera is not None:
            parts.append(check_id("camera", camera))
        return self._path(*parts, *rest)

    def alignment_file(self, subject: str, sequence: str) -> Path:
        return self.sequence_dir(subject, sequence) / "alignment.json"

    def textgrid_file(self, subject: str, sequence: str) -> Path:
        return self.sequence_dir(subject, sequence) / "alignment.TextGrid"

    def mattes_dir(self, subject: str, sequence: str, camera: str) -> Path:
        return self.sequence_dir(subject, sequence) / "mattes" / check_id("camera", camera)

    def matte(self, subject: str, sequence: str, camera: str, frame: int) -> Path:
        return self.mattes_dir(subject, sequence, camera) / f"{frame:05d}.png"

    def landmarks_2d(self, subject: str, sequence: str, camera: str) -> Path:
        """Per-frame (68, 3) x, y, confidence of one camera, plus failure records."""
        return self.sequence_dir(subject, sequence) / "landmarks" / f"{check_id('camera', camera)}.npz"

    def landmarks_3d(self, subject: str, sequence: str) -> Path:
        return self.sequence_dir(subject, sequence) / "landmarks" / "landmarks_3d.npz"

    def tracking_dir(self, subject: str, sequence: str) -> Path:
        return self.sequence_dir(subject, sequence) / "tracking"

    def tracking_npz(self, subject: str, sequence: str) -> Path:
        """NeRSemble benchmark keys for the whole sequence."""
        return self.tracking_dir(subject, sequence) / "tracking.npz"

    def tracking_mesh(self, subject: str, sequence: str) -> Path:
        """The tracked mesh of every frame: vertices (T, V, 3) metres, faces (F, 3), frames (T,)."""
        return self.tracking_dir(subject, sequence) / "mesh.npz"

    def tracking_manifest(self, subject: str, sequence: str) -> Path:
        return self.tracking_dir(subject, sequence) / "manifest.json"

    def flame_param_dir(self, subject: str, sequence: str) -> Path:
        return self.tracking_dir(subject, sequence) / "flame_param"

    def flame_param(self, subject: str, sequence: str, frame: int) -> Path:
        """GaussianAvatars per-frame FLAME parameters."""
        return self.tracking_dir(subject, sequence) / "flame_param" / f"{frame:05d}.npz"

    # -- derived artifacts of plug-in steps --------------------------------------------------
    def derived(self, step: str, name: str, subject: str | None = None, sequence: str | None = None,
                camera: str | None = None) -> Path:
        """A home for outputs of steps that have no dedicated place (lab plug-ins, benchmarks)."""
        parts = ["derived", check_id("step", step)]
        for kind, value in (("subject", subject), ("sequence", sequence), ("camera", camera)):
            if value is not None:
                parts.append(check_id(kind, value))
        return self._path(*parts, name)

    # -- reports, training, release ----------------------------------------------------------
    @property
    def reports_dir(self) -> Path:
        return self.root / "reports"

    def report(self, step: str, subject: str | None = None, sequence: str | None = None,
               camera: str | None = None, suffix: str = ".json") -> Path:
        """The machine-readable report (or, with another suffix, a picture) of one step item."""
        parts = [p for p in (subject, sequence, camera) if p is not None]
        stem = "__".join(parts) if parts else "all"
        return self._path("reports", check_id("step", step), f"{stem}{suffix}")

    @property
    def eval_reports_dir(self) -> Path:
        """Where `gsdata eval` writes one report per stage it evaluated."""
        return self.reports_dir / "eval"

    def eval_report(self, stage: str) -> Path:
        """What `gsdata eval` found for one stage: metrics, details and tables (not a stage report)."""
        return self._path("reports", "eval", f"{check_id('stage', stage)}.json")

    @property
    def flame_model_dir(self) -> Path:
        """The head model tracking fits (FLAME files + model.json), copied in by the flame-model step."""
        return self.root / "models" / "flame"

    def trainings_dir(self, subject: str) -> Path:
        """Every model trained for the subject lives below this folder."""
        return self.root / "training" / check_id("subject", subject)

    def training_dir(self, subject: str, model: str) -> Path:
        return self.root / "training" / check_id("subject", subject) / check_id("model", model)

    def ablation_dir(self, subject: str, model: str, row: str) -> Path:
        """Scratch training of one ablation row of `gsdata eval --ablate`, beside the model it ablates (which it
        never touches); it holds no point_cloud.ply, so the viewer keeps showing the real model."""
        return self._path("training", check_id("subject", subject), f"{check_id('model', model)}-ablation",
                          check_id("ablation", row))

    def training_checkpoints(self, subject: str, model: str) -> Path:
        """Checkpoints of a training run in progress: outside the step's outputs, so a killed run resumes."""
        return self.state_dir / "checkpoints" / check_id("subject", subject) / check_id("model", model)

    def release_dir(self, version: str) -> Path:
        return self.root / "release" / check_id("release version", version)

    def release_manifest(self, version: str) -> Path:
        return self.release_dir(version) / "manifest.json"

    def release_signature(self, version: str) -> Path:
        """The ed25519 signature of the release manifest's bytes (when a signing key is configured)."""
        return self.release_dir(version) / "manifest.json.sig"

    def release_datasheet(self, version: str) -> Path:
        return self.release_dir(version) / "DATASHEET.md"

    def release_croissant(self, version: str) -> Path:
        """The Croissant JSON-LD description of the release."""
        return self.release_dir(version) / "croissant.json"

    @property
    def releases_dir(self) -> Path:
        return self.root / "release"

    @property
    def extract_state_dir(self) -> Path:
        """What `gsdata release extract` into this root keeps between runs: staged archives, done markers."""
        return self.state_dir / "extract"

    # -- enumeration -------------------------------------------------------------------------
    def subjects(self) -> list[str]:
        """Subjects present in the root, sorted."""
        return _child_dirs(self.subjects_dir)

    def sequences(self, subject: str) -> list[str]:
        """Sequences of a subject present in the root, sorted."""
        return _child_dirs(self.sequences_dir(subject))

    def relative(self, path: Path | str) -> str:
        """A path relative to the root, with '/' separators (how the state records paths); a
        path outside the root (a recording, a FLAME folder) stays absolute, so moving the root
        leaves what its records say about such inputs true."""
        text = os.fspath(path)
        prefix = self._prefix
        if text.startswith(prefix):
            return text[len(prefix):]
        rel = os.path.relpath(text, self.root).replace(os.sep, "/")
        return os.path.abspath(text) if rel == ".." or rel.startswith("../") else rel

    @property
    def _prefix(self) -> str:
        return os.fspath(self.root).rstrip("/") + "/"

    def absolute(self, relative: str) -> Path:
        return self.root / relative


def _child_dirs(path: Path) -> list[str]:
    """Sub-folders whose names are valid ids; any other folder (a stray name that is not an
    id, e.g. not UTF-8) is skipped with a warning rather than failing every command."""
    try:
        with os.scandir(path) as it:
            names = sorted(e.name for e in it if e.is_dir() and not e.name.startswith("."))
    except FileNotFoundError:
        return []
    stray = [n for n in names if not _ID.match(n)]
    if stray:
        log.warning("%s: skipping folder(s) %s: not valid ids", path, ", ".join(map(ascii, stray)))
    return [n for n in names if _ID.match(n)]
