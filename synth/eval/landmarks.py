"""`gsdata eval --stage landmarks`: landmarks against the synthetic rig's true landmarks.

2D: distance between each camera's fits (detected or tracked frames) and the true projections,
over the points the truth marks visible. 3D: the calibration's world is not the rig's (the
calibrate step puts it at the first board pose), so the triangulated points are first moved
into the truth's world by the rigid transform that best maps the calibrated cameras onto the
true ones (Kabsch on each camera's centre and a point 0.25 m along its optical axis). With a
perfect calibration that transform is the identity; its residual is reported as
`calibration_alignment_mm`.

3D medians: `lmk3d_err_mm_median` of the final (smoothed) points, all 68; `_inner_` of the 51 points off
the jaw contour; `_lips_` of 48-67; `_raw_` before smoothing; `_triangulated_` before the photo-consistent
depth (photo_depth.py).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from capture.ingest.source import source_of
from gsdata.geometry.camera import CalibratedCamera
from gsdata.geometry.pose import rigid_fit
from gsdata.layout import Layout
from gsdata.records.cameras import read_cameras_json
from gsdata.step import ItemFilter
from synth.truth import TruthLayout
from tracking.landmarks.records import DETECTED, TRACKED, CameraLandmarks, SequenceLandmarks
from tracking.landmarks.smooth import LIPS

AXIS_M = 0.25
INNER = slice(17, 68)
"""The 51 points off the jaw contour (whose 3D position depends on the view that outlines it)."""


def _anchors(camera: CalibratedCamera) -> np.ndarray:
    """(2, 3): the camera centre and a point AXIS_M along its optical axis, in its world."""
    axis = camera.world_2_cam.matrix[2, :3]
    return np.stack([camera.centre, camera.centre + AXIS_M * axis])


def world_alignment(calibrated: dict[str, CalibratedCamera], truth: dict[str, CalibratedCamera]
                    ) -> tuple[np.ndarray, np.ndarray, float]:
    """Calibration world -> truth world (R, t) and the RMS residual (metres) of the fit."""
    common = sorted(set(calibrated) & set(truth))
    src = np.concatenate([_anchors(calibrated[s]) for s in common])
    dst = np.concatenate([_anchors(truth[s]) for s in common])
    R, t = rigid_fit(src, dst)
    residual = float(np.sqrt((((src @ R.T + t) - dst) ** 2).sum(1).mean()))
    return R, t, residual


def evaluate(layout: Layout, gt: Path, flt: ItemFilter) -> dict[str, float]:
    truth = TruthLayout(Path(gt))
    true_cams = read_cameras_json(truth.cameras)
    errs2d: dict[str, list[np.ndarray]] = {}
    final2d: list[np.ndarray] = []
    detected = usable = 0
    errs3d, raw3d, tri3d, inner3d, lips3d, residuals = [], [], [], [], [], []
    for subject in layout.subjects():
        if (flt.subjects and subject not in flt.subjects) or not layout.ingest_source(subject).exists():
            continue
        calibrated = read_cameras_json(layout.cameras_file(subject)) if layout.cameras_file(subject).exists() else None
        for take in source_of(layout, subject).takes_of("sequence"):
            q = take.sequence
            if (flt.sequences and q not in flt.sequences) or not truth.landmarks(take.take).exists():
                continue
            with np.load(truth.landmarks(take.take), allow_pickle=False) as npz:
                t3d, t2d, visible = npz["landmarks_3d"], npz["landmarks_2d"], npz["visible"]
                true_serials = [str(s) for s in npz["serials"]]
            for ci, serial in enumerate(true_serials):
                path = layout.landmarks_2d(subject, q, serial)
                if (flt.cameras and serial not in flt.cameras) or not path.exists():
                    continue
                record = CameraLandmarks.load(path)
                n = min(record.n_frames, t2d.shape[1])
                fitted = np.isin(record.status[:n], (DETECTED, TRACKED))[:, None] & visible[ci, :n]
                err = np.linalg.norm(record.points[:n] - t2d[ci, :n], axis=-1)
                errs2d.setdefault(serial, []).append(err[fitted])
                detected += int((record.status[:n] == DETECTED).sum())
                usable += int((record.status[:n] != "invalid").sum())
            path3d = layout.landmarks_3d(subject, q)
            if not path3d.exists() or calibrated is None:
                continue
            seq = SequenceLandmarks.load(path3d)
            R, t, residual = world_alignment(calibrated, true_cams)
            residuals.append(residual)
            n = min(seq.n_frames, len(t3d))
            for name, points, sink in (("points", seq.points, errs3d), ("raw", seq.points_raw, raw3d),
                                       ("triangulated", seq.points_triangulated, tri3d)):
                moved = points[:n].astype(np.float64) @ R.T + t
                err = np.linalg.norm(moved - t3d[:n], axis=-1) * 1000.0
                sink.append(err[np.isfinite(err)])
                if name == "points":
                    lips3d.append(err[:, LIPS][np.isfinite(err[:, LIPS])])
                    inner3d.append(err[:, INNER][np.isfinite(err[:, INNER])])
            for i, serial in enumerate(seq.serials):
                if serial in true_serials:
                    ci = true_serials.index(serial)
                    err = np.linalg.norm(seq.views[i, :n] - t2d[ci, :n], axis=-1)
                    final2d.append(err[visible[ci, :n] & np.isfinite(err)])

    def median(parts: list[np.ndarray]) -> float:
        values = np.concatenate(parts) if parts else np.zeros(0)
        return float(np.median(values)) if values.size else float("nan")

    out: dict[str, float] = {f"lmk2d_err_px_median_{s}": median(v) for s, v in sorted(errs2d.items())}
    out["lmk2d_err_px_median"] = median([a for v in errs2d.values() for a in v])
    out["lmk2d_final_err_px_median"] = median(final2d)
    out["detection_rate"] = detected / usable if usable else float("nan")
    out["lmk3d_err_mm_median"] = median(errs3d)
    out["lmk3d_inner_err_mm_median"] = median(inner3d)
    out["lmk3d_raw_err_mm_median"] = median(raw3d)
    out["lmk3d_triangulated_err_mm_median"] = median(tri3d)
    out["lmk3d_lips_err_mm_median"] = median(lips3d)
    out["calibration_alignment_mm"] = float(np.mean(residuals)) * 1000.0 if residuals else float("nan")
    return out
