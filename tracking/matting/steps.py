"""The `gsdata matte` stage: an alpha matte per camera and frame from the background plates."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from capture.ingest.source import fitted_only
from gsdata.layout import Layout
from gsdata.media.image import read_rgb, write_alpha
from gsdata.records.sequence import read_sequence_meta
from gsdata.registry import Stage
from gsdata.step import Item, RunContext, Step
from tracking.matting.config import MatteConfig


def plate_paths(layout: Layout, subject: str, camera: str) -> list[Path]:
    folder = layout.capture_image(subject, "background", camera, 0).parent
    return sorted(folder.glob("*.png")) if folder.is_dir() else []


class Matte(Step):
    name = "matte"
    help = "alpha matte of every frame of a camera from its background plates (difference model, trimap, pymatting)"
    version = "1"
    """Bump when this step's outputs change for the same inputs and params."""
    axes = ("subject", "sequence", "camera")
    config = MatteConfig
    after = ("ingest-sequence", "ingest-captures")

    def items(self, layout: Layout, params: MatteConfig) -> Iterable[Item]:
        return fitted_only(layout, super().items(layout, params))

    def inputs(self, layout: Layout, item: Item, params: MatteConfig) -> list[Path]:
        s, q, c = item.subject, item.sequence, item.camera
        paths = [layout.sequence_meta(s, q), layout.images_dir(s, q, c), layout.capture_image(s, "background", c,
                                                                                              0).parent]
        if params.weights is not None:
            paths.append(Path(params.weights))
        return paths

    def outputs(self, layout: Layout, item: Item, params: MatteConfig) -> list[Path]:
        return [layout.mattes_dir(item.subject, item.sequence, item.camera)]

    def run(self, ctx: RunContext) -> None:
        import numpy as np

        from tracking.matting.background import BackgroundModel
        from tracking.matting.learned import LearnedMatting
        from tracking.matting.matte import DifferenceMatting

        layout, p = ctx.layout, ctx.params
        s, q, c = ctx.item.subject, ctx.item.sequence, ctx.item.camera
        _limit_threads(ctx.threads(p.threads))
        meta = read_sequence_meta(layout, s, q)
        out_dir = ctx.out(layout.mattes_dir(s, q, c))
        out_dir.mkdir(parents=True, exist_ok=True)
        if c not in meta.cameras:
            ctx.report(metrics={"frames": 0}, warnings=[f"camera {c} is not in {layout.sequence_meta(s, q)}"])
            return
        plates_found = plate_paths(layout, s, c)
        where = f"{layout.capture_image(s, 'background', c, 0).parent}"
        plates = [read_rgb(path) for path in plates_found]
        background = BackgroundModel.from_plates(plates, where)
        learned = LearnedMatting(p.backend, p.weights, p.device) if p.backend != "background-difference" else None
        difference = DifferenceMatting(background, p)
        valid = meta.frames[c].valid
        warnings, fg, band, flicker = [], [], [], []
        previous = None
        for k, ok in enumerate(valid):
            path = layout.image(s, q, c, k)
            if not ok or not path.exists():
                warnings.append(f"frame {k}: no image ({'invalid in meta.json' if not ok else 'missing'}); no matte")
                difference.reset()
                if learned is not None:
                    learned.reset()
                previous = None
                continue
            frame = read_rgb(path)
            if learned is not None:
                alpha = learned.matte(frame, plates[0])
            else:
                result = difference.matte(frame)
                alpha = result.alpha
                band.append(result.unknown_fraction)
            write_alpha(ctx.out(layout.matte(s, q, c, k)), alpha)
            fg.append(float(alpha.mean()))
            if previous is not None:
                flicker.append(float(np.abs(alpha - previous).mean()))
            previous = alpha
        ctx.report(metrics={"frames": len(fg), "foreground_fraction_mean": float(np.mean(fg)) if fg else None,
                            "unknown_band_fraction_mean": float(np.mean(band)) if band else None,
                            "alpha_change_per_frame": float(np.mean(flicker)) if flicker else None,
                            "plates": len(plates)},
                   warnings=warnings, details={"backend": p.backend})


def _limit_threads(n: int) -> None:
    import cv2
    import numba

    cv2.setNumThreads(max(1, n))
    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))



STEPS = (Matte(),)

STAGE = Stage(description="Alpha mattes from the background plates: a noise- and shadow-aware difference "
              "model, a trimap, pymatting refinement at the boundary, temporal stabilisation (or a learned model).",
              config=MatteConfig, steps=STEPS)
