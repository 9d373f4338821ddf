"""Release throughput and memory.

Throughput: MB/s of packing a root of incompressible frames (stored tars, as JPEG parts are) against GNU
`tar` writing the same files (sorted, fixed owner and mtime, ustar) to the same disk; against that `tar`
followed by an fsync of its output ('tar_fsync': pack fsyncs every archive before publishing); and against
what the shell needs for the same manifest ('shell': `sha256sum` of the files, that `tar`, `sha256sum` of
the tar); and of `gsdata release verify` (archive and member hashes) against `sha256sum` over the same
archives. Like with like: before each timed command the dirty pages are written back (`sync`) and the inputs
read once, so every contender starts on a warm page cache and an idle disk queue. Two rounds, each timing
every contender, both reported (the machine is shared); wall and CPU seconds both. Goal: ratios >= 0.8.
Memory: peak RSS of a process that packs and verifies as the input doubles twice (goal: flat).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FRAME_BYTES = 256 * 1024
SIZES_MB = (64, 128, 256)


def _root(path: Path, megabytes: int):
    """A root of one consenting subject whose sequences hold `megabytes` of random frames at /2."""
    from gsdata import schema
    from gsdata.dataset import init_root
    from gsdata.rig import AudioChannel, Rig, RigCamera, write_rig

    layout = init_root(path)
    cams = ("c0", "c1", "c2", "c3")
    write_rig(layout.rig_file("S1"), Rig("bench", 30.0, 3.0, tuple(RigCamera(c, 64, 64) for c in cams), 16000,
                                         (AudioChannel(0, "speech"),)))
    schema.write(layout.consent_file("S1"), "consent", {"subject": "S1", "status": "granted", "parts": ["all"],
                                                          "licence": "CC-BY-4.0", "until": None,
                                                          "recorded": "2026-01-01"})
    n = megabytes * 2**20 // FRAME_BYTES
    for i in range(n):
        q, c, k = f"SEQ{i % 8}", cams[(i // 8) % 4], i // 32
        img = layout.image("S1", q, c, k, 2)
        img.parent.mkdir(parents=True, exist_ok=True)
        img.write_bytes(os.urandom(FRAME_BYTES))
    return layout


def _child(cmd: list[str], **kw) -> tuple[float, float, int]:
    """(wall s, CPU s, peak RSS bytes) of a command."""
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, **kw)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - start
    if status != 0:
        raise RuntimeError(f"{cmd[0]} failed: {proc.stderr.read().decode()[-2000:]}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss * 1024


def _pack_and_verify(root: Path, version: str) -> dict:
    """Time build_release and verify_release in this process (imports done before)."""
    from gsdata.layout import Layout
    from gsdata.release.config import ReleaseConfig
    from gsdata.release.pack import build_release
    from gsdata.release.verify import verify_release

    layout = Layout(root)
    w, c = time.perf_counter(), time.process_time()
    build_release(layout, ReleaseConfig(parts=("images_ds2",)), version)
    pack = (time.perf_counter() - w, time.process_time() - c)
    w, c = time.perf_counter(), time.process_time()
    verdict = verify_release(layout.release_dir(version))
    verify = (time.perf_counter() - w, time.process_time() - c)
    if not verdict.ok:
        raise RuntimeError(f"verify failed: {verdict.problems[:3]}")
    return {"pack": pack, "verify": verify}


def _settle(paths: list[Path]) -> None:
    """Write back every dirty page and read the inputs once: the next timed command finds the disk idle
    and its inputs in the page cache."""
    os.sync()
    for path in paths:
        with open(path, "rb", buffering=0) as fh:
            while fh.read(1 << 20):
                pass


def _throughput(tmp: Path) -> dict:
    import mlcroissant  # noqa: F401  (its import, seconds, is not packing)

    from gsdata import atomic

    tmp.mkdir(parents=True, exist_ok=True)
    layout = _root(tmp / "root", SIZES_MB[-1])
    files = sorted(str(p.relative_to(layout.root)) for p in layout.subjects_dir.rglob("*.jpg"))
    inputs = [layout.root / f for f in files]
    (tmp / "list").write_text("\n".join(files) + "\n")
    mb = sum(p.stat().st_size for p in inputs) / 1e6
    runs = []
    for _ in range(2):
        (tmp / "baseline.tar").unlink(missing_ok=True)
        atomic.remove_tree(layout.releases_dir)
        _settle(inputs)
        tar = _child(["tar", "--sort=name", "--mtime=@0", "--owner=0", "--group=0", "--numeric-owner", "--format=ustar",
                      "-cf", str(tmp / "baseline.tar"), "-C", str(layout.root), "-T", str(tmp / "list")])
        tar_fsync = _child(["sync", str(tmp / "baseline.tar")])  # coreutils sync FILE: fsync of that file
        _settle(inputs)
        ours = _pack_and_verify(layout.root, "v1")
        archives = sorted(layout.release_dir("v1").rglob("*.tar"))
        _settle(archives)
        sha = _child(["sha256sum", *map(str, archives)])
        _settle(inputs)
        files_sha = _child(["sha256sum", *files], cwd=layout.root)
        tar_sha = _child(["sha256sum", str(tmp / "baseline.tar")])
        synced = (tar[0] + tar_fsync[0], tar[1] + tar_fsync[1])
        shell = (tar[0] + files_sha[0] + tar_sha[0], tar[1] + files_sha[1] + tar_sha[1])
        pack = ours["pack"]
        runs.append({"pack": {**_rates(mb, pack, "tar", tar), **_rates(mb, pack, "tar_fsync", synced),
                              **_rates(mb, pack, "shell", shell)},
                     "verify": _rates(mb, ours["verify"], "sha256sum", sha)})
    return {"input_mb": round(mb, 1), "archives": len(archives), "runs": runs}


def _rates(mb: float, ours: tuple[float, ...], name: str, base: tuple[float, ...]) -> dict:
    """MB/s of ours and of a baseline, wall and CPU, and their ratios (ours / baseline speed)."""
    return {"mb_s_wall": round(mb / ours[0], 1), "mb_s_cpu": round(mb / ours[1], 1),
            f"{name}_mb_s_wall": round(mb / base[0], 1), f"{name}_mb_s_cpu": round(mb / base[1], 1),
            f"ratio_wall_vs_{name}": round(base[0] / ours[0], 3), f"ratio_cpu_vs_{name}": round(base[1] / ours[1], 3)}


def _memory(tmp: Path) -> dict:
    code = ("import sys; from benchmarks.bench_release import _pack_and_verify; "
            "_pack_and_verify(__import__('pathlib').Path(sys.argv[1]), 'v1')")
    out = {}
    for mb in SIZES_MB:
        layout = _root(tmp / f"mem{mb}", mb)
        _, _, peak = _child([sys.executable, "-c", code, str(layout.root)], cwd=Path(__file__).parent.parent)
        out[f"{mb}MB"] = round(peak / 2**20, 1)
    out["peak_rss_ratio"] = round(out[f"{SIZES_MB[-1]}MB"] / out[f"{SIZES_MB[0]}MB"], 3)
    return out


def main() -> dict:
    with tempfile.TemporaryDirectory(prefix="bench_release_") as tmp:
        results = _throughput(Path(tmp) / "t")
        results["peak_rss_mb"] = _memory(Path(tmp) / "m")
    results["goals"] = {"ratio": ">= 0.8", "peak_rss_ratio": "~1.0 as the input grows x4"}
    return results


if __name__ == "__main__":
    import json

    print(json.dumps(main(), indent=2))
