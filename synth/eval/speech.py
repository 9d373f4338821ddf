"""`gsdata eval --stage speech`: the speech model on the test split against the rig's true motion.

eval_split says which split was scored: the test split, else the val split, else (a rig of a few sentences holds
none out, as the CI rig's three with one flagged take) the train split, whose numbers are then fits to what the
model trained on, not generalisation.

Truth is the synthetic performance posed canonically (expression, jaw, eyes; no head pose) with the root's
head model, as the model is trained. Metrics (mm unless named):
- lve_mm: FaceFormer's lip vertex error, per frame the largest lip-vertex L2 error, mean over frames;
  lve_sq_mm2 the same with the squared error (CodeTalker's code).
- vertex_error_mm: mean L2 error over all vertices and frames.
- fdd_mm2: CodeTalker's upper-face dynamics deviation: per upper-face vertex the std over time of
  |v_t - template|^2, mean over vertices, truth minus prediction.
- lip_open_corr: Pearson correlation of predicted and true lip opening over the test frames.
- bilabial_closure_rate: share of /p b m/ phones of the root's alignment during which the predicted lip
  opening falls within CLOSED_MM of the rest opening (true_bilabial_closure_rate: the same for the truth).
- av_offset_frames: the lag (frames, prediction after truth positive) maximising the cross-correlation of
  predicted and true lip opening.
- lve_ridge_mm, vertex_error_ridge_mm: the MFCC ridge baseline, trained on the train split in the same run.
- psnr, ssim, lpips (VGG16 LPIPS v0.1): the paper's Table 3 protocol, the predicted animation of each
  eval_split sequence rendered through the trained avatar (with step (b)'s colour MLP and latents when it ran)
  on the avatar's held-out camera against the captured frames, the avatar evaluator's metric functions; over
  photo_frames frames (LPIPS on lpips_frames of them, evenly spaced); null with photo_reason without a trained
  avatar or without captured frames of those sequences on that camera.
- lse_d / lse_c / lse_offset_frames: SyncNet's LSE-D, LSE-C and audio-visual offset (25 fps frames) of the
  predicted test animation, the mesh shaded from the frontal virtual view of `gsdata animate`, by
  syncnet_python's protocol (training.speech.lipsync), mean over test sequences (offset: median); null with
  lse_reason when no SyncNet weights are configured ([eval.speech] syncnet_weights, $GSDATA_SYNCNET_WEIGHTS),
  the file is not syncnet_v2's, or no test clip is long enough.
With ablate=True the model is retrained without the alignment mask, without audio fine-tuning and without
wrinkle features (lve_no_alignment_mask_mm, ...), with the trained model's config otherwise.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

import numpy as np

from gsdata.layout import Layout
from gsdata.step import ItemFilter
from synth.eval.ablation import AblateOptions, Ablation
from synth.eval.config import EvalConfig
from synth.eval.speech_ridge import RidgeBaseline, frame_windows
from synth.truth import TruthLayout

CLOSED_MM = 1.0
"""A bilabial closes when the lip opening comes within this of the rest opening (mm)."""
MAX_LAG = 8
"""Lags searched for the audio-visual offset (frames each way)."""
RIDGE_CONTEXT = 5
"""MFCC frames either side of a video frame in the baseline's window."""
RIDGE_ALPHA = 10.0
BILABIALS = ("P", "B", "M")
LPIPS_FRAMES = 16
"""Table 3's LPIPS is scored on at most this many frames, evenly spaced (VGG16 LPIPS is costly on CPU)."""
ABLATIONS = (Ablation("no_alignment_mask", "w/o alignment mask", {"model.alignment_mask": False}),
             Ablation("no_audio_finetune", "w/o audio finetune", {"audio.train_encoder": False}),
             Ablation("no_wrinkle_features", "w/o wrinkle features", {"model.wrinkle_features": False}))
"""Table 4's ablations (the photometric one needs the avatar) as changes to the trained config."""


def lip_axis(template: np.ndarray, lips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Central upper-lip and lower-lip vertex ids (the middle half of the mouth's width)."""
    p = template[lips]
    cx, cy = p[:, 0].mean(), p[:, 1].mean()
    central = np.abs(p[:, 0] - cx) < 0.25 * np.ptp(p[:, 0])
    return lips[central & (p[:, 1] > cy)], lips[central & (p[:, 1] <= cy)]


def lip_opening(v: np.ndarray, upper: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """(T,) mm between the mean heights of the central upper and lower lip."""
    return (v[:, upper, 1].mean(1) - v[:, lower, 1].mean(1)) * 1000.0


def lve(pred: np.ndarray, gt: np.ndarray, lips: np.ndarray) -> tuple[float, float]:
    d = np.linalg.norm(pred[:, lips] - gt[:, lips], axis=-1) * 1000.0
    return float(d.max(1).mean()), float((d ** 2).max(1).mean())


def fdd(pred: np.ndarray, gt: np.ndarray, template: np.ndarray, upper: np.ndarray) -> float:
    motion = lambda v: ((((v[:, upper] - template[upper]) * 1000.0) ** 2).sum(-1)).std(0).mean()  # noqa: E731
    return float(motion(gt) - motion(pred))


def best_lag(pred: np.ndarray, gt: np.ndarray) -> int:
    z = lambda x: (x - x.mean()) / (x.std() + 1e-9)  # noqa: E731
    p, g = z(pred), z(gt)
    scores = {lag: float(np.mean(p[max(lag, 0):len(p) + min(lag, 0)] * g[max(-lag, 0):len(g) - max(lag, 0)]))
              for lag in range(-MAX_LAG, MAX_LAG + 1)}
    return max(scores, key=scores.get)


def bilabial_frames(layout: Layout, subject: str, sequence: str, meta, frames: np.ndarray) -> list[np.ndarray]:
    """Per /p b m/ phone of the alignment the rows of `frames` it covers (at least the nearest one)."""
    import json

    path = layout.alignment_file(subject, sequence)
    if not path.is_file():
        return []
    phones = json.loads(path.read_text()).get("phones", [])
    offset, drift = (meta.sync.offset_s, meta.sync.drift_ppm) if meta.sync else (0.0, 0.0)
    out = []
    for p in phones:
        if p["label"].rstrip("012").upper() not in BILABIALS:
            continue
        a, b = ((np.array([p["start_s"], p["end_s"]]) - offset) / (1 + drift * 1e-6) * meta.fps) - frames[0]
        rows = np.arange(int(np.floor(a)), int(np.ceil(b)) + 1)
        rows = rows[(rows >= 0) & (rows < len(frames))]
        if len(rows):
            out.append(rows)
    return out


@dataclasses.dataclass
class TestSequence:
    name: str
    waveform: np.ndarray
    gt: np.ndarray
    bilabials: list[np.ndarray]
    ridge_features: np.ndarray


def _truth_vertices(truth: TruthLayout, take: str, frames: np.ndarray, poser) -> np.ndarray:
    with np.load(truth.flame(take)) as d:
        return poser.pose(d["shape"], d["expr"][frames], d["jaw_pose"][frames], d["eyes_pose"][frames])


def _scores(preds: list[np.ndarray], tests: list[TestSequence], subject, suffix: str = "") -> dict[str, float]:
    upper, lower = lip_axis(subject.template, subject.lips)
    lv, lv2, ve, fd, op_p, op_g = [], [], [], [], [], []
    closed, true_closed, lags = [], [], []
    rest = lip_opening(subject.template[None], upper, lower)[0]
    for pred, t in zip(preds, tests):
        a, b = lve(pred, t.gt, subject.lips)
        lv.append(a)
        lv2.append(b)
        ve.append(float(np.linalg.norm(pred - t.gt, axis=-1).mean() * 1000.0))
        fd.append(fdd(pred, t.gt, subject.template, subject.upper_face))
        po, go = lip_opening(pred, upper, lower), lip_opening(t.gt, upper, lower)
        op_p.append(po)
        op_g.append(go)
        lags.append(best_lag(po, go))
        closed += [bool(po[r].min() <= rest + CLOSED_MM) for r in t.bilabials]
        true_closed += [bool(go[r].min() <= rest + CLOSED_MM) for r in t.bilabials]
    p, g = np.concatenate(op_p), np.concatenate(op_g)
    out = {f"lve{suffix}_mm": float(np.mean(lv)), f"vertex_error{suffix}_mm": float(np.mean(ve))}
    if suffix:
        return out
    return {**out, "lve_sq_mm2": float(np.mean(lv2)), "fdd_mm2": float(np.mean(fd)),
            "lip_open_corr": float(np.corrcoef(p, g)[0, 1]) if p.std() > 0 and g.std() > 0 else float("nan"),
            "bilabial_closure_rate": float(np.mean(closed)) if closed else float("nan"),
            "true_bilabial_closure_rate": float(np.mean(true_closed)) if true_closed else float("nan"),
            "bilabials": len(closed), "av_offset_frames": int(round(float(np.median(lags)))),
            "test_sequences": len(tests), "test_frames": int(len(p))}


def evaluate(layout: Layout, gt: Path, flt: ItemFilter, ablate: AblateOptions | None = None,
             config: EvalConfig | None = None) -> dict[str, float | bool | str | None]:
    from gsdata.records.sequence import read_sequence_meta
    from training.speech.artifact import load_trained
    from training.speech.audio import load_waveform
    from training.speech.data import CanonicalPoser, frame_clock_audio, load_sequence, read_splits
    from training.speech.paths import trained_model_file

    truth = TruthLayout(Path(gt))
    poser = CanonicalPoser(layout)
    subjects = [s for s in layout.subjects() if trained_model_file(layout, s).is_file()
                and (not flt.subjects or s in flt.subjects)]
    if not subjects:
        raise FileNotFoundError(f"{layout.root}: no subject has a trained speech model (gsdata train --stage speech)")
    metrics: dict[str, float | bool | None] = {}
    for s in subjects:  # the paper trains one model per subject; the metrics are of the first
        trained = load_trained(trained_model_file(layout, s))
        rate, fps = trained.config.audio.sample_rate, trained.fps
        splits = read_splits(layout, s)
        # Held-out sentences when the splits have them; a rig of a few sentences (the CI rig's 3, one of them a
        # flagged take) holds none out, and then the train split is scored, said so in eval_split.
        split, names = next(((k, splits[k]) for k in ("test", "val", "train") if splits[k]), ("test", []))
        tests = []
        for q in names:
            meta = read_sequence_meta(layout, s, q)
            frames = np.arange(meta.n_frames)
            if not meta.take or not truth.flame(meta.take).is_file():
                continue
            samples = load_waveform(layout.audio_speech(s, q), rate)
            sync = (meta.sync.offset_s, meta.sync.drift_ppm) if meta.sync else (0.0, 0.0)
            wave = frame_clock_audio(samples, rate, *sync, 0, len(frames), fps)
            tests.append(TestSequence(q, wave, _truth_vertices(truth, meta.take, frames, poser),
                                      bilabial_frames(layout, s, q, meta, frames),
                                      frame_windows(wave, rate, len(frames), fps, RIDGE_CONTEXT)))
        if not tests:
            raise ValueError(f"{layout.splits_file(s)}: no {split} sequence with ground truth")
        metrics["eval_split"] = split
        metrics.update(_scores([trained.vertices(t.waveform, len(t.gt)) for t in tests], tests, trained.subject))
        train_seqs = [load_sequence(layout, s, q, poser, trained.config) for q in splits["train"]]
        ridge = RidgeBaseline.fit([frame_windows(q.waveform, rate, q.n_frames, fps, RIDGE_CONTEXT) for q in train_seqs],
                                  [q.vertices - trained.subject.template for q in train_seqs], RIDGE_CONTEXT,
                                  RIDGE_ALPHA)
        metrics.update(_scores([trained.subject.template + ridge.predict(t.ridge_features) for t in tests], tests,
                               trained.subject, "_ridge"))
        metrics["lve_vs_ridge"] = metrics["lve_mm"] / metrics["lve_ridge_mm"]
        metrics.update(photometric(layout, s, trained, names))
        metrics.update(_lip_sync(trained, tests, poser.model.region("face"), config or EvalConfig()))
        metrics["wav2vec2_pretrained"] = trained.model.audio.source.pretrained
        if ablate is not None:
            metrics.update(_ablations(train_seqs, tests, trained))
        break
    return metrics


def _lip_sync(trained, tests: list[TestSequence], face_ids: np.ndarray,
              config: EvalConfig) -> dict[str, float | int | str | None]:
    """LSE-D / LSE-C / offset of the predicted test animations, or None for each and lse_reason."""
    from gsdata import console
    from training.speech.animate import shaded_frames, virtual_view
    from training.speech.lipsync import project_boxes, score_clip
    from training.speech.syncnet import ENV_WEIGHTS, SyncNetWeightsError, load_syncnet, syncnet_weights

    empty = {"lse_d": None, "lse_c": None, "lse_offset_frames": None}
    path = syncnet_weights(config.speech.syncnet_weights)
    if path is None:
        return {**empty, "lse_reason": f"no SyncNet weights configured ([eval.speech] syncnet_weights or "
                                       f"${ENV_WEIGHTS}: syncnet_python's syncnet_v2.model)"}
    try:
        net = load_syncnet(path)
    except (OSError, SyncNetWeightsError) as exc:
        console.say(f"speech: LSE-D / LSE-C not measured: {exc}")
        return {**empty, "lse_reason": str(exc)}
    scores, short = [], []
    for t in tests:
        verts = trained.vertices(t.waveform, len(t.gt))
        view = virtual_view(trained.subject.template.mean(0), len(verts), orbit=False)
        frames = np.stack(shaded_frames(verts, trained.subject.faces, view))
        try:
            scores.append(score_clip(net, frames, project_boxes(verts, face_ids, view), trained.fps, t.waveform,
                                     trained.config.audio.sample_rate))
        except ValueError as exc:
            short.append(f"{t.name}: {exc}")
    if not scores:
        return {**empty, "lse_reason": "no test clip could be scored: " + "; ".join(short)}
    return {"lse_d": float(np.mean([s.lse_d for s in scores])), "lse_c": float(np.mean([s.lse_c for s in scores])),
            "lse_offset_frames": int(np.median([s.offset_frames for s in scores])), "lse_sequences": len(scores)}


def _ablations(train_seqs, tests, trained) -> dict[str, float]:
    from training.speech.artifact import TrainedSpeech
    from training.speech.train import train

    out = {}
    for ablation in ABLATIONS:
        config = ablation.apply(trained.config)
        with tempfile.TemporaryDirectory() as tmp:
            model, stats, _ = train(train_seqs, trained.subject, trained.fps, config, Path(tmp) / "ck.pt",
                                    label=f"ablation {ablation.name}")
        variant = TrainedSpeech(model, stats, trained.subject, trained.fps, config)
        out.update(_scores([variant.vertices(t.waveform, len(t.gt)) for t in tests], tests, trained.subject,
                           f"_{ablation.name}"))
    return out


PHOTO_NULL = {"psnr": None, "ssim": None, "lpips": None, "photo_frames": 0, "lpips_frames": 0}


def photometric(layout: Layout, subject: str, trained, names: list[str]) -> dict[str, float | int | str | None]:
    """Table 3: PSNR / SSIM / LPIPS of the predicted animation of sequences ``names`` rendered through the
    subject's avatar on its held-out camera, against the captured frames (null with the reason otherwise)."""
    import torch

    from gsdata.records.sequence import read_sequence_meta
    from training.avatar.evaluate import Scores, ViewScore, spread
    from training.avatar.losses import psnr, ssim
    from training.perceptual.lpips import LPIPS
    from training.speech.audio import load_waveform
    from training.speech.data import frame_clock_audio
    from training.speech.paths import avatar_dir
    from training.speech.photometric import AvatarRig, has_avatar

    if not has_avatar(layout, subject):
        return {**PHOTO_NULL, "photo_reason": f"{avatar_dir(layout, subject)}: no trained Gaussian avatar with a "
                                              "colour MLP (and its GaussianAvatars export) to render"}
    rig = AvatarRig.of(layout, subject)
    rig.check_mesh(len(trained.subject.template), str(layout.flame_model_dir))
    rate = trained.config.audio.sample_rate
    shots = []  # (canonical vertices, expression, view) of each held-out frame
    for q in names:
        meta = read_sequence_meta(layout, subject, q)
        views = {f: rig.views(q, f, held_out=True) for f in range(meta.n_frames)}
        if not any(views.values()):
            continue
        sync = (meta.sync.offset_s, meta.sync.drift_ppm) if meta.sync else (0.0, 0.0)
        wave = frame_clock_audio(load_waveform(layout.audio_speech(subject, q), rate), rate, *sync, 0,
                                 meta.n_frames, trained.fps)
        verts, expr = trained.motion(wave, meta.n_frames)
        shots += [(verts[f], expr[f], v) for f, vs in views.items() for v in vs]
    if not shots:
        return {**PHOTO_NULL, "photo_reason": f"{rig.folder.root}: no captured frame of sequences "
                                              f"{', '.join(names)} on the held-out camera {rig.held_out_camera}"}
    net, with_lpips, scores = LPIPS("vgg"), spread(len(shots), LPIPS_FRAMES), []
    for i, (v, e, view) in enumerate(shots):
        with torch.no_grad():
            rendered = rig.draw_view(torch.from_numpy(v), torch.from_numpy(e), view).clamp(0, 1)
            target = rig.frames.image(view)[0]
            pair = [x.permute(2, 0, 1)[None].contiguous() for x in (rendered, target)]
            distance = {"vgg": float(net(*pair)[0])} if i in with_lpips else {}
        scores.append(ViewScore(view, psnr(rendered, target), float(ssim(rendered, target)), distance))
    result = Scores(tuple(scores))
    return {"psnr": result.psnr, "ssim": result.ssim, "lpips": result.lpips("vgg"), "photo_frames": len(shots),
            "lpips_frames": result.lpips_views, "photo_camera": rig.held_out_camera,
            "photo_colour": "refined by step (b)" if rig.refined else "the avatar's own", "photo_reason": None}
