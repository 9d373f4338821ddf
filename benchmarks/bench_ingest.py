"""Ingest throughput and memory.

Throughput: megapixels per second per core of `gsdata ingest` (one job: one core) over a
synthetic recording, beside the same decode + demosaic + colour + resize + encode calls timed
alone on the same frames in the same run (goal: ratio >= 0.8).
Memory: peak RSS of the ingest process for a sequence and for one twice as long (goal: flat).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _recording(out: Path, idle_s: float) -> Path:
    from synth.config import SynthRigConfig
    from synth.generate import synth_rig

    synth_rig(out, SynthRigConfig(cameras=2, sentences=1, idle_s=idle_s, board_poses=2, background_frames=1), jobs=2)
    return out / "recording"


def _ingest(recording: Path, root: Path, force: bool = False) -> tuple[float, int]:
    """(seconds of the ingest-sequence items, peak RSS in bytes of the ingest process)."""
    exe = str(Path(sys.executable).with_name("gsdata"))
    proc = subprocess.Popen([exe, "ingest", str(recording), "--root", str(root), "-j", "1", "-q",
                             *(["--force"] if force else [])],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    if status != 0:
        raise RuntimeError(f"ingest failed: {proc.stderr.read().decode()}")
    import json

    reports = (root / "reports" / "ingest-sequence").glob("*.json")
    seconds = sum(json.loads(p.read_text())["duration_s"] for p in reports)
    return seconds, usage.ru_maxrss * 1024


def _alone(recording: Path, root: Path) -> tuple[float, float]:
    """(megapixels, seconds) of the same per-frame work done directly on the sequence's frames."""
    import cv2

    from capture.demosaic import linear_to_srgb8
    from capture.drivers import load_frame
    from capture.ingest.outputs import load_corrections
    from gsdata.layout import Layout

    layout = Layout(root)
    corrections = load_corrections(layout.colour_calibration_file("S1"))
    frames = sorted(p for p in recording.glob("takes/S1_SA1/*/*.dng"))
    pixels, start = 0, time.perf_counter()
    for path in frames:
        serial = path.parent.name
        try:
            linear = load_frame(path).linear
        except ValueError:
            continue
        srgb = cv2.cvtColor(linear_to_srgb8(corrections.apply(serial, linear)), cv2.COLOR_RGB2BGR)
        for ds in (1, 2, 4):
            img = srgb if ds == 1 else cv2.resize(srgb, (srgb.shape[1] // ds, srgb.shape[0] // ds),
                                                  interpolation=cv2.INTER_AREA)
            cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        pixels += linear.shape[0] * linear.shape[1]
    return pixels / 1e6, time.perf_counter() - start


def main() -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="gsdata-bench-ingest-"))
    try:
        short = _recording(tmp / "short", idle_s=0.5)
        long = _recording(tmp / "long", idle_s=2.2)
        results = {}
        for name, rec in (("short", short), ("long", long)):
            root = tmp / f"{name}-data"
            _ingest(rec, root)  # warms the page cache and the libraries for both measurements
            megapixels, alone_s = _alone(rec, root)
            seconds, peak = _ingest(rec, root, force=True)
            frames = len(list(rec.glob("takes/S1_SA1/*/*.dng")))
            results[name] = {"frames": frames, "megapixels": round(megapixels, 2),
                             "ingest_mp_per_s_per_core": round(megapixels / seconds, 2),
                             "alone_mp_per_s": round(megapixels / alone_s, 2),
                             "ratio": round(alone_s / seconds, 3), "peak_rss_mb": round(peak / 2**20, 1)}
        results["length_ratio"] = round(results["long"]["frames"] / results["short"]["frames"], 2)
        results["peak_rss_ratio"] = round(results["long"]["peak_rss_mb"] / results["short"]["peak_rss_mb"], 3)
        results["goals"] = {"ratio": ">= 0.8", "peak_rss_ratio": "~1.0 as the length doubles"}
        return results
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    import json

    print(json.dumps(main(), indent=2))
