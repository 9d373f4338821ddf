"""The speech model's training data, read from a dataset root: per sequence the 16 kHz speech on the video
clock, the tracked FLAME motion as canonical vertices (no head pose), expressions and wrinkle features."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from gsdata.layout import Layout
from gsdata.records.sequence import read_sequence_meta
from training.speech.config import SpeechConfig


class SpeechDataError(ValueError):
    """A sequence the speech model cannot train on; the message names the file and what is wrong."""


@dataclass(frozen=True, eq=False)
class SpeechSequence:
    """One tracked sequence on the video clock: frame t of every array is video frame ``frames[t]``."""

    name: str
    waveform: np.ndarray
    """(N,) float32 speech at the audio rate, sample 0 at the first frame's exposure."""
    frames: np.ndarray
    """(T,) int64 video frame indices (consecutive)."""
    vertices: np.ndarray
    """(T, V, 3) float32 canonical vertices (expression, jaw and eyes; no head rotation, neck or translation)."""
    expr: np.ndarray
    """(T, E + 3) float32 FLAME expression coefficients followed by the jaw pose."""
    wrinkle: np.ndarray | None
    """(T, W) float32 wrinkle features of the frames, or None when the sequence has no frames."""

    @property
    def n_frames(self) -> int:
        return len(self.frames)


@dataclass(frozen=True, eq=False)
class SubjectModel:
    """The subject's canonical head: template (shape only), faces and the regions the model is judged on."""

    template: np.ndarray
    faces: np.ndarray
    lips: np.ndarray
    upper_face: np.ndarray
    synthetic: bool


def read_splits(layout: Layout, subject: str) -> dict[str, list[str]]:
    path = layout.splits_file(subject)
    if not path.is_file():
        raise SpeechDataError(f"{path}: missing; run `gsdata run split` first")
    doc = json.loads(path.read_text())
    missing = [k for k in ("train", "val", "test") if k not in doc]
    if missing:
        raise SpeechDataError(f"{path}: no {', '.join(missing)} list")
    return {k: list(doc[k]) for k in ("train", "val", "test")}


class CanonicalPoser:
    """Poses the root's head model (models/flame) without head rotation, neck or translation."""

    def __init__(self, layout: Layout) -> None:
        import torch

        from tracking.fitting.model import read_model
        from tracking.flame import FlameLayer

        self.model = read_model(layout.flame_model_dir)
        self.layer = FlameLayer(self.model.assets)
        self._torch = torch

    def pose(self, shape: np.ndarray, expr: np.ndarray, jaw: np.ndarray, eyes: np.ndarray) -> np.ndarray:
        torch = self._torch
        t = len(expr)
        zeros = torch.zeros(t, 3)
        n_expr = self.layer.n_expr
        e = np.zeros((t, n_expr), np.float32)
        e[:, :min(n_expr, expr.shape[1])] = expr[:, :n_expr]
        s = np.zeros(self.layer.n_shape, np.float32)
        s[:min(len(s), len(shape))] = shape[:len(s)]
        with torch.no_grad():
            out = self.layer(shape=torch.from_numpy(s), expr=torch.from_numpy(e), rotation=zeros, neck_pose=zeros,
                             jaw_pose=torch.from_numpy(np.asarray(jaw, np.float32)),
                             eyes_pose=torch.from_numpy(np.asarray(eyes, np.float32)), translation=zeros)
        return out.vertices.numpy().astype(np.float32)

    def subject(self, shape: np.ndarray) -> SubjectModel:
        one = np.zeros((1, 3), np.float32)
        template = self.pose(shape, np.zeros((1, 1), np.float32), one, np.zeros((1, 6), np.float32))[0]
        masks = self.model.assets.masks
        upper = np.concatenate([self.model.region(r) for r in ("forehead", "eye_region") if r in masks])
        return SubjectModel(template=template, faces=np.asarray(self.model.assets.f, np.int64),
                            lips=self.model.region("lips"), upper_face=np.unique(upper),
                            synthetic=self.model.synthetic)


def frame_clock_audio(samples: np.ndarray, rate: int, offset_s: float, drift_ppm: float, first_frame: int,
                      n_frames: int, fps: float) -> np.ndarray:
    """The speech resampled onto the video clock: sample n is at video time first_frame / fps + n / rate,
    read at audio time offset_s + video time * (1 + drift) (linear interpolation; silence outside)."""
    n = int(round(n_frames / fps * rate))
    video_t = first_frame / fps + np.arange(n) / rate
    audio_t = offset_s + video_t * (1.0 + drift_ppm * 1e-6)
    return np.interp(audio_t * rate, np.arange(len(samples)), samples, left=0.0, right=0.0).astype(np.float32)


def _wrinkle_track(layout: Layout, subject: str, sequence: str, frames: np.ndarray, cameras: tuple[str, ...],
                   config: SpeechConfig) -> np.ndarray | None:
    from gsdata.media.image import read_rgb_if_any
    from training.speech.wrinkle_features import wrinkle_features

    d = config.data
    cams = [d.wrinkle_camera] if d.wrinkle_camera else list(cameras)
    for cam in cams:
        folder = layout.images_dir(subject, sequence, cam, d.wrinkle_downscale)
        if not folder.is_dir():
            continue
        files = {int(p.stem): p for p in folder.iterdir() if p.stem.isdigit()}
        feats = np.full((len(frames), d.wrinkle_grid ** 2), np.nan, np.float32)
        for i, f in enumerate(frames):
            rgb = read_rgb_if_any(files[int(f)]) if int(f) in files else None
            if rgb is not None:
                feats[i] = wrinkle_features(rgb, d.wrinkle_grid)
        ok = np.isfinite(feats[:, 0])
        if not ok.any():
            continue
        # dropped or unreadable frames take their neighbours' features
        for k in range(feats.shape[1]):
            feats[:, k] = np.interp(np.arange(len(frames)), np.flatnonzero(ok), feats[ok, k])
        return feats
    return None


def load_sequence(layout: Layout, subject: str, sequence: str, poser: CanonicalPoser,
                  config: SpeechConfig) -> SpeechSequence:
    """One tracked sequence; SpeechDataError naming the file when a part is missing or malformed."""
    from tracking.fitting.formats import read_tracking_npz
    from training.speech.audio import load_waveform

    npz = layout.tracking_npz(subject, sequence)
    if not npz.is_file():
        raise SpeechDataError(f"{npz}: missing; the speech model trains on tracked sequences (`gsdata run track`)")
    seq = read_tracking_npz(npz)
    frames = np.asarray(seq.frames, np.int64)
    if len(frames) < 2 or np.any(np.diff(frames) != 1):
        raise SpeechDataError(f"{npz}: frames must be consecutive (at least 2), got {frames[:10].tolist()}...")
    meta = read_sequence_meta(layout, subject, sequence)
    wav = layout.audio_speech(subject, sequence)
    if not wav.is_file():
        raise SpeechDataError(f"{wav}: missing; ingest writes the 16 kHz speech")
    rate = config.audio.sample_rate
    samples = load_waveform(wav, rate)
    offset, drift = (meta.sync.offset_s, meta.sync.drift_ppm) if meta.sync is not None else (0.0, 0.0)
    waveform = frame_clock_audio(samples, rate, offset, drift, int(frames[0]), len(frames), meta.fps)
    vertices = poser.pose(seq.shape, seq.expr, seq.jaw_pose, seq.eyes_pose)
    expr = np.concatenate([seq.expr, seq.jaw_pose], axis=1).astype(np.float32)
    wrinkle = _wrinkle_track(layout, subject, sequence, frames, meta.cameras, config)
    return SpeechSequence(sequence, waveform, frames, vertices, expr, wrinkle)


def subject_shape(layout: Layout, subject: str, sequence: str) -> np.ndarray:
    from tracking.fitting.formats import read_tracking_npz

    return read_tracking_npz(layout.tracking_npz(subject, sequence)).shape
