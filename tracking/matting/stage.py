"""The `gsdata matte` stage: an alpha matte per camera and frame from the background plates."""

from __future__ import annotations

from pathlib import Path


from gsdata import schema
from gsdata.layout import Layout
from gsdata.registry import Stage
from gsdata.step import Item, RunContext, Step
from tracking.matting.config import MatteConfig

CODE_VERSION = "1"


def plate_paths(layout: Layout, subject: str, camera: str) -> list[Path]:
    folder = layout.capture_image(subject, "background", camera, 0).parent
    return sorted(folder.glob("*.png")) if folder.is_dir() else []


def read_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file, or a ValueError naming it."""
    import cv2
    import numpy as np
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"{path}: not a readable image")
    return np.ascontiguousarray(image[..., ::-1])


def read_alpha(path: Path) -> np.ndarray | None:
    """(H, W) float32 alpha in [0, 1] of a matte PNG (8 or 16 bit, grey or with alpha), None if there is none
    or it cannot be decoded."""
    import cv2
    import numpy as np
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
    if raw is None:
        return None
    alpha = raw.astype(np.float32) / (65535.0 if raw.dtype == np.uint16 else 255.0)
    return alpha[..., -1] if alpha.ndim == 3 else alpha


def write_alpha(path: Path, alpha: np.ndarray) -> None:
    """8-bit grayscale PNG of (H, W) alpha in [0, 1]."""
    import cv2
    import numpy as np
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.round(np.clip(alpha, 0, 1) * 255).astype(np.uint8)):
        raise RuntimeError(f"OpenCV could not write {path}")


class Matte(Step):
    name = "matte"
    help = "alpha matte of every frame of a camera from its background plates (difference model, trimap, pymatting)"
    version = CODE_VERSION
    axes = ("subject", "sequence", "camera")
    config = MatteConfig
    after = ("ingest-sequence", "ingest-captures")

    def inputs(self, layout: Layout, item: Item, params: MatteConfig) -> list[Path]:
        s, q, c = item.subject, item.sequence, item.camera
        paths = [layout.sequence_meta(s, q), layout.images_dir(s, q, c), layout.capture_image(s, "background", c, 0).parent]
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
        meta = schema.read(layout.sequence_meta(s, q), "sequence-meta")
        out_dir = ctx.out(layout.mattes_dir(s, q, c))
        out_dir.mkdir(parents=True, exist_ok=True)
        if c not in meta["cameras"]:
            ctx.report(metrics={"frames": 0}, warnings=[f"camera {c} is not in {layout.sequence_meta(s, q)}"])
            return
        plates_found = plate_paths(layout, s, c)
        where = f"{layout.capture_image(s, 'background', c, 0).parent}"
        plates = [read_rgb(path) for path in plates_found]
        background = BackgroundModel.from_plates(plates, where)
        learned = LearnedMatting(p.backend, p.weights, p.device) if p.backend != "background-difference" else None
        difference = DifferenceMatting(background, p)
        valid = meta["frames"][c]["valid"]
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


def _evaluate(layout, gt, flt):  # noqa: ANN001, ANN202
    from tracking.matting.evaluate import evaluate

    return evaluate(layout, gt, flt)


STEPS = (Matte(),)

STAGE = Stage(name="matte", help="Alpha mattes from the background plates: a noise- and shadow-aware difference "
              "model, a trimap, pymatting refinement at the boundary, temporal stabilisation (or a learned model).",
              config=MatteConfig, steps=STEPS, evaluate=_evaluate, eval_name="matte")
