"""`gsdata eval --stage track`: tracked FLAME against the synthetic rig's true FLAME parameters and vertices.

The fit lives in the calibration's world; it is moved into the truth's world by the rigid transform that
maps the calibrated cameras onto the true ones (as the landmark evaluation does). Vertex error is over the
model's 'face' region; the jaw error is the angle between fitted and true jaw rotations; expression error
is comparable only when the fit used the synthetic model itself (same basis), otherwise it is not reported.
jitter_ratio is the mean frame-to-frame acceleration of the face vertices of the fit over that of the truth
(1.0: as smooth as the real motion; above: jitter added). lmk_reproj_px_mean projects the fitted landmarks
with the true cameras against the true 2D landmarks where visible; silhouette_iou_mean renders the fit in
the true cameras against the true mattes at half resolution.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from capture.ingest.source import source_of, tracking_supplied
from gsdata.errors import GsdataError
from gsdata.geometry.camera import pyramid_intrinsics
from gsdata.layout import Layout
from gsdata.media.image import read_alpha
from gsdata.records.cameras import read_cameras_json
from gsdata.step import ItemFilter
from synth.eval.landmarks import world_alignment
from synth.truth import TruthLayout
from tracking.fitting.formats import read_tracking_npz
from tracking.fitting.model import read_model
from tracking.fitting.params import PER_FRAME
from tracking.flame import FlameLayer
from tracking.render import rasterize

MATTE_DOWNSCALE = 2


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle of R(a)^T R(b) for (T, 3) axis-angle rows, degrees."""
    from scipy.spatial.transform import Rotation

    return np.degrees((Rotation.from_rotvec(a).inv() * Rotation.from_rotvec(b)).magnitude())


def _acceleration(v: np.ndarray) -> float:
    return float(np.linalg.norm(v[2:] - 2 * v[1:-1] + v[:-2], axis=-1).mean()) if len(v) > 2 else float("nan")


def _silhouette_iou(vertices: np.ndarray, faces: np.ndarray, camera, truth: TruthLayout, take: str,
                    serial: str, frames: np.ndarray) -> list[float]:
    import cv2
    import torch

    K = torch.tensor(pyramid_intrinsics(camera.K, MATTE_DOWNSCALE), dtype=torch.float32)
    w2c = camera.world_2_cam.matrix
    h, w = camera.height // MATTE_DOWNSCALE, camera.width // MATTE_DOWNSCALE
    f = torch.from_numpy(np.array(faces))
    out = []
    for i, t in enumerate(frames):
        path = truth.matte(take, serial, int(t))
        full = read_alpha(path)
        if full is None:
            continue
        alpha = cv2.resize(full, (w, h), interpolation=cv2.INTER_AREA)
        cam = torch.from_numpy((vertices[i] @ w2c[:3, :3].T + w2c[:3, 3]).astype(np.float32))
        frags = rasterize(cam, f, K, h, w, pixel_center=0.0)
        mask = np.zeros(h * w, bool)
        mask[frags.pixel.numpy()] = True
        mask = mask.reshape(h, w)
        fg = alpha > 0.5
        union = (mask | fg).sum()
        if union:
            out.append(float((mask & fg).sum() / union))
    return out


def evaluate(layout: Layout, gt: Path, flt: ItemFilter) -> dict[str, float]:
    import cv2
    import torch

    truth = TruthLayout(Path(gt))
    true_cams = read_cameras_json(truth.cameras)
    model = read_model(layout.flame_model_dir)
    layer = FlameLayer(model.assets)
    face = model.region("face")
    vert_err, jaw_err, expr_sq, lmk_px, ious, fit_acc, true_acc = [], [], [], [], [], [], []
    supplied, fitted = [], []
    for subject in layout.subjects():
        if (flt.subjects and subject not in flt.subjects) or not layout.ingest_source(subject).exists():
            continue
        if tracking_supplied(layout, subject):
            # The speech rig's tracking is the truth itself: scored against it, it would be perfect by construction.
            supplied.append(subject)
            continue
        fitted.append(subject)
        calibrated = read_cameras_json(layout.cameras_file(subject))
        R, t, _ = world_alignment(calibrated, true_cams)
        for take in source_of(layout, subject).takes_of("sequence"):
            q = take.sequence
            path = layout.tracking_npz(subject, q)
            if (flt.sequences and q not in flt.sequences) or not path.exists() or not truth.flame(take.take).exists():
                continue
            seq = read_tracking_npz(path)
            with np.load(truth.flame(take.take)) as data:
                true = {k: data[k] for k in ("expr", "jaw_pose")}
            true_v = np.load(truth.vertices(take.take), mmap_mode="r")
            frames = seq.frames[seq.frames < len(true_v)]
            with torch.no_grad():
                values = {k: torch.from_numpy(getattr(seq, k)[: len(frames)]) for k in PER_FRAME}
                n_shape = min(layer.n_shape, seq.shape.shape[0])
                shape = torch.zeros(layer.n_shape)
                shape[:n_shape] = torch.from_numpy(seq.shape[:n_shape])
                expr = torch.zeros(len(frames), layer.n_expr)
                expr[:, : min(layer.n_expr, seq.n_expr)] = values["expr"][:, : layer.n_expr]
                out = layer(shape, expr, values["rotation"], values["neck_pose"], values["jaw_pose"],
                            values["eyes_pose"], values["translation"])
            verts = out.vertices.numpy().astype(np.float64) @ R.T + t
            lmks = out.landmarks.numpy().astype(np.float64) @ R.T + t
            gt_v = np.asarray(true_v[frames], dtype=np.float64)
            vert_err.append(np.linalg.norm(verts[:, face] - gt_v[:, face], axis=-1).mean(1) * 1000.0)
            jaw_err.append(_angle_deg(seq.jaw_pose[: len(frames)].astype(np.float64), true["jaw_pose"][frames]))
            if model.synthetic and seq.n_expr == true["expr"].shape[1]:
                expr_sq.append(((seq.expr[: len(frames)] - true["expr"][frames]) ** 2).ravel())
            fit_acc.append(_acceleration(verts[:, face]))
            true_acc.append(_acceleration(gt_v[:, face]))
            with np.load(truth.landmarks(take.take)) as data:
                t2d, visible, serials = data["landmarks_2d"], data["visible"], [str(s) for s in data["serials"]]
            for ci, serial in enumerate(serials):
                if serial not in true_cams or serial not in calibrated:
                    continue
                cam = true_cams[serial]
                w2c = cam.world_2_cam.matrix
                rvec = cv2.Rodrigues(w2c[:3, :3])[0]
                proj, _ = cv2.projectPoints(lmks.reshape(-1, 3), rvec, w2c[:3, 3], cam.K, cam.dist)
                proj = proj.reshape(len(frames), 68, 2)
                vis = visible[ci, frames]
                lmk_px.append(np.linalg.norm(proj - t2d[ci, frames], axis=-1)[vis])
                ious += _silhouette_iou(verts, model.assets.f, cam, truth, take.take, serial, frames)

    if supplied and not fitted:
        raise GsdataError(f"{layout.root}: the tracking of {', '.join(supplied)} came with the recording (source "
                          f"synthetic-ground-truth, the speech rig): no step fitted it, so there is no tracking to "
                          f"score against the ground truth")

    def mean(parts: list[np.ndarray]) -> float:
        values = np.concatenate(parts) if parts else np.zeros(0)
        return float(values.mean()) if values.size else float("nan")

    out = {"vertex_err_mm_mean": mean(vert_err), "vertex_err_mm_p95": float(np.percentile(np.concatenate(vert_err), 95))
           if vert_err else float("nan"),
           "jaw_err_deg_mean": mean(jaw_err),
           "expr_err_rmse": float(np.sqrt(mean(expr_sq))) if expr_sq else float("nan"),
           "lmk_reproj_px_mean": mean(lmk_px),
           "silhouette_iou_mean": float(np.mean(ious)) if ious else float("nan"),
           "jitter_ratio": float(np.nansum(fit_acc) / np.nansum(true_acc)) if true_acc and np.nansum(true_acc) > 0
           else float("nan"),
           "synthetic_model": model.synthetic}
    return out
