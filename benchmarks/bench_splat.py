"""Time the splat renderer: forward + backward of one view, numba `cpu` against the `torch` reference.

Scene: Gaussians on the synthetic head's mesh (flat, bound to faces), seen from 1 m by a camera whose
focal length is 1.9 image widths, so the head fills the middle of the picture as in the rig.
Sizes: 10k and 30k Gaussians at 320x220 and 640x440. Both backends are timed in the same run (the
machine may be shared): `cpu` as the median of --repeats runs after one warm-up (numba compiles on first
use), `torch` as one run. Where torch sees a GPU, also gsplat forward FPS for 32k Gaussians at 1604x1100.
Prints {"cpu_ms": {...}, "torch_ms": {...}, "speedup": {...}} (keys "30k_320x220", ...); a per-stage
breakdown of the cpu backend goes to stderr.

Usage: python -m benchmarks.bench_splat [--repeats N] [--skip-torch] [--only 30k_320x220 ...]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np
import torch

from training.splat import Gaussians, SplatCamera, SplatSettings, render
from training.splat.mesh_init import gaussians_on_mesh

COUNTS = {"10k": 10_000, "30k": 30_000}
SIZES = ((320, 220), (640, 440))


def head_mesh() -> tuple[np.ndarray, np.ndarray]:
    from synth.head import build_head

    head = build_head()
    return head.assets.v_template, head.assets.f


def camera(width: int, height: int, device: str = "cpu") -> SplatCamera:
    K = torch.tensor([[1.9 * width, 0, width / 2 - 0.5], [0, 1.9 * width, height / 2 - 0.5], [0, 0, 1]])
    world_2_cam = torch.tensor([[1.0, 0, 0, 0], [0, -1, 0, 0.02], [0, 0, -1, 1.0], [0, 0, 0, 1]])
    return SplatCamera(K=K, world_2_cam=world_2_cam, width=width, height=height).to(torch.float32, device)


def forward_backward_ms(gaussians: Gaussians, cam: SplatCamera, backend: str) -> float:
    leaves = Gaussians(**{k: v.detach().clone().requires_grad_(True) for k, v in gaussians.tensors().items()})
    start = time.perf_counter()
    out = render(leaves, cam, torch.full((3,), 0.5, device=cam.K.device), backend=backend)
    (out.rgb.sum() + out.alpha.sum() + out.depth.sum()).backward()
    if cam.K.device.type == "cuda":
        torch.cuda.synchronize()
    return (time.perf_counter() - start) * 1000.0


def cpu_breakdown(gaussians: Gaussians, cam: SplatCamera) -> dict[str, float]:
    """Milliseconds per stage of one cpu forward + backward, the work counts that drive them, and the
    CPU time the process used (all threads; on a loaded machine the wall time is several times more)."""
    from training.splat import cpu
    from training.splat.cpu_project import project_cpu

    settings = SplatSettings()
    g = Gaussians(**{k: v.detach().clone().requires_grad_(True) for k, v in gaussians.tensors().items()})
    process_start = time.process_time()
    marks = [time.perf_counter()]
    p = project_cpu(g.means, g.log_scales, g.quats, g.opacity_logits, cam.K, cam.world_2_cam, cam.width, cam.height,
                    settings)
    marks.append(time.perf_counter())
    order, params = cpu.pack(p, g.rgb, settings)
    offsets, ids = cpu._bin(params, cam.width, cam.height, settings.tile_size)
    marks.append(time.perf_counter())
    color_sum, depth_sum, trans = cpu.composite_cpu(p, g.rgb, cam.width, cam.height, settings)
    marks.append(time.perf_counter())
    (color_sum.sum() + trans.sum()).backward()
    marks.append(time.perf_counter())
    ms = np.diff(marks) * 1000.0
    return {"process_cpu_ms": (time.process_time() - process_start) * 1000.0, "project_ms": ms[0],
            "pack_bin_ms": ms[1], "composite_forward_ms": ms[2],
            "backward_ms": ms[3], "visible": int(p.visible.sum()), "tile_pairs": int(len(ids))}


def gsplat_fps(vertices: np.ndarray, faces: np.ndarray, frames: int = 50) -> float:
    g = gaussians_on_mesh(vertices, faces, 32_000, seed=0)
    g = Gaussians(**{k: v.cuda() for k, v in g.tensors().items()})
    cam = camera(1604, 1100, "cuda")
    background = torch.full((3,), 0.5, device="cuda")
    with torch.no_grad():
        for _ in range(5):
            render(g, cam, background, backend="gsplat")
        torch.cuda.synchronize()
        start = time.perf_counter()
        for _ in range(frames):
            render(g, cam, background, backend="gsplat")
        torch.cuda.synchronize()
    return frames / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skip-torch", action="store_true", help="time only the cpu backend")
    parser.add_argument("--only", action="append", default=[], metavar="KEY",
                        help="time only these sizes (e.g. 30k_320x220; repeatable; default: all four)")
    args = parser.parse_args([] if argv is None else argv)
    keys = [f"{label}_{w}x{h}" for label in COUNTS for w, h in SIZES]
    unknown = sorted(set(args.only) - set(keys))
    if unknown:
        parser.error(f"--only {', '.join(unknown)}: known sizes are {', '.join(keys)}")
    vertices, faces = head_mesh()
    result: dict = {"cpu_ms": {}, "torch_ms": {}, "speedup": {}}
    for label, count in COUNTS.items():
        if args.only and not any(k.startswith(f"{label}_") for k in args.only):
            continue
        gaussians = gaussians_on_mesh(vertices, faces, count, seed=0)
        for width, height in SIZES:
            key = f"{label}_{width}x{height}"
            if args.only and key not in args.only:
                continue
            cam = camera(width, height)
            forward_backward_ms(gaussians, cam, "cpu")  # warm-up: numba compiles or loads its cache
            cpu_ms = statistics.median(forward_backward_ms(gaussians, cam, "cpu") for _ in range(args.repeats))
            result["cpu_ms"][key] = round(cpu_ms, 1)
            print(json.dumps({key: {k: round(v, 1) for k, v in cpu_breakdown(gaussians, cam).items()}}),
                  file=sys.stderr, flush=True)
            if not args.skip_torch:
                torch_ms = forward_backward_ms(gaussians, cam, "torch")
                result["torch_ms"][key] = round(torch_ms, 1)
                result["speedup"][key] = round(torch_ms / cpu_ms, 1)
    if torch.cuda.is_available():
        result["gsplat_fps_32k_1604x1100"] = round(gsplat_fps(vertices, faces), 1)
    return result


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:]), indent=2))
