"""The avatar's training loop: one random training view per iteration, Adam, densification, checkpoints.

Deterministic on CPU for a seed: the view order and split samples come from one torch generator (saved
in the checkpoint), the cpu splat backend sums its gradients without atomics. The position learning rate
decays exponentially from lr.position_init to lr.position_final over the run (3DGS / the paper); the
other rates are constant. A checkpoint is written every `checkpoint_every` iterations and at the end;
a run finding a checkpoint made with the same config resumes from it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from training.avatar.binding import face_frames
from training.avatar.checkpoint import CHECKPOINT_FILE, Checkpoint, CheckpointError, Curves
from training.avatar.dataset import AvatarFolder, AvatarView
from training.avatar.densify import DensifyStats, densify, prune
from training.avatar.head import AvatarHead
from training.avatar.losses import avatar_loss, psnr
from training.avatar.model import AvatarModel, initial_model
from training.config import AvatarConfig
from training.splat.dispatch import render

log = logging.getLogger(__name__)
BACKGROUND = 1.0  # white, as the paper and GaussianAvatars' --white_background
UNTRACKED = ("threads", "log_every", "checkpoint_every", "video_frames")
"""Config fields that do not change the trained avatar (not part of the resume key)."""

Progress = Callable[[int, int, float, float, int], None]
"""(iteration, total, loss, psnr, n_gaussians)"""


@dataclass
class TrainResult:
    model: AvatarModel
    curves: Curves
    iterations: int
    elapsed_s: float
    """Training wall time, seconds, summed over resumed runs."""
    resumed_from: int
    """Iteration the run resumed from (0: fresh)."""
    global_backbone: str | None
    """The network the global perceptual loss ran (None: perceptual losses off)."""
    timings: dict[str, float]
    """Seconds spent in render / backward / losses / densification during this run."""


def config_key(config: AvatarConfig) -> str:
    table = {k: v for k, v in dataclasses.asdict(config).items() if k not in UNTRACKED}
    return hashlib.sha1(json.dumps(table, sort_keys=True, default=str).encode()).hexdigest()[:16]


def position_lr(config: AvatarConfig, iteration: int) -> float:
    t = min(iteration / max(config.iterations, 1), 1.0)
    return math.exp((1 - t) * math.log(config.lr.position_init) + t * math.log(config.lr.position_final))


def make_optimizer(model: AvatarModel, config: AvatarConfig) -> torch.optim.Adam:
    lr = config.lr
    groups = [{"params": [model.means], "lr": lr.position_init, "name": "means"},
              {"params": [model.log_scales], "lr": lr.scaling, "name": "log_scales"},
              {"params": [model.quats], "lr": lr.rotation, "name": "quats"},
              {"params": [model.opacity_logits], "lr": lr.opacity, "name": "opacity_logits"}]
    if model.mode == "mlp":
        groups += [{"params": [model.latents], "lr": lr.latent, "name": "latents"},
                   {"params": list(model.mlp.parameters()), "lr": lr.mlp, "name": "mlp"}]
    else:
        groups.append({"params": [model.sh], "lr": lr.sh, "name": "sh"})
    return torch.optim.Adam(groups, lr=lr.position_init, eps=1e-15)


class Frames:
    """Cached posed meshes and loaded images of the views a run uses."""

    def __init__(self, folder: AvatarFolder, head: AvatarHead, downscale: int) -> None:
        self.folder, self.head, self.downscale = folder, head, downscale
        self._vertices: dict[int, torch.Tensor] = {}
        self._images: dict[Path, tuple[torch.Tensor, torch.Tensor]] = {}

    def vertices(self, timestep: int) -> torch.Tensor:
        if timestep not in self._vertices:
            self._vertices[timestep] = self.head.vertices(self.folder.flame, timestep)
        return self._vertices[timestep]

    def image(self, view: AvatarView) -> tuple[torch.Tensor, torch.Tensor]:
        """(H,W,3) float32 image over the background and (H,W) mask; cached as float16 (half the memory:
        the CI rig's avatar frames at /2 are about 700 views of 320x220)."""
        if view.image_path not in self._images:
            rgb, alpha = view.load(self.downscale, BACKGROUND)
            self._images[view.image_path] = (rgb.half(), alpha.half())
        rgb, alpha = self._images[view.image_path]
        return rgb.float(), alpha.float()

    def draw(self, model: AvatarModel, view: AvatarView, backend: str, settings):
        """Render ``model`` posed at the view's timestep from its camera."""
        flame = self.folder.flame.frame(view.timestep)
        camera = view.camera(self.downscale)
        centre = torch.as_tensor(view.centre, dtype=torch.float32)
        gaussians = model.gaussians(self.vertices(view.timestep), flame["expr"][0], flame["rotation"][0], centre)
        background = torch.full((3,), BACKGROUND)
        return render(gaussians, camera, background, backend=backend, settings=settings), camera


def scene_extent(views: tuple[AvatarView, ...]) -> float:
    """3DGS's camera extent: 1.1 x the largest distance of a camera centre from their mean."""
    centres = np.stack([v.centre for v in views])
    return 1.1 * float(np.linalg.norm(centres - centres.mean(0), axis=1).max())


def _start(folder: AvatarFolder, head: AvatarHead, config: AvatarConfig, path: Path, key: str):
    model = initial_model(head.faces, torch.as_tensor(head.initial_faces), head.layer.n_expr, config.colour.mode,
                          config.colour.latent_dim, config.colour.hidden, config.colour.sh_degree, config.seed)
    if path.is_file():
        try:
            ckpt = Checkpoint.load(path)
        except CheckpointError as error:
            log.warning("%s; starting over", error)
        else:
            if ckpt.config_key == key and ckpt.iteration <= config.iterations:
                model = AvatarModel.from_state(ckpt.model)
                optimizer = make_optimizer(model, config)
                optimizer.load_state_dict(ckpt.optimizer)
                stats = DensifyStats(**ckpt.densify)
                generator = torch.Generator()
                generator.set_state(ckpt.generator)
                log.info("resuming from %s at iteration %d", path, ckpt.iteration)
                return model, optimizer, stats, generator, ckpt.curves, ckpt.iteration, ckpt.elapsed_s
            log.warning("%s was written with other settings; starting over", path)
    generator = torch.Generator().manual_seed(config.seed)
    return model, make_optimizer(model, config), DensifyStats.zeros(len(model)), generator, Curves(), 0, 0.0


def set_threads(threads: int) -> None:
    """numba (the splat compositor) gets ``threads``; torch one: its ops here are small, and its OpenMP pool
    spinning beside numba's made an iteration about 10x slower on the shared 2-core machine (measured)."""
    from tracking.render.jit import numba

    torch.set_num_threads(1)
    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))


def train_avatar(folder: AvatarFolder, head: AvatarHead, views: tuple[AvatarView, ...], config: AvatarConfig,
                 checkpoint_dir: Path, progress: Progress | None = None, stop_after: int | None = None,
                 threads: int = 1) -> TrainResult:
    """Train (or resume) an avatar on ``views``; checkpoints in ``checkpoint_dir``. ``stop_after`` ends the
    run early after that many iterations of the schedule (for tests of resuming)."""
    set_threads(threads)
    torch.manual_seed(config.seed)
    key = config_key(config)
    path = Path(checkpoint_dir) / CHECKPOINT_FILE
    model, optimizer, stats, generator, curves, start, elapsed = _start(folder, head, config, path, key)
    frames = Frames(folder, head, config.downscale)
    perceptual = None
    if config.loss.perceptual:
        from training.avatar.perceptual_terms import PerceptualTerms

        perceptual = PerceptualTerms.build(config.loss)
    extent = scene_extent(views)
    d = config.densify
    last_densify = int(d.stop_fraction * config.iterations)
    timings = dict.fromkeys(("render", "backward", "losses", "densification"), 0.0)
    began = time.monotonic()
    end = config.iterations if stop_after is None else min(config.iterations, stop_after)
    for it in range(start + 1, end + 1):
        view = views[int(torch.randint(len(views), (1,), generator=generator))]
        for group in optimizer.param_groups:
            if group["name"] == "means":
                group["lr"] = position_lr(config, it)
        t0 = time.perf_counter()
        out, camera = frames.draw(model, view, config.backend, config.splat)
        t1 = time.perf_counter()
        target, mask = frames.image(view)
        terms = avatar_loss(out.rgb, target, model.means, model.log_scales, config.loss)
        total = terms.total
        if perceptual is not None:
            total = total + sum(perceptual(out.rgb, target, mask, generator).values())
        t2 = time.perf_counter()
        total.backward()
        t3 = time.perf_counter()
        stats.add(out, camera.width, camera.height)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        timings["render"] += t1 - t0
        timings["losses"] += t2 - t1
        timings["backward"] += t3 - t2
        if d.start <= it <= last_densify and it % d.interval == 0:
            t4 = time.perf_counter()
            scale = face_frames(frames.vertices(view.timestep), head.faces).scale
            densify(model, optimizer, stats, scale, extent, d, generator)
            prune(model, optimizer, scale, d)
            stats = DensifyStats.zeros(len(model))
            timings["densification"] += time.perf_counter() - t4
        if it % config.log_every == 0 or it == end:
            value = psnr(out.rgb.detach().clamp(0, 1), target)
            curves.add(it, float(total.detach()), value, len(model))
            if progress is not None:
                progress(it, config.iterations, float(total.detach()), value, len(model))
        if it % config.checkpoint_every == 0 or it == end:
            now = elapsed + time.monotonic() - began
            Checkpoint(iteration=it, model=model.state(), optimizer=optimizer.state_dict(), densify=stats.state(),
                       generator=generator.get_state(), curves=curves, config_key=key, elapsed_s=now).save(path)
    return TrainResult(model=model, curves=curves, iterations=end, elapsed_s=elapsed + time.monotonic() - began,
                       resumed_from=start, timings=timings,
                       global_backbone=perceptual.global_name if perceptual is not None else None)
