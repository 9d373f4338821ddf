"""Training (App. B): the encoders on Eq. 9-11, then L_vertices alone, then alternating (a) L_vertices and
(b) L_photo through the avatar. One sequence per iteration, Adam, seeded, resumable."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from gsdata import console
from training.speech import checkpoint
from training.speech.audio import wav2vec2_dir
from training.speech.config import SpeechConfig
from training.speech.data import SpeechSequence, SubjectModel
from training.speech.model import OFFSET_UNIT_M, Sizes, SpeechModel, sequence_l2

PHASES = ("encoders", "vertices", "alternating")


class PhotometricRefiner(Protocol):
    """Step (b): the trained avatar rendering predicted vertices; its colour MLP and per-Gaussian latents
    are the parameters refined (Eq. 18-21)."""

    def parameters(self) -> list[torch.nn.Parameter]: ...

    def covers(self, sequence: str) -> bool:
        """The avatar has captured frames of ``sequence`` to compare with."""

    def loss(self, vertices: torch.Tensor, expr: torch.Tensor, sequence: str, frames: np.ndarray) -> torch.Tensor:
        """L_photo of the rendered frames (T, V, 3 canonical vertices; (T, E) predicted FLAME expressions,
        Eq. 18) against the captured ones."""

    def state_dict(self) -> dict: ...

    def load_state_dict(self, state: dict) -> None: ...


@dataclass(frozen=True)
class Stats:
    """Train-set normalisation of the expression and wrinkle targets."""

    expr_mean: np.ndarray
    expr_std: np.ndarray
    wrinkle_mean: np.ndarray
    wrinkle_std: np.ndarray

    @staticmethod
    def of(seqs: list[SpeechSequence], n_wrinkle: int) -> Stats:
        expr = np.concatenate([s.expr for s in seqs])
        wr = [s.wrinkle for s in seqs if s.wrinkle is not None]
        w = np.concatenate(wr) if wr else np.zeros((1, n_wrinkle), np.float32)
        return Stats(expr.mean(0), expr.std(0) + 1e-6, w.mean(0), w.std(0) + 1e-6)

    def to_state(self) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(np.asarray(v, np.float32)) for k, v in asdict(self).items()}

    def expressions(self, normalised: torch.Tensor) -> torch.Tensor:
        """(T, E) FLAME expressions (the jaw pose dropped) from the model's normalised (T, E + 3) predictions."""
        mean, std = (torch.from_numpy(np.asarray(x, np.float32)) for x in (self.expr_mean, self.expr_std))
        return (normalised * std + mean)[:, :-3]

    @staticmethod
    def from_state(state: dict[str, torch.Tensor]) -> Stats:
        return Stats(**{k: v.numpy() for k, v in state.items()})


@dataclass
class Batch:
    waveform: torch.Tensor
    features: torch.Tensor | None
    """(1, T, 512) audio features when the encoder is frozen (computed once per sequence), else None."""
    vertices: torch.Tensor
    expr: torch.Tensor
    wrinkle: torch.Tensor | None
    n_frames: int
    frames: np.ndarray


@dataclass(frozen=True)
class TrainResult:
    iterations: int
    seconds: float
    seconds_per_iteration: float
    losses: dict[str, float]
    """Mean of each loss over the last 10% of the iterations that used it."""
    encoder_source: str
    photo: bool
    resumed_from: int


def batch_of(seq: SpeechSequence, subject: SubjectModel, stats: Stats, rate: int, fps: float, max_frames: int,
             rng: np.random.Generator, features: np.ndarray | None = None) -> Batch:
    """A crop of at most max_frames frames (and the matching audio) as tensors with a batch axis."""
    t = seq.n_frames
    start = int(rng.integers(0, t - max_frames + 1)) if t > max_frames else 0
    n = min(t, max_frames)
    a0, a1 = int(round(start / fps * rate)), int(round((start + n) / fps * rate))
    wave = np.zeros(a1 - a0, np.float32)
    piece = seq.waveform[a0:a1]
    wave[:len(piece)] = piece
    offs = seq.vertices[start:start + n] - subject.template
    expr = (seq.expr[start:start + n] - stats.expr_mean) / stats.expr_std
    wr = None if seq.wrinkle is None else (seq.wrinkle[start:start + n] - stats.wrinkle_mean) / stats.wrinkle_std
    as_t = lambda x: torch.from_numpy(np.array(x, np.float32))[None]  # noqa: E731
    feats = None if features is None else as_t(features[start:start + n])
    return Batch(as_t(wave), feats, as_t(offs), as_t(expr), None if wr is None else as_t(wr), n,
                 seq.frames[start:start + n])


def run_model(model: SpeechModel, batch: Batch, decode: bool = True):
    if batch.features is not None:
        return model.from_features(batch.features, decode)
    return model(batch.waveform, batch.n_frames, decode)


def frozen_features(model: SpeechModel, seqs: list[SpeechSequence]) -> dict[str, np.ndarray] | None:
    """Per sequence (T, 512) features of a frozen audio encoder; None when the encoder trains."""
    if model.audio.trainable:
        return None
    with torch.no_grad():
        return {q.name: model.audio(torch.from_numpy(q.waveform)[None], q.n_frames)[0].numpy() for q in seqs}


def build_model(sizes: Sizes, config: SpeechConfig, seed: int) -> SpeechModel:
    torch.manual_seed(seed)
    return SpeechModel(sizes, config.model, wav2vec2_dir(config.audio.wav2vec2_dir), config.audio.train_encoder)


def encoder_loss(model: SpeechModel, batch: Batch, lips: np.ndarray) -> dict[str, torch.Tensor]:
    """Eq. 9 (lip vertices, mm), Eq. 10 (wrinkle features, when the frames gave any), Eq. 11 (expressions)."""
    out = run_model(model, batch, decode=False)
    losses = {"lip": sequence_l2(out.lip / OFFSET_UNIT_M, batch.vertices[:, :, lips] / OFFSET_UNIT_M),
              "expr": sequence_l2(out.expr, batch.expr)}
    if batch.wrinkle is not None and model.config.wrinkle_features:
        losses["wrinkle"] = sequence_l2(out.wrinkle, batch.wrinkle)
    return losses


def vertex_loss(model: SpeechModel, batch: Batch) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """Eq. 16 in mm, and the predicted offsets."""
    out = run_model(model, batch)
    return {"vertices": sequence_l2(out.offsets / OFFSET_UNIT_M, batch.vertices / OFFSET_UNIT_M)}, out.offsets


def phase_of(i: int, config: SpeechConfig) -> str:
    s = config.schedule
    enc = s.encoder_iterations if config.model.pretrain_encoders else 0
    if i < enc:
        return "encoders"
    return "vertices" if i < enc + s.vertex_iterations else "alternating"


def total_iterations(config: SpeechConfig) -> int:
    s = config.schedule
    enc = s.encoder_iterations if config.model.pretrain_encoders else 0
    return enc + s.vertex_iterations + s.alternating_iterations


def train(train_seqs: list[SpeechSequence], subject: SubjectModel, fps: float, config: SpeechConfig, ckpt: Path,
          refiner: PhotometricRefiner | None = None, label: str = "speech") -> tuple[SpeechModel, Stats, TrainResult]:
    """Train (or resume from ``ckpt``) and return the model, the normalisation and a summary."""
    if not train_seqs:
        raise ValueError("speech training: the train split has no tracked sequence")
    n_wrinkle = config.data.wrinkle_grid ** 2
    sizes = Sizes(len(subject.template), len(subject.lips), n_wrinkle, train_seqs[0].expr.shape[1])
    sched = config.schedule
    model = build_model(sizes, config, sched.seed)
    stats = Stats.of(train_seqs, n_wrinkle)
    enc_params = [p for m in model.encoders() for p in m.parameters()]
    motion_params = [p for m in model.motion_modules() for p in m.parameters()]
    if not config.model.pretrain_encoders:
        motion_params += enc_params
    opt_enc = torch.optim.Adam(enc_params, lr=sched.learning_rate)
    opt_motion = torch.optim.Adam(motion_params, lr=sched.learning_rate)
    opt_photo = torch.optim.Adam(refiner.parameters(), lr=sched.photo_learning_rate) if refiner is not None else None
    start, history = 0, {}
    if ckpt.is_file():
        state = checkpoint.load(ckpt)
        model.load_state_dict(state["model"])
        opt_enc.load_state_dict(state["opt_enc"])
        opt_motion.load_state_dict(state["opt_motion"])
        stats = Stats.from_state(state["stats"])
        start, history = int(state["iteration"]), {k: list(v) for k, v in state["history"].items()}
        if refiner is not None and "refiner" in state:
            refiner.load_state_dict(state["refiner"])
            opt_photo.load_state_dict(state["opt_photo"])
    total = total_iterations(config)
    cache = frozen_features(model, train_seqs)
    chunk = max(1, total // 50)
    began = time.perf_counter()
    progress = console.Progress()
    with progress.shown():
        progress.add(f"{label}: iterations", total - start)
        for i in range(start, total):
            loss_items = _iteration(i, model, train_seqs, subject, stats, fps, config, refiner,
                                    (opt_enc, opt_motion, opt_photo), cache)
            for k, v in loss_items.items():
                history.setdefault(k, []).append(v)
            if (i + 1) % sched.checkpoint_every == 0 or i + 1 == total:
                photo = {} if refiner is None else {"refiner": refiner.state_dict(),
                                                    "opt_photo": opt_photo.state_dict()}
                checkpoint.save(ckpt, {"iteration": i + 1, "model": model.state_dict(),
                                       "opt_enc": opt_enc.state_dict(), "opt_motion": opt_motion.state_dict(),
                                       "stats": stats.to_state(), "history": history, **photo})
            if (i + 1 - start) % chunk == 0 or i + 1 == total:
                progress.advance(f"{label}: iterations", (i + 1 - start) % chunk or chunk)
    seconds = time.perf_counter() - began
    tail = {k: float(np.mean(v[-max(1, len(v) // 10):])) for k, v in history.items()}
    result = TrainResult(total, seconds, seconds / max(1, total - start), tail, model.audio.detail,
                         refiner is not None, start)
    return model, stats, result


def _iteration(i: int, model: SpeechModel, seqs: list[SpeechSequence], subject: SubjectModel, stats: Stats,
               fps: float, config: SpeechConfig, refiner: PhotometricRefiner | None, optimisers: tuple,
               cache: dict[str, np.ndarray] | None) -> dict[str, float]:
    opt_enc, opt_motion, opt_photo = optimisers
    # a generator per iteration: the draw does not depend on where a run resumed
    rng = np.random.default_rng([config.schedule.seed, i])
    seq = seqs[int(rng.integers(len(seqs)))]
    batch = batch_of(seq, subject, stats, config.audio.sample_rate, fps, config.data.max_frames, rng,
                     None if cache is None else cache[seq.name])
    phase = phase_of(i, config)
    torch.manual_seed(config.schedule.seed * 1_000_003 + i)
    if phase == "encoders":
        losses = encoder_loss(model, batch, subject.lips)
        _step(opt_enc, sum(losses.values()))
    elif phase == "alternating" and refiner is not None and i % 2 == 1 and refiner.covers(seq.name):
        # (b) renders the prediction; the speech model's weights are not updated by it (App. B)
        with torch.no_grad():
            out = run_model(model, batch)
        verts = out.offsets[0] + torch.from_numpy(subject.template)
        expr = stats.expressions(out.expr[0])
        losses = {"photo": config.schedule.photo_weight * refiner.loss(verts, expr, seq.name, batch.frames)}
        _step(opt_photo, losses["photo"])
    else:
        losses, _ = vertex_loss(model, batch)
        _step(opt_motion, losses["vertices"])
    return {k: float(v.detach()) for k, v in losses.items()}


def _step(opt: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()


def predict_offsets(model: SpeechModel, waveform: np.ndarray, n_frames: int) -> np.ndarray:
    """(T, V, 3) float32 vertex offsets (metres) from the template for a 16 kHz waveform."""
    model.eval()
    with torch.no_grad():
        out = model(torch.from_numpy(np.ascontiguousarray(waveform, np.float32))[None], n_frames)
    return out.offsets[0].numpy()
