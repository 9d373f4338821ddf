"""The HTML report in headless Chromium: milliseconds from navigation start to the load event of the
index page and of the heaviest sequence page (median of 3 loads; goal: under 2 s on the CI rig's report), against an
empty page loaded by the same browser in the same run. `gsdata report` is timed too.

GSDATA_BENCH_REPORT_ROOT=DATA uses a prepared root (e.g. a finished `make demo`'s OUT/data); without
it the CI rig (4 cameras, 3 sentences, every fault) is made and ingested, a root where only ingest ran."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LOADS = 3


def _gsdata(*args: str) -> None:
    exe = Path(sys.executable).with_name("gsdata")
    subprocess.run([str(exe), *args], check=True, capture_output=True, text=True)


def _root(tmp: Path) -> Path:
    prepared = os.environ.get("GSDATA_BENCH_REPORT_ROOT")
    if prepared:
        return Path(prepared)
    _gsdata("synth-rig", str(tmp), "--cameras", "4", "--sentences", "3", "--seed", "0", "--faults", "all")
    _gsdata("ingest", str(tmp / "recording"), "--root", str(tmp / "data"))
    return tmp / "data"


def _load_ms(driver, url: str) -> list[float]:
    times = []
    for _ in range(LOADS):
        driver.get("about:blank")
        driver.get(url)
        times.append(driver.execute_script(
            "const t = performance.getEntriesByType('navigation')[0]; return t.loadEventEnd - t.startTime"))
    return times


def main() -> dict:
    sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))
    from browser import chrome

    with tempfile.TemporaryDirectory() as tmp:
        root = _root(Path(tmp))
        start = time.perf_counter()
        _gsdata("report", str(root))
        build_s = time.perf_counter() - start
        index = root / "reports" / "index.html"
        pages = sorted((index.parent / "index_files").glob("*__*.html"), key=lambda p: p.stat().st_size)
        blank = Path(tmp) / "blank.html"
        blank.write_text("<!doctype html><title>blank</title>")
        driver = chrome()
        try:
            base = _load_ms(driver, blank.as_uri())
            idx = _load_ms(driver, index.as_uri())
            seq = _load_ms(driver, pages[-1].as_uri()) if pages else []
        finally:
            driver.quit()
    out = {"root": str(root), "report_build_s": round(build_s, 2), "blank_load_ms": [round(t, 1) for t in base],
           "index_load_ms": [round(t, 1) for t in idx], "sequence_load_ms": [round(t, 1) for t in seq],
           "goal_ms": 2000}
    # Medians: on shared cores even the blank page's load sometimes takes a second or more.
    median = lambda xs: float(sorted(xs)[len(xs) // 2]) if xs else 0.0  # noqa: E731
    slowest = max(median(idx), median(seq))
    out["median_load_ms"] = round(slowest, 1)
    out["median_vs_blank"] = round(slowest / max(median(base), 1e-3), 1)
    out["meets_goal"] = slowest < 2000
    return out
