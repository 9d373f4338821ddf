"""`gsdata.data`: PyTorch datasets over a dataset root (a local one, or a release extracted with
`gsdata release extract`): the layout is the same, so one loader reads both."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from gsdata.errors import GsdataError
from gsdata.geometry.camera import CalibratedCamera, pyramid_intrinsics
from gsdata.layout import DOWNSCALES, Layout
from gsdata.media.image import read_alpha, read_rgb
from gsdata.media.wav import read_audio
from gsdata.records.alignment import read_intervals
from gsdata.records.cameras import subject_cameras_in_order
from gsdata.records.sequence import SequenceMeta, read_sequence_meta

SPLITS = ("avatar", "train", "val", "test")


@dataclass(frozen=True)
class FrameItem:
    """One sample: a frame of a sequence, seen by the chosen cameras."""

    subject: str
    sequence: str
    frame: int


@dataclass(frozen=True)
class _Sequence:
    meta: SequenceMeta
    cameras: tuple[str, ...]
    calibrated: tuple[CalibratedCamera, ...]
    speech: np.ndarray | None
    speech_rate: int
    words: tuple[tuple[str, float, float], ...]
    phones: tuple[tuple[str, float, float], ...]


def split_sequences(layout: Layout, subject: str, split: str) -> list[str]:
    """The subject's sequences of `split` ('all': every sequence), from its splits.json."""
    if split == "all":
        return layout.sequences(subject)
    if split not in SPLITS:
        raise GsdataError(f"split {split!r}: expected one of {', '.join(SPLITS)} or 'all'")
    path = layout.splits_file(subject)
    if not path.exists():
        raise GsdataError(f"{path}: missing: split {split!r} needs the subject's splits (`gsdata split`, or the "
                          f"release part 'splits'); split='all' reads every sequence")
    from gsdata import schema

    return list(schema.read(path, "splits")[split])


class MultiViewFrames(Dataset):
    """Frames of a root as tensors, one sample per (subject, sequence, frame) valid in every chosen camera.

    A sample is a dict: ``image`` (C, 3, H, W) float32 in [0, 1]; ``mask`` (C, 1, H, W) float32 alpha
    (ones and ``has_mask`` False when the root has no mattes); ``K`` (C, 3, 3) and ``world_2_cam`` (C, 4, 4)
    float32, OpenCV, for images at this resolution; ``flame`` (GaussianAvatars keys, float32) when the
    root has tracking; ``audio`` (audio_window,) float32 16 kHz speech centred on the frame; ``word`` and
    ``phone``: the labels spoken at the frame ('' when none); ``subject``, ``sequence``, ``frame``.
    """

    def __init__(self, root: Path | str, split: str = "train", cameras: Sequence[str] | None = None,
                 resolution: int = 2, subjects: Sequence[str] | None = None, audio_window: int = 8000):
        if resolution not in DOWNSCALES:
            raise GsdataError(f"resolution {resolution}: expected a downscale of {DOWNSCALES}")
        self.layout = Layout(Path(root))
        self.resolution, self.audio_window = resolution, audio_window
        self.items: list[FrameItem] = []
        self.sequences: dict[tuple[str, str], _Sequence] = {}
        for s in subjects or self.layout.subjects():
            for q in split_sequences(self.layout, s, split):
                seq = self._sequence(s, q, cameras)
                self.sequences[(s, q)] = seq
                self.items += [FrameItem(s, q, k) for k in range(seq.meta.n_frames) if self._usable(seq, s, q, k)]
        if not self.items:
            raise GsdataError(f"{self.layout.root}: no frames of split {split!r} with images at 1/{resolution} in "
                              f"cameras {', '.join(cameras) if cameras else '(all)'}")

    def _sequence(self, s: str, q: str, cameras: Sequence[str] | None) -> _Sequence:
        meta = read_sequence_meta(self.layout, s, q)
        chosen = tuple(cameras) if cameras else meta.cameras
        unknown = [c for c in chosen if c not in meta.cameras]
        if unknown:
            raise GsdataError(f"{self.layout.sequence_meta(s, q)}: no camera(s) {', '.join(unknown)}; the sequence "
                              f"has {', '.join(meta.cameras)}")
        speech, rate = _speech(self.layout.audio_speech(s, q))
        words, phones = _alignment(self.layout.alignment_file(s, q))
        return _Sequence(meta, chosen, tuple(subject_cameras_in_order(self.layout, s, chosen)), speech, rate,
                         words, phones)

    def _usable(self, seq: _Sequence, s: str, q: str, k: int) -> bool:
        for c in seq.cameras:
            valid = seq.meta.frames.get(c)
            if valid is not None and not valid.valid[k]:
                return False
            if not self.layout.image(s, q, c, k, self.resolution).is_file():
                return False
        return True

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> dict[str, Any]:
        item = self.items[index]
        s, q, k = item.subject, item.sequence, item.frame
        seq = self.sequences[(s, q)]
        images = [read_rgb(self.layout.image(s, q, c, k, self.resolution)) for c in seq.cameras]
        h, w = images[0].shape[:2]
        mattes = [read_alpha(self.layout.matte(s, q, c, k)) for c in seq.cameras]
        has_mask = all(m is not None for m in mattes)
        sample: dict[str, Any] = {
            "subject": s, "sequence": q, "frame": k,
            "image": torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255.0,
            "mask": torch.from_numpy(np.stack([_resized(m, w, h) for m in mattes]))[:, None] if has_mask
            else torch.ones(len(images), 1, h, w),
            "has_mask": has_mask,
            "K": torch.tensor(np.stack([pyramid_intrinsics(c.K, self.resolution) for c in seq.calibrated]),
                              dtype=torch.float32),
            "world_2_cam": torch.tensor(np.stack([c.world_2_cam.matrix for c in seq.calibrated]), dtype=torch.float32),
        }
        t = _audio_time(seq.meta, k)
        sample["audio"] = _window(seq.speech, seq.speech_rate, t, self.audio_window)
        sample["word"] = _label_at(seq.words, t)
        sample["phone"] = _label_at(seq.phones, t)
        flame = self.layout.flame_param(s, q, k)
        if flame.is_file():
            with np.load(flame) as npz:
                sample["flame"] = {key: torch.from_numpy(np.asarray(npz[key], np.float32)) for key in npz.files}
        return sample


def _resized(alpha: np.ndarray, w: int, h: int) -> np.ndarray:
    import cv2

    return alpha if alpha.shape == (h, w) else cv2.resize(alpha, (w, h), interpolation=cv2.INTER_AREA)


def _speech(path: Path) -> tuple[np.ndarray | None, int]:
    if not path.is_file():
        return None, 16000
    audio = read_audio(path)
    return audio.channels[0], audio.sample_rate


def _alignment(path: Path) -> tuple[tuple[tuple[str, float, float], ...], ...]:
    if not path.is_file():
        return (), ()
    return tuple(tuple((w.label, w.start_s, w.end_s) for w in read_intervals(path, key))
                 for key in ("words", "phones"))  # type: ignore[return-value]


def _audio_time(meta: SequenceMeta, frame: int) -> float:
    """Seconds into the sequence's audio of a frame, through the audio-video sync fit."""
    seconds = frame / meta.fps
    if meta.sync is None:
        return seconds
    return meta.sync.offset_s + seconds * (1.0 + meta.sync.drift_ppm * 1e-6)


def _window(speech: np.ndarray | None, rate: int, t: float, n: int) -> torch.Tensor:
    out = np.zeros(n, np.float32)
    if speech is not None:
        start = int(round(t * rate)) - n // 2
        lo, hi = max(start, 0), min(start + n, len(speech))
        if hi > lo:
            out[lo - start:hi - start] = speech[lo:hi]
    return torch.from_numpy(out)


def _label_at(spans: tuple[tuple[str, float, float], ...], t: float) -> str:
    return next((label for label, a, b in spans if a <= t < b), "")
