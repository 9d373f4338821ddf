"""Time tracking.render on a ~5k-vertex sphere: ms per frame for several supersampling factors, and the
numba visibility search against the tensor code it replaces (the baseline, timed in the same run).

Usage: python -m benchmarks.bench_render [--frames N] [--threads T] [--size 640x440 ...] [--ss 1 2 3]
(or main() from the `python -m benchmarks` runner). Writes one JSON object to stdout.
Per-frame medians (and the render minimum) are reported since the machine may be shared.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from dataclasses import asdict, dataclass

import torch

from tracking.render import Lambert, Texture, VertexColors, rasterize, render_rgba, supersample_intrinsics, zbuffer
from tracking.render.rasterize import visible_faces


@dataclass(frozen=True)
class Timing:
    width: int
    height: int
    ss: int
    material: str
    ms_render_rgba_median: float
    ms_render_rgba_min: float
    ms_rasterize_only_median: float
    coverage: float


def uv_sphere(rings: int, segments: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Unit sphere with `rings` latitude rings plus two poles.

    Returns verts (V, 3), faces (F, 3) int64 with outward right-hand normals, uv (V, 2).
    """
    theta = torch.linspace(0, math.pi, rings + 2, dtype=torch.float64)[1:-1]
    phi = torch.arange(segments, dtype=torch.float64) * (2 * math.pi / segments)
    t, p = torch.meshgrid(theta, phi, indexing="ij")
    ring = torch.stack([t.sin() * p.cos(), -t.cos(), t.sin() * p.sin()], -1).reshape(-1, 3)
    verts = torch.cat(
        [
            torch.tensor([[0.0, -1.0, 0.0]], dtype=torch.float64),
            ring,
            torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64),
        ]
    )
    grid = torch.arange(rings * segments).reshape(rings, segments) + 1
    nxt = grid.roll(-1, 1)
    quads_a = torch.stack([grid[:-1], grid[1:], nxt[1:]], -1).reshape(-1, 3)
    quads_b = torch.stack([grid[:-1], nxt[1:], nxt[:-1]], -1).reshape(-1, 3)
    top = torch.stack([torch.zeros(segments, dtype=torch.int64), grid[0], nxt[0]], -1)
    bottom = torch.stack([torch.full((segments,), verts.shape[0] - 1), nxt[-1], grid[-1]], -1)
    faces = torch.cat([top, quads_a, quads_b, bottom])
    tri = verts[faces]
    outward = (torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]) * tri.mean(1)).sum(1) > 0
    faces = torch.where(outward[:, None], faces, faces[:, [0, 2, 1]])
    uv = torch.stack(
        [torch.atan2(verts[:, 2], verts[:, 0]) / (2 * math.pi) + 0.5, 0.5 - verts[:, 1] * 0.5], -1
    )
    return verts.float(), faces, uv.float()


def rotation_y(angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def elapsed_ms(call) -> float:
    start = time.perf_counter()
    call()
    return (time.perf_counter() - start) * 1e3


def sphere_scene(width: int, height: int, frames: int):
    """The benchmark sphere, its uv, intrinsics filling 80% of the image height, and frames + 1 poses turning
    it about y: (verts, faces, uv, K, poses)."""
    verts, faces, uv = uv_sphere(59, 85)
    focal = 0.8 * height / (2 * 0.1 / 0.5)
    K = torch.tensor([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]])
    poses = [verts * 0.1 @ rotation_y(0.05 * i).T + torch.tensor([0.0, 0.0, 0.5]) for i in range(frames + 1)]
    return verts, faces, uv, K, poses


def time_config(width: int, height: int, ss: int, material_name: str, frames: int) -> Timing:
    verts, faces, uv, K, poses = sphere_scene(width, height, frames)
    gen = torch.Generator().manual_seed(0)
    if material_name == "vertex_colors":
        material = VertexColors(torch.rand(verts.shape[0], 3, generator=gen))
    else:
        material = Texture(uv=uv, uv_faces=faces, image=torch.rand(512, 512, 3, generator=gen))
    light = Lambert(direction=(0.3, -0.5, -1.0))
    render_rgba(poses[0], faces, K, height, width, material, ss=ss, lighting=light)

    full = [
        elapsed_ms(
            lambda pose=pose: render_rgba(pose, faces, K, height, width, material, ss=ss, lighting=light)
        )
        for pose in poses[1:]
    ]
    K_fine = supersample_intrinsics(K, ss)
    raster = [
        elapsed_ms(lambda pose=pose: rasterize(pose, faces, K_fine, height * ss, width * ss))
        for pose in poses[1:]
    ]
    alpha = render_rgba(poses[0], faces, K, height, width, material, ss=ss).rgba[..., 3]
    return Timing(
        width,
        height,
        ss,
        material_name,
        round(statistics.median(full), 2),
        round(min(full), 2),
        round(statistics.median(raster), 2),
        round(float(alpha.mean()), 4),
    )


def time_visibility(width: int, height: int, frames: int) -> dict:
    """Median ms of the visibility search (nearest face per pixel) compiled and as tensor code."""
    _, faces, _, K, poses = sphere_scene(width, height, frames)
    out = {"width": width, "height": height}
    for name, compiled in (("tensor", False), ("compiled", True)):
        if compiled and not zbuffer.available():
            return {**out, "compiled": "numba is not installed"}
        visible_faces("bench", poses[0], faces, K, height, width, 0.01, False, 0.5, compiled=compiled)
        out[f"ms_{name}_median"] = round(statistics.median(
            elapsed_ms(lambda pose=pose: visible_faces("bench", pose, faces, K, height, width, 0.01, False, 0.5,
                                                       compiled=compiled))
            for pose in poses[1:]), 3)
    out["compiled_speedup"] = round(out["ms_tensor_median"] / out["ms_compiled_median"], 2)
    return out


def time_differentiable_head(frames: int) -> dict:
    """Median ms of one forward + backward pass of the differentiable renderer (soft alpha and vertex
    colours) over the synthetic head at 640x440, the tracker's unit of work at full rig resolution."""
    from synth.head import build_head
    from tracking.render import render

    assets = build_head(0).assets
    v = torch.tensor(assets.v_template, dtype=torch.float32)
    verts = torch.stack([v[:, 0], -v[:, 1], 0.6 - v[:, 2]], 1)  # FLAME axes to a camera facing the head
    faces = torch.tensor(assets.f, dtype=torch.int64)
    K = torch.tensor([[900.0, 0.0, 319.5], [0.0, 900.0, 219.5], [0.0, 0.0, 1.0]])
    colours = torch.rand(verts.shape[0], 3, generator=torch.Generator().manual_seed(0))

    def once(pose: torch.Tensor) -> None:
        x = pose.clone().requires_grad_(True)
        out = render(x, faces, K, 440, 640, attributes=colours, backend="torch")
        (out.alpha.sum() + out.attributes.sum()).backward()

    poses = [(verts - torch.tensor([0.0, 0.0, 0.6])) @ rotation_y(0.02 * i).T + torch.tensor([0.0, 0.0, 0.6])
             for i in range(frames + 1)]
    once(poses[0])
    times = [elapsed_ms(lambda pose=pose: once(pose)) for pose in poses[1:]]
    return {"vertices": verts.shape[0], "faces": faces.shape[0], "ms_forward_backward_median":
            round(statistics.median(times), 2), "ms_forward_backward_min": round(min(times), 2)}


def main(
    frames: int = 20,
    threads: int = 2,
    sizes: tuple[str, ...] = ("640x440",),
    factors: tuple[int, ...] = (1, 2, 3),
) -> dict:
    """Time every (size, ss, material) combination; returns the JSON-ready report."""
    torch.set_num_threads(threads)
    verts, faces, _ = uv_sphere(59, 85)
    timings = [
        time_config(*map(int, size.split("x")), ss, material, frames)
        for size in sizes
        for ss in factors
        for material in ("vertex_colors", "texture")
    ]
    return {
        "mesh": {"vertices": verts.shape[0], "faces": faces.shape[0]},
        "threads": threads,
        "frames": frames,
        "torch": torch.__version__,
        "machine": platform.processor() or platform.machine(),
        "timings": [asdict(t) for t in timings],
        "visibility": [time_visibility(*map(int, size.split("x")), frames) for size in sizes],
        "differentiable_head_640x440": time_differentiable_head(frames),
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--size", nargs="+", default=["640x440"], help="WIDTHxHEIGHT")
    parser.add_argument("--ss", nargs="+", type=int, default=[1, 2, 3])
    args = parser.parse_args()
    report = main(args.frames, args.threads, tuple(args.size), tuple(args.ss))
    sys.stdout.write(json.dumps(report, indent=2) + "\n")
