"""What the track steps do with the dataset: gather observations, fit, write the files and reports."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from gsdata import atomic, schema
from gsdata.layout import Layout
from gsdata.media.image import encode_png
from gsdata.records.cameras import read_cameras_json, subject_cameras_in_order
from gsdata.records.sequence import read_sequence_meta, sequence_cameras
from gsdata.step import RunContext
from tracking.fitting.config import TrackConfig
from tracking.fitting.fit import Fitter, SubjectFit
from tracking.fitting.formats import read_tracking_npz, write_flame_param, write_tracking_npz
from tracking.fitting.gaussian_avatars import ExportSequence, export_gaussian_avatars
from tracking.fitting.model import SYNTHETIC_NOTE, HeadModel, read_model
from tracking.fitting.objective import FrameRef
from tracking.fitting.observations import SequenceObservations, load_observations
from tracking.fitting.params import FlameSequence
from tracking.fitting.qa import frame_qa, overlay_tile
from tracking.fitting.supplied import posed_vertices, read_supplied
from tracking.fitting.views import make_views
from tracking.landmarks.sheet import TILE_WIDTH, contact_sheet

Progress = Callable[[str, int, int], None]
MIN_VIEWS = 2
"""Views with a valid frame a frame needs to be a shape frame."""
CROPPED_FOREGROUND_WARN = 0.001
"""Share of a view's matte mass the GaussianAvatars resampling may leave outside the frame before a warning."""


def sequence_observations(layout: Layout, s: str, q: str, config: TrackConfig) -> SequenceObservations:
    meta = read_sequence_meta(layout, s, q)
    serials = sequence_cameras(layout, s, q)
    cameras = subject_cameras_in_order(layout, s, serials)
    views = make_views(list(zip(serials, cameras, strict=True)), config.downscale)
    valid = {c: meta.frames[c].valid for c in serials if c in meta.frames}
    return load_observations(layout, s, q, views, valid, meta.n_frames, config.w_landmark_contour)


def shape_frames(sequences: list[SequenceObservations], count: int) -> list[FrameRef]:
    """``count`` frames spread evenly over the sequences' usable frames (enough valid views and inner
    3D landmarks), alternating between sequences."""
    pools = []
    for obs in sequences:
        inner = np.isfinite(obs.lmk3d[:, 17:]).all(-1).sum(1)
        usable = np.flatnonzero((obs.valid.sum(0) >= MIN_VIEWS) & (inner >= 40))
        pools.append((obs, usable))
    pools = [(o, u) for o, u in pools if len(u)]
    if not pools:
        raise ValueError("no frame of any sequence has two valid views and triangulated landmarks")
    refs = []
    per = [count // len(pools) + (1 if i < count % len(pools) else 0) for i in range(len(pools))]
    for (obs, usable), n in zip(pools, per, strict=True):
        if n:
            picks = usable[np.linspace(0, len(usable) - 1, n + 2)[1:-1].round().astype(int)]
            refs += [FrameRef(obs, int(t)) for t in np.unique(picks)]
    return refs


def _threads(n: int) -> None:
    import torch

    torch.set_num_threads(max(1, n))


def fit_subject(layout: Layout, s: str, config: TrackConfig, progress: Progress, threads: int = 1
                ) -> tuple[SubjectFit, dict, list[str]]:
    _threads(threads)
    model = read_model(layout.flame_model_dir)
    sequences = [sequence_observations(layout, s, q, config) for q in layout.sequences(s)]
    refs = shape_frames(sequences, config.shape_frames)
    fitter = Fitter(model, config, progress)
    start = time.perf_counter()
    fit, _ = fitter.fit_subject(refs)
    metrics = {"shape_frames": len(refs), "seconds": time.perf_counter() - start,
               "shape_norm": float(np.linalg.norm(fit.shape)), "skipped_steps": fitter.skipped_steps,
               "landmark_offset_mm_mean": float(np.linalg.norm(fit.landmark_offsets, axis=1).mean() * 1000.0)}
    warnings = [SYNTHETIC_NOTE] if model.synthetic else []
    return fit, metrics, warnings


def track_sequence(ctx: RunContext, progress: Progress) -> None:
    layout, config = ctx.layout, ctx.params
    s, q = ctx.item.subject, ctx.item.sequence
    _threads(ctx.threads(config.threads))
    model = read_model(layout.flame_model_dir)
    subject = SubjectFit.load(layout.subject_fit(s))
    if subject.flame_version != model.version:
        raise ValueError(f"{layout.subject_fit(s)}: fitted with FLAME {subject.flame_version}, the model in "
                         f"{layout.flame_model_dir} is {model.version}; rerun track-subject")
    obs = sequence_observations(layout, s, q, config)
    refs = [FrameRef(obs, t) for t in range(obs.n_frames)]
    fitter = Fitter(model, config, progress)
    start = time.perf_counter()
    seq = fitter.track_sequence(refs, subject)
    seconds = time.perf_counter() - start
    vertices, landmarks = fitter.posed(seq)
    qa = frame_qa(vertices, landmarks, fitter.faces, refs, subject.albedo, subject.sh)
    flagged = qa.flagged(config)

    summary = qa.summary()
    write_tracking(ctx, model, seq, vertices, fitter.faces,
                   qa={"flagged_frames": [int(seq.frames[i]) for i in flagged],
                       **{k: v for k, v in summary.items() if v is not None}})
    sheet = layout.report("track", s, q, suffix=".png")
    _write_sheet(ctx.out(sheet), obs, vertices, fitter, config)
    warnings = [SYNTHETIC_NOTE] if model.synthetic else []
    if flagged:
        warnings.append(f"{len(flagged)} of {seq.n_frames} frames fail a QA threshold: "
                        f"{[int(seq.frames[i]) for i in flagged][:20]}")
    ctx.report(metrics={"frames": seq.n_frames, "seconds": seconds, "seconds_per_frame": seconds / max(seq.n_frames, 1),
                        "flagged_frames": len(flagged), "skipped_steps": fitter.skipped_steps, **summary},
               warnings=warnings, pictures=[sheet],
               details={"per_frame": {"lmk_reproj_px": _listed(qa.lmk_reproj_px),
                                      "silhouette_iou": _listed(qa.silhouette_iou),
                                      "photometric": _listed(qa.photometric)}})


def write_tracking(ctx: RunContext, model: HeadModel, seq: FlameSequence, vertices: np.ndarray, faces: np.ndarray,
                   **manifest: object) -> None:
    """A sequence's tracking outputs: NeRSemble tracking.npz, the posed mesh, GaussianAvatars flame_param per
    frame and manifest.json (`manifest`: its fields beyond the common ones, such as qa or source)."""
    layout, s, q = ctx.layout, ctx.item.subject, ctx.item.sequence
    write_tracking_npz(ctx.out(layout.tracking_npz(s, q)), seq)
    # The posed mesh, for viewers and reports that cannot pose FLAME themselves (they sit below tracking/).
    np.savez_compressed(ctx.out(layout.tracking_mesh(s, q)), vertices=vertices.astype(np.float32),
                        faces=np.asarray(faces, np.int32), frames=np.asarray(seq.frames, np.int32))
    pad = {} if model.synthetic else {"n_shape": 300, "n_expr": 100}
    files = [layout.relative(layout.tracking_npz(s, q))]
    for i, frame in enumerate(seq.frames):
        path = layout.flame_param(s, q, int(frame))
        write_flame_param(ctx.out(path), seq, i, n_vertices=model.assets.n_vertices, **pad)
        files.append(layout.relative(path))
    schema.write(ctx.out(layout.tracking_manifest(s, q)), "tracking-manifest", {
        "subject": s, "sequence": q, "flame_version": model.version, "n_frames": seq.n_frames,
        "n_shape": int(seq.shape.shape[0]), "n_expr": seq.n_expr, "teeth": "teeth" in model.assets.masks,
        "files": files, **manifest})


def supplied_sequence(ctx: RunContext, path: Path, source: str) -> None:
    """The `track-supplied` step: a sequence's tracking from the file its recording supplied, marked by source."""
    layout, s, q = ctx.layout, ctx.item.subject, ctx.item.sequence
    model = read_model(layout.flame_model_dir)
    seq = read_supplied(path, read_sequence_meta(layout, s, q).n_frames, model)
    write_tracking(ctx, model, seq, posed_vertices(model, seq), model.assets.f, source=source)
    ctx.report(metrics={"frames": seq.n_frames},
               warnings=[f"tracking supplied with the recording ({source}): not fitted to the images; such a root "
                         f"is a fixture and is never released", *([SYNTHETIC_NOTE] if model.synthetic else [])],
               details={"supplied": str(path), "source": source})


def _listed(x: np.ndarray) -> list[float | None]:
    return [float(v) if np.isfinite(v) else None for v in x]


def _write_sheet(path: Path, obs: SequenceObservations, vertices: np.ndarray, fitter: Fitter,
                 config: TrackConfig) -> None:
    import cv2

    frame = config.sequence.sheet_frame if config.sequence.sheet_frame is not None else obs.n_frames // 2
    frame = min(max(frame, 0), obs.n_frames - 1)
    tiles = []
    for c, view in enumerate(obs.views):
        image = obs.image(c, frame)
        if image is None:
            image = np.zeros((view.height, view.width, 3), np.float32)
        tile = overlay_tile(image, obs.matte(c, frame), vertices[frame], fitter.faces, view,
                            f"{view.serial} frame {frame}")
        scale = TILE_WIDTH / tile.shape[1]
        tiles.append(cv2.resize(tile, (TILE_WIDTH, int(round(tile.shape[0] * scale))), interpolation=cv2.INTER_AREA))
    atomic.write_bytes(path, encode_png(contact_sheet(tiles), path))


def export_subject(ctx: RunContext) -> None:
    layout, config = ctx.layout, ctx.params
    s = ctx.item.subject
    cameras = read_cameras_json(layout.cameras_file(s))
    sequences = []
    serials: list[str] = []
    for q in layout.sequences(s):
        if not layout.tracking_npz(s, q).is_file():
            continue
        for c in sequence_cameras(layout, s, q):
            if c not in serials and c in cameras:
                serials.append(c)
        sequences.append(ExportSequence(
            name=q, params=read_tracking_npz(layout.tracking_npz(s, q)),
            image_path=lambda c, t, q=q: layout.image(s, q, c, t),
            matte_path=lambda c, t, q=q: layout.matte(s, q, c, t)))
    used = {c: cameras[c] for c in serials}
    val = config.export.val_camera or frontal_camera(used)
    splits = schema.read(layout.splits_file(s), "splits")
    test = set(splits.get("test", []))
    model = read_model(layout.flame_model_dir)
    pad = {"n_shape": None, "n_expr": None} if model.synthetic else {}
    summary = export_gaussian_avatars(ctx.out(layout.export_dir(s, "gaussianavatars")), used, sequences,
                                      val_camera=val, test_sequences=test, n_vertices=model.assets.n_vertices,
                                      **pad)
    warnings = [f"{len(summary.skipped)} frame(s) skipped (see details)"] if summary.skipped else []
    if summary.cropped_foreground > CROPPED_FOREGROUND_WARN:
        warnings.append(f"up to {100 * summary.cropped_foreground:.1f}% of a view's foreground falls outside the "
                        f"frame resampled to GaussianAvatars' centred camera")
    ctx.report(metrics={"timesteps": summary.n_timesteps, **{f"frames_{k}": v for k, v in summary.counts.items()},
                        "skipped": len(summary.skipped), "cropped_foreground_max": summary.cropped_foreground},
               warnings=warnings,
               details={"val_camera": val, "test_sequences": sorted(test),
                        "skipped": [dataclasses.asdict(k) for k in summary.skipped[:200]]})


def frontal_camera(cameras: dict) -> str:
    """The camera looking most directly along the rig's mean viewing direction (the frontal one)."""
    axes = {s: c.world_2_cam.matrix[2, :3] for s, c in cameras.items()}
    mean = np.mean(list(axes.values()), axis=0)
    return max(axes, key=lambda s: float(axes[s] @ mean))
