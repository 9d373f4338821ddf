"""The trained speech model as one file (model.pt): weights, sizes, config, normalisation and the
subject's template, everything inference needs; read with ``weights_only=True``."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from gsdata.config import from_mapping, to_mapping
from training.speech import checkpoint
from training.speech.config import SpeechConfig
from training.speech.data import SubjectModel
from training.speech.model import Sizes, SpeechModel
from training.speech.train import Stats, build_model, predict_offsets


@dataclass(frozen=True, eq=False)
class TrainedSpeech:
    """A trained model with what turns audio into vertices: template, faces, lip mask and frame rate."""

    model: SpeechModel
    stats: Stats
    subject: SubjectModel
    fps: float
    config: SpeechConfig

    def vertices(self, waveform: np.ndarray, n_frames: int | None = None) -> np.ndarray:
        """(T, V, 3) float32 canonical vertices for a waveform at the config's rate, at the rig's fps
        (n_frames of them when given, else as many as the audio covers)."""
        wave, n_frames = self._clip(waveform, n_frames)
        return self.subject.template[None] + predict_offsets(self.model, wave, n_frames)

    def motion(self, waveform: np.ndarray, n_frames: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The vertices of `vertices` and the (T, E) FLAME expressions predicted with them (what colours
        the avatar, Eq. 18)."""
        wave, n_frames = self._clip(waveform, n_frames)
        self.model.eval()
        with torch.no_grad():
            out = self.model(torch.from_numpy(wave)[None], n_frames)
        return self.subject.template[None] + out.offsets[0].numpy(), self.stats.expressions(out.expr[0]).numpy()

    def _clip(self, waveform: np.ndarray, n_frames: int | None) -> tuple[np.ndarray, int]:
        rate = self.config.audio.sample_rate
        if n_frames is None:
            n_frames = max(1, int(np.floor(len(waveform) / rate * self.fps + 1e-6)))
        need = int(round(n_frames / self.fps * rate))
        wave = np.zeros(max(need, 400), np.float32)
        wave[:min(len(waveform), len(wave))] = waveform[:len(wave)]
        return wave, n_frames


def save_trained(path: Path, model: SpeechModel, stats: Stats, subject: SubjectModel, fps: float,
                 config: SpeechConfig) -> None:
    checkpoint.save(path, {
        "model": model.state_dict(), "sizes": asdict(model.sizes), "config": json.dumps(to_mapping(config)),
        "stats": stats.to_state(), "fps": float(fps),
        "template": torch.from_numpy(subject.template), "faces": torch.from_numpy(subject.faces),
        "lips": torch.from_numpy(subject.lips), "upper_face": torch.from_numpy(subject.upper_face),
        "synthetic": bool(subject.synthetic)})


def load_trained(path: Path) -> TrainedSpeech:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no trained speech model; run `gsdata train --stage speech` first")
    state = checkpoint.load(path)
    config = from_mapping(SpeechConfig, json.loads(state["config"]), f"{path}: config")
    # the weights come from the file: a configured wav2vec2 folder is not needed to rebuild the graph
    model = build_model(Sizes(**state["sizes"]), config, 0)
    model.load_state_dict(state["model"])
    model.eval()
    subject = SubjectModel(template=state["template"].numpy(), faces=state["faces"].numpy(),
                           lips=state["lips"].numpy(), upper_face=state["upper_face"].numpy(),
                           synthetic=bool(state["synthetic"]))
    return TrainedSpeech(model, Stats.from_state(state["stats"]), subject, float(state["fps"]), config)
