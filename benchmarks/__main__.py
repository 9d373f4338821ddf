"""`python -m benchmarks [NAME ...]`: run benchmarks, print one JSON object keyed by name."""

from __future__ import annotations

import importlib
import json
import sys

BENCHMARKS = {
    "dag": "benchmarks.bench_dag",
    "render": "benchmarks.bench_render",
    "ingest": "benchmarks.bench_ingest",
    "align": "benchmarks.bench_align",
    "track": "benchmarks.bench_track",
    "splat": "benchmarks.bench_splat",
    "report": "benchmarks.bench_report",
    "release": "benchmarks.bench_release",
    "avatar": "benchmarks.bench_avatar",
    "speech": "benchmarks.bench_speech",
}


def main(argv: list[str]) -> int:
    names = argv or list(BENCHMARKS)
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        print(f"unknown benchmark(s) {unknown}; known: {', '.join(BENCHMARKS)}", file=sys.stderr)
        return 2
    results = {}
    for name in names:
        print(f"benchmark {name} ...", file=sys.stderr, flush=True)
        results[name] = importlib.import_module(BENCHMARKS[name]).main()
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
