"""The `gsdata track` stage: the head model (`flame-model`), the subject's shape, albedo and lighting
(`track-subject`), every frame of every sequence (`track`), and the GaussianAvatars export (`track-export`)."""

from __future__ import annotations

import os
from pathlib import Path

from gsdata.layout import Layout
from gsdata.registry import Stage
from gsdata.step import Item, RunContext, Step
from tracking.fitting.config import TrackConfig

CODE_VERSION = "2"


MODEL_FIELDS = ("flame_dir", "teeth")
SEQUENCE_FIELDS = ("frame_steps", "global_epochs", "global_batch", "global_steps", "frame_lr_scale",
                   "global_lr_scale", "qa_lmk_px",
                   "qa_silhouette_iou", "qa_photo", "sheet_frame")
"""Fields only sequential tracking, its global refinement and QA read (track-subject ignores them)."""
EXPORT_FIELDS = ("val_camera",)


def _only(params: dict, fields: tuple[str, ...]) -> dict:
    return {k: v for k, v in params.items() if k in fields}


class FlameModel(Step):
    name = "flame-model"
    help = "the head model tracking fits: the configured FLAME folder with teeth, or the synthetic FLAME-format head"
    version = CODE_VERSION
    config = TrackConfig

    def key_params(self, params: dict) -> dict:
        return _only(params, MODEL_FIELDS)

    def inputs(self, layout: Layout, item: Item, params: TrackConfig) -> list[Path]:
        folder = configured_flame_dir(params)
        return [folder] if folder is not None else []

    def outputs(self, layout: Layout, item: Item, params: TrackConfig) -> list[Path]:
        return [layout.flame_model_dir]

    def run(self, ctx: RunContext) -> None:
        from tracking.fitting.model import prepare_model, write_model

        p = ctx.params
        model = prepare_model(configured_flame_dir(p), p.teeth)
        write_model(model, ctx.out(ctx.layout.flame_model_dir))
        warnings = [model.source] if model.synthetic else []
        ctx.report(metrics={"n_vertices": model.assets.n_vertices, "n_faces": model.assets.n_faces,
                            "n_shape": model.assets.n_shape, "n_expr": model.assets.n_expr},
                   warnings=warnings, details={"version": model.version, "source": model.source})


def configured_flame_dir(params: TrackConfig) -> Path | None:
    """The FLAME folder: the config's flame_dir, else $GSDATA_FLAME_DIR, else None (the synthetic model)."""
    if params.flame_dir is not None:
        return Path(params.flame_dir)
    env = os.environ.get("GSDATA_FLAME_DIR")
    return Path(env) if env else None


def _sequence_inputs(layout: Layout, s: str, q: str, downscale: int) -> list[Path]:
    from tracking.landmarks.stage import sequence_cameras

    cams = sequence_cameras(layout, s, q)
    return [layout.sequence_meta(s, q), layout.landmarks_3d(s, q),
            *(layout.landmarks_2d(s, q, c) for c in cams),
            *(layout.images_dir(s, q, c, downscale) for c in cams),
            *(layout.mattes_dir(s, q, c) for c in cams)]


class TrackSubject(Step):
    name = "track-subject"
    help = "FLAME shape, per-vertex albedo and SH lighting of a subject from frames spread over its sequences"
    version = CODE_VERSION
    axes = ("subject",)
    config = TrackConfig
    after = ("flame-model", "landmarks-3d", "matte", "calibrate")

    def key_params(self, params: dict) -> dict:
        return {k: v for k, v in params.items() if k not in (*MODEL_FIELDS, *SEQUENCE_FIELDS, *EXPORT_FIELDS)}

    def inputs(self, layout: Layout, item: Item, params: TrackConfig) -> list[Path]:
        s = item.subject
        paths = [layout.flame_model_dir, layout.cameras_file(s)]
        for q in layout.sequences(s):
            paths += _sequence_inputs(layout, s, q, params.downscale)
        return paths

    def outputs(self, layout: Layout, item: Item, params: TrackConfig) -> list[Path]:
        return [layout.subject_fit(item.subject)]

    def run(self, ctx: RunContext) -> None:
        from tracking.fitting.run import fit_subject

        fit, metrics, warnings = fit_subject(ctx.layout, ctx.item.subject, ctx.params, _progress(ctx),
                                              ctx.threads(ctx.params.threads))
        fit.save(ctx.out(ctx.layout.subject_fit(ctx.item.subject)))
        ctx.report(metrics=metrics, warnings=warnings)


class Track(Step):
    name = "track"
    help = "FLAME fit of every frame of a sequence: sequential from the previous frame, then a global refinement"
    version = CODE_VERSION
    axes = ("subject", "sequence")
    config = TrackConfig
    after = ("track-subject",)

    def key_params(self, params: dict) -> dict:
        return {k: v for k, v in params.items() if k not in (*MODEL_FIELDS, *EXPORT_FIELDS)}

    def inputs(self, layout: Layout, item: Item, params: TrackConfig) -> list[Path]:
        s, q = item.subject, item.sequence
        return [layout.flame_model_dir, layout.cameras_file(s), layout.subject_fit(s),
                *_sequence_inputs(layout, s, q, params.downscale)]

    def outputs(self, layout: Layout, item: Item, params: TrackConfig) -> list[Path]:
        s, q = item.subject, item.sequence
        return [layout.tracking_npz(s, q), layout.flame_param_dir(s, q), layout.tracking_manifest(s, q),
                layout.tracking_mesh(s, q), layout.report("track", s, q, suffix=".png")]

    def run(self, ctx: RunContext) -> None:
        from tracking.fitting.run import track_sequence

        track_sequence(ctx, _progress(ctx))


class TrackExport(Step):
    name = "track-export"
    help = "GaussianAvatars-ready folder of a subject: undistorted images, fg_masks, flame_param, transforms"
    version = CODE_VERSION
    axes = ("subject",)
    config = TrackConfig
    after = ("track", "split")

    def key_params(self, params: dict) -> dict:
        return _only(params, EXPORT_FIELDS)

    def inputs(self, layout: Layout, item: Item, params: TrackConfig) -> list[Path]:
        from tracking.landmarks.stage import sequence_cameras

        s = item.subject
        paths = [layout.cameras_file(s), layout.splits_file(s)]
        for q in layout.sequences(s):
            paths += [layout.tracking_npz(s, q), layout.tracking_manifest(s, q),
                      *(layout.images_dir(s, q, c) for c in sequence_cameras(layout, s, q)),
                      *(layout.mattes_dir(s, q, c) for c in sequence_cameras(layout, s, q))]
        return paths

    def outputs(self, layout: Layout, item: Item, params: TrackConfig) -> list[Path]:
        return [layout.export_dir(item.subject, "gaussianavatars")]

    def run(self, ctx: RunContext) -> None:
        from tracking.fitting.run import export_subject

        export_subject(ctx)


def _progress(ctx: RunContext):  # noqa: ANN202
    """A (stage, done, total) callback logging each finished fitting stage of the item."""
    def report(stage: str, done: int, total: int) -> None:
        if done == total and not stage.startswith("frame "):
            ctx.log.info("%s %s: %s done (%d steps)", ctx.step.name, ctx.item.label, stage, total)
    return report


def _evaluate(layout, gt, flt):  # noqa: ANN001, ANN202
    from tracking.fitting.evaluate import evaluate

    return evaluate(layout, gt, flt)


STEPS = (FlameModel(), TrackSubject(), Track(), TrackExport())

STAGE = Stage(name="track", help="Multi-view FLAME tracking in VHAP's stages: rigid, landmarks, silhouette and "
              "colour with SH lighting; shape once per subject; sequential per-frame tracking and a global "
              "temporal refinement; NeRSemble tracking.npz, GaussianAvatars flame_param and export.",
              config=TrackConfig, steps=STEPS, evaluate=_evaluate, eval_name="track")
