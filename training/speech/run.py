"""The speech step's work for one subject: read the splits' sequences, train, write model.pt and a report."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from gsdata.atomic import write_bytes
from gsdata.config import params_hash
from gsdata.layout import Layout
from gsdata.step import RunContext
from training.speech.config import SpeechConfig
from training.speech.data import CanonicalPoser, SpeechDataError, load_sequence, read_splits, subject_shape


def load_split(layout: Layout, subject: str, poser: CanonicalPoser, names: list[str], config: SpeechConfig,
               warnings: list[str]):
    """The split's sequences that can be read; the others are named in the warnings and left out."""
    seqs = []
    for q in names:
        try:
            seqs.append(load_sequence(layout, subject, q, poser, config))
        except (SpeechDataError, ValueError, OSError) as exc:
            warnings.append(f"sequence {q} left out: {exc}")
    return seqs


def train_subject(ctx: RunContext) -> None:
    """The speech step's run: train, write model.pt into the step's staged output, report."""
    from training.speech.paths import trained_model_file

    layout, s = ctx.layout, ctx.item.subject
    splits = read_splits(layout, s)
    if not splits["train"]:
        # a data state, not a failure: say why in the output folder and the report, and train nothing
        reason = (f"{layout.splits_file(s)}: the train split is empty (its 'excluded' list says why); "
                  f"no speech model is trained for {s}")
        folder = ctx.out(trained_model_file(layout, s)).parent
        folder.mkdir(parents=True, exist_ok=True)
        write_bytes(folder / "untrained.json", json.dumps({"subject": s, "reason": reason}, indent=2).encode())
        ctx.report(metrics={"trained": False}, warnings=[reason])
        return
    metrics, warnings = fit_subject(layout, s, ctx.params.speech, ctx.out(trained_model_file(layout, s)),
                                    ctx.threads(0))
    ctx.report(metrics=metrics, warnings=warnings)


def fit_subject(layout: Layout, s: str, config: SpeechConfig, model_path: Path,
                threads: int) -> tuple[dict[str, float | int | bool | None], list[str]]:
    """Train subject s's model on its train split (resuming a checkpoint of the same config), write it to
    model_path; the metrics and warnings of the run."""
    import torch

    from gsdata.records.sequence import read_sequence_meta
    from training.speech.artifact import save_trained
    from training.speech.paths import resume_checkpoint
    from training.speech.train import train

    torch.set_num_threads(threads)
    splits = read_splits(layout, s)
    if not splits["train"]:
        raise SpeechDataError(f"{layout.splits_file(s)}: the train split is empty")
    poser = CanonicalPoser(layout)
    warnings: list[str] = []
    train_seqs = load_split(layout, s, poser, splits["train"], config, warnings)
    if not train_seqs:
        raise SpeechDataError(f"{layout.splits_file(s)}: no train sequence could be read: {'; '.join(warnings)}")
    subject = poser.subject(subject_shape(layout, s, train_seqs[0].name))
    fps = read_sequence_meta(layout, s, train_seqs[0].name).fps
    if all(q.wrinkle is None for q in train_seqs):
        warnings.append("no frames to take wrinkle features from: the Wrinkle Encoder trains without Eq. 10")
    refiner = _refiner(layout, s, config, subject, [q.name for q in train_seqs], warnings)
    # a run with another avatar (or none) does not resume this one's checkpoint: step (b) refines that avatar
    key = params_hash(config)
    if refiner is not None:
        key = hashlib.sha256((key + refiner.rig.identity).encode()).hexdigest()
    ckpt = resume_checkpoint(layout, s, key)
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    model, stats, result = train(train_seqs, subject, fps, config, ckpt, refiner=refiner, label=f"speech {s}")
    if not result.photo:
        warnings.append("no trained Gaussian avatar: step (b) (L_photo, colour MLP and latents) is off; "
                        "the alternating phase trains L_vertices only")
    elif refiner.steps == 0:
        warnings.append("step (b) ran no iteration (schedule.alternating_iterations < 2): the avatar's colour "
                        "MLP and latents are not refined")
    else:
        from training.speech.paths import REFINED_COLOUR_FILE
        from training.speech.photometric import save_colour

        save_colour(refiner.rig, model_path.parent / REFINED_COLOUR_FILE)
    if not model.audio.source.pretrained:
        warnings.append(model.audio.detail)
    val_seqs = load_split(layout, s, poser, splits["val"], config, warnings)
    val = _val_error_mm(model, val_seqs, subject)
    save_trained(model_path, model, stats, subject, fps, config)
    return ({"iterations": result.iterations, "seconds": result.seconds,
                        "seconds_per_iteration": result.seconds_per_iteration, "train_sequences": len(train_seqs),
                        "val_sequences": len(val_seqs), "val_vertex_error_mm": val,
                        "photo_iterations": refiner.steps if refiner is not None else 0,
                        "wav2vec2_pretrained": model.audio.source.pretrained, "photo_step": result.photo,
                        "resumed_from": result.resumed_from,
                        **{f"loss_{k}": v for k, v in result.losses.items()}}, warnings)


def _refiner(layout: Layout, s: str, config: SpeechConfig, subject, names: list[str], warnings: list[str]):
    """Step (b)'s refiner on subject s's trained avatar, or None without one."""
    from training.speech.photometric import AvatarRefiner, AvatarRig, has_avatar

    if not has_avatar(layout, s):
        return None
    rig = AvatarRig.of(layout, s, refined=False)
    rig.check_mesh(len(subject.template), str(layout.flame_model_dir))
    sched = config.schedule
    refiner = AvatarRefiner(rig, sched.photo_frames, sched.photo_views, sched.seed)
    missing = [q for q in names if not refiner.covers(q)]
    if missing:
        warnings.append(f"train sequences {', '.join(missing)} have no frames in {rig.folder.root}: step (b) "
                        "skips them (their alternating iterations train L_vertices)")
    return refiner


def _val_error_mm(model, seqs, subject) -> float | None:
    from training.speech.train import predict_offsets

    if not seqs:
        return None
    errs = []
    for q in seqs:
        pred = subject.template + predict_offsets(model, q.waveform, q.n_frames)
        errs.append(float(np.linalg.norm(pred - q.vertices, axis=-1).mean()) * 1000)
    return float(np.mean(errs))
