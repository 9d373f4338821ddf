"""The `gsdata landmarks` stage: 68-point landmarks per view (`landmarks`), triangulated to 3D
with their inlier views, refits and fills, and smoothed (`landmarks-3d`)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

from capture.ingest.source import fitted_only
from gsdata.layout import Layout
from gsdata.media.image import read_alpha, read_rgb_if_any, write_png
from gsdata.records.cameras import subject_cameras_in_order
from gsdata.records.sequence import ImageSize, read_sequence_meta, sequence_cameras
from gsdata.registry import Stage
from gsdata.step import Item, RunContext, Step
from tracking.landmarks.config import LandmarksConfig

if TYPE_CHECKING:
    import numpy as np

MULTIVIEW_VERSION = "2"
"""landmarks-3d's own: 2 added the photo-consistent depth (the per-camera detection is unchanged)."""


def _image_loader(layout: Layout, s: str, q: str, camera: str, downscale: int):
    import cv2
    import numpy as np

    from tracking.landmarks.track2d import FrameUnavailable

    def load(k: int) -> np.ndarray:
        path = layout.image(s, q, camera, k, downscale)
        if not path.is_file():  # a dropped frame: ingest wrote none (and OpenCV would warn on stderr)
            raise FrameUnavailable(f"{path}: missing")
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise FrameUnavailable(f"{path}: unreadable")
        return np.ascontiguousarray(image[..., ::-1])
    return load


class Landmarks2D(Step):
    name = "landmarks"
    help = "68-point dlib landmarks with per-point confidence in every frame of one camera"
    version = "1"
    """Bump when this step's outputs change for the same inputs and params."""
    axes = ("subject", "sequence", "camera")
    config = LandmarksConfig
    after = ("ingest-sequence",)

    reads = ("detection",)

    def items(self, layout: Layout, params: LandmarksConfig) -> Iterable[Item]:
        return fitted_only(layout, super().items(layout, params))

    def inputs(self, layout: Layout, item: Item, params: LandmarksConfig) -> list[Path]:
        s, q, c = item.subject, item.sequence, item.camera
        return [layout.sequence_meta(s, q), layout.images_dir(s, q, c, params.detection.downscale)]

    def outputs(self, layout: Layout, item: Item, params: LandmarksConfig) -> list[Path]:
        return [layout.landmarks_2d(item.subject, item.sequence, item.camera)]

    def run(self, ctx: RunContext) -> None:
        import numpy as np

        from tracking.landmarks.models import face_models
        from tracking.landmarks.records import CameraLandmarks
        from tracking.landmarks.track2d import camera_landmarks

        layout, p = ctx.layout, ctx.params
        s, q, c = ctx.item.subject, ctx.item.sequence, ctx.item.camera
        meta = read_sequence_meta(layout, s, q)
        n = meta.n_frames
        if c in meta.cameras:
            d = p.detection
            record = camera_landmarks(c, n, _image_loader(layout, s, q, c, d.downscale), meta.frames[c].valid,
                                      face_models(d.models_dir), d, scale=float(d.downscale))
        else:
            record = CameraLandmarks.empty(c, n)
            record.status[:], record.reason[:] = "invalid", f"camera {c} is not in {layout.sequence_meta(s, q)}"
        record.save(ctx.out(layout.landmarks_2d(s, q, c)))
        failures = record.failures()
        counts = {status: int((record.status == status).sum()) for status in ("detected", "tracked", "missed",
                                                                              "invalid")}
        fitted = np.isin(record.status, ("detected", "tracked"))
        warnings = [f"camera {c}: the detector missed {len(failures)} of {n} frames (see details.failures)"
                    ] if failures else []
        ctx.report(metrics={"frames": n, "detection_rate": record.detection_rate(), **counts,
                            "confidence_median": float(np.median(record.confidence[fitted])) if fitted.any() else None},
                   warnings=warnings,
                   details={"failures": [{"frame": k, "status": st, "reason": why} for k, st, why in failures]})


class Landmarks3D(Step):
    name = "landmarks-3d"
    help = ("RANSAC multi-view triangulation of the 68 landmarks, refits of missed views, photo-consistent depth, "
            "low-lag smoothing")
    version = MULTIVIEW_VERSION
    axes = ("subject", "sequence")
    config = LandmarksConfig
    after = ("landmarks", "calibrate", "matte")

    def items(self, layout: Layout, params: LandmarksConfig) -> Iterable[Item]:
        return fitted_only(layout, super().items(layout, params))

    def inputs(self, layout: Layout, item: Item, params: LandmarksConfig) -> list[Path]:
        s, q = item.subject, item.sequence
        cams = sequence_cameras(layout, s, q)
        return [layout.cameras_file(s), layout.sequence_meta(s, q),
                *(layout.landmarks_2d(s, q, c) for c in cams),
                *(layout.images_dir(s, q, c, params.detection.downscale) for c in cams),
                *(layout.mattes_dir(s, q, c) for c in cams)]

    def outputs(self, layout: Layout, item: Item, params: LandmarksConfig) -> list[Path]:
        return [layout.landmarks_3d(item.subject, item.sequence), sheet_path(layout, item.subject, item.sequence)]

    def run(self, ctx: RunContext) -> None:
        import cv2

        from tracking.landmarks.detect import fit_landmarks, to_gray
        from tracking.landmarks.models import face_models
        from tracking.landmarks.multiview import multiview_landmarks
        from tracking.landmarks.records import CameraLandmarks
        from tracking.landmarks.track2d import FrameUnavailable

        layout, p = ctx.layout, ctx.params
        s, q = ctx.item.subject, ctx.item.sequence
        meta = read_sequence_meta(layout, s, q)
        serials = sequence_cameras(layout, s, q)
        cameras = subject_cameras_in_order(layout, s, serials)
        records = [CameraLandmarks.load(layout.landmarks_2d(s, q, c)) for c in serials]
        models = face_models(p.detection.models_dir)
        loaders = [_image_loader(layout, s, q, c, p.detection.downscale) for c in serials]

        def refit(view: int, frame: int, box):
            try:
                gray = to_gray(loaders[view](frame))
            except FrameUnavailable:
                return None
            scaled = type(box)(*(v / p.detection.downscale for v in (box.left, box.top, box.right, box.bottom)))
            points, confidence = fit_landmarks(gray, scaled, models, p.detection.spread_scale)
            return points * p.detection.downscale, confidence

        def read_gray(view: int, frame: int):
            try:
                return cv2.cvtColor(loaders[view](frame), cv2.COLOR_RGB2GRAY).astype("float32")
            except FrameUnavailable:
                return None

        def read_matte(view: int, frame: int):
            alpha = read_alpha(layout.matte(s, q, serials[view], frame))
            return alpha if alpha is not None and alpha.shape == (cameras[view].height, cameras[view].width) else None

        result = multiview_landmarks(records, cameras, meta.fps, p, refit, read_gray, p.detection.downscale,
                                     read_matte)
        result.landmarks.save(ctx.out(layout.landmarks_3d(s, q)))
        frame = p.sheet_frame if p.sheet_frame is not None else result.landmarks.n_frames // 2
        sheet = _sheet(layout, s, q, serials, result.landmarks, frame)
        sheet_file = sheet_path(layout, s, q)
        write_png(ctx.out(sheet_file), sheet)
        ctx.report(metrics=_metrics(result, records), pictures=[sheet_file],
                   warnings=_warnings(result), details={"sheet_frame": frame, "refitted_views": result.refitted,
                                                        "depth_refined_points": result.depth_refined})


def sheet_path(layout: Layout, s: str, q: str) -> Path:
    return layout.report("landmarks-3d", s, q, suffix=".png")


def _sheet(layout: Layout, s: str, q: str, serials: list[str], landmarks, frame: int) -> np.ndarray:
    import numpy as np

    from tracking.landmarks.sheet import contact_sheet, draw_tile

    tiles = []
    for i, c in enumerate(serials):
        image_path, matte_path = layout.image(s, q, c, frame), layout.matte(s, q, c, frame)
        # a camera that dropped this frame has neither file: draw a blank tile without OpenCV's stderr warning
        image = read_rgb_if_any(image_path)
        alpha = read_alpha(matte_path)
        if image is None:
            size = read_sequence_meta(layout, s, q).image_size or ImageSize(640, 440)
            image = np.zeros((size.height, size.width, 3), np.uint8)
        alpha = alpha if alpha is not None and alpha.shape == image.shape[:2] else None
        inlier = landmarks.inliers[frame, :, i]
        tiles.append(draw_tile(image, alpha, landmarks.views[i, frame], inlier,
                               str(landmarks.view_status[i, frame]), c))
    return contact_sheet(tiles)


def _metrics(result, records) -> dict[str, float | int | None]:
    import numpy as np
    lm = result.landmarks
    out: dict[str, float | int | None] = {}
    for i, serial in enumerate(lm.serials):
        out[f"detection_rate_{serial}"] = records[i].detection_rate()
        err = lm.reprojection_px[:, :, i][lm.inliers[:, :, i]]
        out[f"reprojection_px_median_{serial}"] = float(np.median(err)) if err.size else None
    err = lm.reprojection_px[lm.inliers]
    out["reprojection_px_median"] = float(np.median(err)) if err.size else None
    out["reprojection_px_p90"] = float(np.percentile(err, 90)) if err.size else None
    out["detection_rate"] = float(np.nanmean([r.detection_rate() for r in records]))
    out["triangulated_fraction"] = float(np.isfinite(lm.points_raw).all(axis=2).mean())
    out["inlier_views_mean"] = float(lm.inliers.sum(axis=2).mean())
    out["refitted_views"] = result.refitted
    inner = np.isfinite(lm.points_triangulated[:, 17:]).all(axis=2)
    out["depth_refined_fraction"] = float(lm.depth_refined[:, 17:][inner].mean()) if inner.any() else None
    moved = np.linalg.norm(lm.points_raw - lm.points_triangulated, axis=2)[lm.depth_refined] * 1000.0
    out["depth_moved_mm_median"] = float(np.median(moved)) if moved.size else None
    out["reprojected_views"] = int((lm.view_status == "reprojected").sum())
    return out


def _warnings(result) -> list[str]:
    import numpy as np
    lm = result.landmarks
    missing = np.flatnonzero(~np.isfinite(lm.points_raw).all(axis=2).any(axis=1))
    return [f"{len(missing)} frame(s) have no 3D landmarks: {missing[:20].tolist()}"] if len(missing) else []



STEPS = (Landmarks2D(), Landmarks3D())

STAGE = Stage(description="68-point iBUG landmarks per view with dlib (per-point confidence, failures "
              "recorded per frame), RANSAC multi-view triangulation with the calibration, refits and fills of "
              "missed views, smoothing that keeps the lips on time.",
              config=LandmarksConfig, steps=STEPS)
