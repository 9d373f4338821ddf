"""`gsdata eval --stage matte`: the mattes against the synthetic rig's true alpha.

alpha_mae: mean absolute alpha error over every pixel of every valid frame; fg_iou: the
intersection over union of alpha > 0.5, pooled over all frames; boundary_alpha_mae: the mean
error where the true alpha is strictly between 0 and 1 (the edges matting is about).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from capture.ingest.source import source_of
from gsdata.layout import Layout
from gsdata.media.image import read_alpha
from gsdata.records.sequence import read_sequence_meta
from gsdata.step import ItemFilter
from synth.truth import TruthLayout


def evaluate(layout: Layout, gt: Path, flt: ItemFilter) -> dict[str, float]:
    truth = TruthLayout(Path(gt))
    abs_sum = pixels = inter = union = edge_sum = edge_n = frames = 0.0
    per_camera: dict[str, list[float]] = {}
    for subject in layout.subjects():
        if (flt.subjects and subject not in flt.subjects) or not layout.ingest_source(subject).exists():
            continue
        for take in source_of(layout, subject).takes_of("sequence"):
            q = take.sequence
            if (flt.sequences and q not in flt.sequences) or not layout.sequence_meta(subject, q).exists():
                continue
            meta = read_sequence_meta(layout, subject, q)
            for camera in meta.cameras:
                if flt.cameras and camera not in flt.cameras:
                    continue
                for k, ok in enumerate(meta.frames[camera].valid):
                    ours_path, true_path = layout.matte(subject, q, camera, k), truth.matte(take.take, camera, k)
                    if not ok or not true_path.exists():
                        continue
                    true = read_alpha(true_path).astype(np.float64)
                    ours = read_alpha(ours_path)
                    # a missing (or undecodable) matte counts as all background
                    alpha = np.zeros_like(true) if ours is None else ours.astype(np.float64)
                    err = np.abs(alpha - true)
                    abs_sum += err.sum()
                    pixels += err.size
                    inter += ((alpha > 0.5) & (true > 0.5)).sum()
                    union += ((alpha > 0.5) | (true > 0.5)).sum()
                    edge = (true > 0) & (true < 1)
                    edge_sum += err[edge].sum()
                    edge_n += edge.sum()
                    frames += 1
                    per_camera.setdefault(camera, []).append(float(err.mean()))
    nan = float("nan")
    out = {"alpha_mae": abs_sum / pixels if pixels else nan, "fg_iou": inter / union if union else nan,
           "boundary_alpha_mae": edge_sum / edge_n if edge_n else nan, "frames": frames}
    out.update({f"alpha_mae_{c}": float(np.mean(v)) for c, v in sorted(per_camera.items())})
    return out
