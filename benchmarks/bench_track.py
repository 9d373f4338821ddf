"""FLAME tracking speed on the CI rig (4 cameras, 3 sentences, every fault), 2 cores.

Builds the rig and runs the chain up to the landmarks (not timed), then times `gsdata run track-subject`
and `gsdata run track` with two jobs. Set GSDATA_BENCH_TRACK_ROOT to a prepared dataset root to skip the
preparation (its tracking outputs are removed and made again). The baseline measured in the same run is one
forward + backward pass of the differentiable renderer over every view of a frame (the unit the fitter
repeats), so `track_frame_in_render_passes` says how many such passes a tracked frame costs, whatever the
machine.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _gsdata(*args: str) -> float:
    start = time.perf_counter()
    subprocess.run([str(Path(sys.executable).parent / "gsdata"), *args, "-q"], check=True)
    return time.perf_counter() - start


def _prepare(out: Path) -> Path:
    _gsdata("synth-rig", str(out / "rig"), "--cameras", "4", "--sentences", "3", "--seed", "0", "--faults", "all")
    _gsdata("ingest", str(out / "rig" / "recording"), "--root", str(out / "data"), "-j", "2")
    (out / "data" / "gsdata.toml").write_text(f'[track.model]\nflame_dir = "{out / "rig" / "flame"}"\n')
    _gsdata("run", "landmarks-3d", "--root", str(out / "data"), "-j", "2")
    _gsdata("run", "split", "--root", str(out / "data"), "-j", "2")
    return out / "data"


def _render_pass(root: Path) -> float:
    """Seconds of one forward + backward render of every view of a frame, at the tracker's resolution."""
    import torch

    from gsdata.layout import Layout
    from tracking.fitting.config import TrackConfig
    from tracking.fitting.fit import Fitter, FrameParams
    from tracking.fitting.model import read_model
    from tracking.fitting.objective import FrameRef, image_terms
    from tracking.fitting.run import sequence_observations

    torch.set_num_threads(1)
    layout = Layout(root)
    subject = layout.subjects()[0]
    sequence = layout.sequences(subject)[0]
    config = TrackConfig()
    obs = sequence_observations(layout, subject, sequence, config)
    fitter = Fitter(read_model(layout.flame_model_dir), config)
    params = FrameParams(1, fitter.layer.n_expr)
    refs = [FrameRef(obs, obs.n_frames // 2)]
    rows = fitter.rigid_init(refs[0])
    if rows is not None:
        params.load(rows, slice(0, 1))
    albedo = torch.full((fitter.layer.n_vertices, 3), 0.5, requires_grad=True)
    sh = torch.zeros(9, 3, requires_grad=True)
    times = []
    for _ in range(7):
        start = time.perf_counter()
        out = fitter.flame(torch.zeros(fitter.layer.n_shape), params.values())
        sil, col = image_terms(out.vertices, fitter.faces, refs, albedo, sh, photo=True)
        (sil + col).backward()
        times.append(time.perf_counter() - start)
    return sorted(times)[len(times) // 2]


def _report(root: Path, step: str) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((root / "reports" / step).glob("*.json"))]


def main() -> dict:
    given = os.environ.get("GSDATA_BENCH_TRACK_ROOT")
    with tempfile.TemporaryDirectory(prefix="gsdata-bench-track-") as tmp:
        root = Path(given) if given else _prepare(Path(tmp))
        # only the tracking steps rerun (--force would rerun the whole chain upstream of them too)
        _gsdata("clean", "track-subject", "track", "track-export", "--root", str(root))
        subject_s = _gsdata("run", "track-subject", "--root", str(root), "-j", "2")
        track_s = _gsdata("run", "track", "--root", str(root), "-j", "2")
        reports = _report(root, "track")
        frames = sum(r["metrics"]["frames"] for r in reports)
        item_s = sum(r["metrics"]["seconds"] for r in reports)
        render_s = _render_pass(root)
        per_frame = item_s / max(frames, 1)
        return {"frames": frames, "track_subject_s": round(subject_s, 2), "track_wall_s": round(track_s, 2),
                "note": "track_wall_s includes the GaussianAvatars export",
                "track_s_per_frame_wall": round(track_s / max(frames, 1), 3),
                "track_s_per_frame_item": round(per_frame, 3), "render_pass_s": round(render_s, 4),
                "track_frame_in_render_passes": round(per_frame / render_s, 1)}
