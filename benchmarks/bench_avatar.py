"""Time avatar training: seconds per iteration, split into render / losses / backward / densification.

Scene: the synthetic rig's head (`synth.head.build_head`, teeth subdivided) bound one Gaussian per face,
4 cameras, images of --width x --height drawn from a ground-truth avatar (`synth.avatar_scene`). Runs
--iterations iterations of the default recipe (colour MLP, volume pruning) with densification every
--interval, once with the colour MLP and once with SH (the "w/o colour MLP" row) in the same run, so the
two are comparable on a shared machine. Prints {"mlp": {...}, "sh": {...}, "mlp_over_sh": ratio}; each row
holds s_per_iteration and its parts, the Gaussian count at the end and the process CPU time.

Usage: python -m benchmarks.bench_avatar [--iterations N] [--width W --height H] [--threads T]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path


def _row(root: Path, config, threads: int) -> dict[str, float]:
    from training.avatar.dataset import held_out_split, read_avatar_folder
    from training.avatar.head import AvatarHead
    from training.avatar.train import train_avatar

    folder = read_avatar_folder(root / "export")
    head = AvatarHead.from_dir(root / "flame", subdivide=True)
    train, _ = held_out_split(folder, None)
    warm = replace(config, iterations=2)
    train_avatar(folder, head, train, warm, root / f"warm-{config.colour.mode}", threads=threads)  # numba compiles
    cpu0, wall0 = time.process_time(), time.perf_counter()
    result = train_avatar(folder, head, train, config, root / f"ckpt-{config.colour.mode}", threads=threads)
    wall = time.perf_counter() - wall0
    n = config.iterations
    row = {"s_per_iteration": wall / n, **{f"{k}_s_per_iteration": v / n for k, v in result.timings.items()}}
    row.update(n_gaussians=len(result.model), cpu_s=time.process_time() - cpu0, wall_s=wall)
    return {k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=30)
    parser.add_argument("--width", type=int, default=200)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv if argv is not None else [])

    from synth.avatar_scene import write_scene
    from synth.head import build_head
    from training.config import AvatarConfig, ColourConfig, DensifyConfig

    with tempfile.TemporaryDirectory() as tmp:
        root = write_scene(Path(tmp), assets=build_head().assets, size=(args.width, args.height))
        base = AvatarConfig(iterations=args.iterations, downscale=1, checkpoint_every=args.iterations,
                            densify=DensifyConfig(interval=max(1, args.iterations // 3), start=1))
        rows = {mode: _row(root, replace(base, colour=ColourConfig(mode=mode)), args.threads)
                for mode in ("mlp", "sh")}
    rows["mlp_over_sh"] = round(rows["mlp"]["s_per_iteration"] / rows["sh"]["s_per_iteration"], 3)
    rows["conditions"] = {"iterations": args.iterations, "size": [args.width, args.height], "threads": args.threads}
    return rows


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:]), indent=2))
