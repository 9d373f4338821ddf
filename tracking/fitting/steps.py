"""The `gsdata track` stage: the head model (`flame-model`), the subject's shape, albedo and lighting
(`track-subject`), every frame of every sequence (`track`), and the GaussianAvatars export (`track-export`).
A subject whose recording supplies its tracking (the synthetic speech rig) gets `track-supplied` instead of the
fitting steps."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from capture.ingest.source import fitted_only, source_of, tracking_supplied
from gsdata.layout import Layout
from gsdata.records.sequence import sequence_cameras
from gsdata.registry import Stage
from gsdata.step import Item, RunContext, Step
from tracking.fitting.config import TrackConfig


class FlameModel(Step):
    name = "flame-model"
    help = "the head model tracking fits: the configured FLAME-format folder, teeth added"
    version = "2"
    """Bump when this step's outputs change for the same inputs and params."""
    config = TrackConfig

    reads = ("model",)

    def inputs(self, layout: Layout, item: Item, params: TrackConfig) -> list[Path]:
        folder = configured_flame_dir(params)
        return [folder] if folder is not None else []

    def outputs(self, layout: Layout, item: Item, params: TrackConfig) -> list[Path]:
        return [layout.flame_model_dir]

    def run(self, ctx: RunContext) -> None:
        from tracking.fitting.model import prepare_model, write_model

        p = ctx.params
        model = prepare_model(configured_flame_dir(p), p.model.teeth)
        write_model(model, ctx.out(ctx.layout.flame_model_dir))
        warnings = [model.source] if model.synthetic else []
        ctx.report(metrics={"n_vertices": model.assets.n_vertices, "n_faces": model.assets.n_faces,
                            "n_shape": model.assets.n_shape, "n_expr": model.assets.n_expr},
                   warnings=warnings, details={"version": model.version, "source": model.source})


def configured_flame_dir(params: TrackConfig) -> Path | None:
    """The FLAME folder: the config's flame_dir, else $GSDATA_FLAME_DIR, else None (tracking cannot run)."""
    if params.model.flame_dir is not None:
        return Path(params.model.flame_dir)
    env = os.environ.get("GSDATA_FLAME_DIR")
    return Path(env) if env else None


def _sequence_inputs(layout: Layout, s: str, q: str, downscale: int) -> list[Path]:
    cams = sequence_cameras(layout, s, q)
    return [layout.sequence_meta(s, q), layout.landmarks_3d(s, q),
            *(layout.landmarks_2d(s, q, c) for c in cams),
            *(layout.images_dir(s, q, c, downscale) for c in cams),
            *(layout.mattes_dir(s, q, c) for c in cams)]


class TrackSubject(Step):
    name = "track-subject"
    help = "FLAME shape, per-vertex albedo and SH lighting of a subject from frames spread over its sequences"
    version = "2"
    axes = ("subject",)
    config = TrackConfig
    after = ("flame-model", "landmarks-3d", "matte", "calibrate")

    ignores = ("model", "sequence", "export")

    def items(self, layout: Layout, params: TrackConfig) -> Iterable[Item]:
        return fitted_only(layout, super().items(layout, params))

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


class CanonicalMesh(Step):
    name = "track-canonical"
    help = "the subject's canonical mesh (fitted shape, neutral expression, zero pose) as OBJ and PLY"
    version = "1"
    axes = ("subject",)
    config = TrackConfig
    after = ("track-subject",)

    reads = ("model",)

    def items(self, layout: Layout, params: TrackConfig) -> Iterable[Item]:
        return fitted_only(layout, super().items(layout, params))

    def inputs(self, layout: Layout, item: Item, params: TrackConfig) -> list[Path]:
        return [layout.flame_model_dir, layout.subject_fit(item.subject)]

    def outputs(self, layout: Layout, item: Item, params: TrackConfig) -> list[Path]:
        return [layout.canonical_mesh(item.subject, ext) for ext in ("obj", "ply")]

    def run(self, ctx: RunContext) -> None:
        from gsdata.atomic import write_bytes
        from tracking.fitting.canonical import canonical_mesh, encode_mesh
        from tracking.fitting.fit import SubjectFit
        from tracking.fitting.model import read_model

        s = ctx.item.subject
        model = read_model(ctx.layout.flame_model_dir)
        mesh = canonical_mesh(model, SubjectFit.load(ctx.layout.subject_fit(s)))
        for ext in ("obj", "ply"):
            write_bytes(ctx.out(ctx.layout.canonical_mesh(s, ext)), encode_mesh(mesh, ext))
        lo, hi = mesh.bounds
        extent = {f"extent_{axis}_mm": float(x) for axis, x in zip("xyz", (hi - lo) * 1000.0)}
        ctx.report(metrics={"n_vertices": len(mesh.vertices), "n_faces": len(mesh.faces), **extent},
                   warnings=["synthetic FLAME-format head, not FLAME"] if model.synthetic else [])


class Track(Step):
    name = "track"
    help = "FLAME fit of every frame of a sequence: sequential from the previous frame, then a global refinement"
    version = "2"
    axes = ("subject", "sequence")
    config = TrackConfig
    after = ("track-subject",)

    ignores = ("model", "export")

    def items(self, layout: Layout, params: TrackConfig) -> Iterable[Item]:
        return fitted_only(layout, super().items(layout, params))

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


class TrackSupplied(Step):
    name = "track-supplied"
    help = ("a sequence's tracking supplied with its recording (the synthetic speech rig's performance), written as "
            "the tracking outputs with the manifest's source saying so")
    version = "1"
    axes = ("subject", "sequence")
    config = TrackConfig
    after = ("flame-model", "ingest-sequence")

    reads = ("model",)

    def items(self, layout: Layout, params: TrackConfig) -> Iterable[Item]:
        for s in layout.subjects():
            if tracking_supplied(layout, s):
                for take in source_of(layout, s).takes_of("sequence"):
                    yield Item(subject=s, sequence=take.sequence)

    def inputs(self, layout: Layout, item: Item, params: TrackConfig) -> list[Path]:
        s, q = item.subject, item.sequence
        # source.json holds the supplied file's source mark, which the manifest repeats
        return [_supplied_file(layout, s, q), layout.ingest_source(s), layout.flame_model_dir,
                layout.sequence_meta(s, q)]

    def outputs(self, layout: Layout, item: Item, params: TrackConfig) -> list[Path]:
        s, q = item.subject, item.sequence
        return [layout.tracking_npz(s, q), layout.flame_param_dir(s, q), layout.tracking_manifest(s, q),
                layout.tracking_mesh(s, q)]

    def run(self, ctx: RunContext) -> None:
        from tracking.fitting.run import supplied_sequence

        s, q = ctx.item.subject, ctx.item.sequence
        take = source_of(ctx.layout, s).sequence_take(q)
        supplied_sequence(ctx, _supplied_file(ctx.layout, s, q), take.tracking.source)


def _supplied_file(layout: Layout, s: str, q: str) -> Path:
    source = source_of(layout, s)
    return source.recording / source.sequence_take(q).tracking.path


class TrackExport(Step):
    name = "track-export"
    help = ("GaussianAvatars-ready folder of a subject: images and fg_masks resampled to the centred pinhole "
            "GaussianAvatars assumes, flame_param, transforms")
    version = "3"
    """Its own version: bumped when the export changes and the tracking does not (3: resampled to
    GaussianAvatars' camera)."""
    axes = ("subject",)
    config = TrackConfig
    after = ("track", "split")

    reads = ("export",)

    def items(self, layout: Layout, params: TrackConfig) -> Iterable[Item]:
        return fitted_only(layout, super().items(layout, params))

    def inputs(self, layout: Layout, item: Item, params: TrackConfig) -> list[Path]:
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


def _progress(ctx: RunContext):
    """A (stage, done, total) callback logging each finished fitting stage of the item."""
    def report(stage: str, done: int, total: int) -> None:
        if done == total and not stage.startswith("frame "):
            ctx.log.info("%s %s: %s done (%d steps)", ctx.step.name, ctx.item.label, stage, total)
    return report



STEPS = (FlameModel(), TrackSubject(), CanonicalMesh(), Track(), TrackSupplied(), TrackExport())

STAGE = Stage(description="Multi-view FLAME tracking in VHAP's stages: rigid, landmarks, silhouette and "
              "colour with SH lighting; shape once per subject; sequential per-frame tracking and a global "
              "temporal refinement; NeRSemble tracking.npz, GaussianAvatars flame_param and export. A subject whose "
              "recording supplies its tracking (the synthetic speech rig) gets it written by track-supplied instead, "
              "and no fitting step.",
              config=TrackConfig, steps=STEPS)
