"""`gsdata eval --stage avatar`: LPIPS against the `lpips` package, on the avatar tests' tiny scene
(tests/avatar_scene.py)."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import avatar_scene
import numpy as np
import pytest
import torch
from lpips_reference import reference_lpips

from gsdata.step import ItemFilter
from synth.eval import avatar as avatar_eval
from training.avatar.dataset import held_out_split, read_avatar_folder
from training.avatar.evaluate import render_view
from training.avatar.head import AvatarHead
from training.avatar.model import AvatarModel
from training.avatar.train import Frames

TRAINED_ITERATIONS = 10


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A root with the tiny scene's export and a 10-iteration avatar, and a ground-truth folder."""
    from gsdata.dataset import init_root
    from training.avatar.run import train_and_write

    base = tmp_path_factory.mktemp("avatar_eval")
    scene = avatar_scene.write_scene(base / "scene")
    layout = init_root(base / "root")
    layout.subject_dir("S1").mkdir(parents=True)
    shutil.copytree(scene / "export", layout.export_dir("S1", "gaussianavatars"))
    shutil.copytree(scene / "flame", layout.flame_model_dir)
    metrics, _ = train_and_write(layout.export_dir("S1", "gaussianavatars"), layout.flame_model_dir,
                                 replace(avatar_scene.TINY_CONFIG, iterations=TRAINED_ITERATIONS),
                                 layout.training_dir("S1", "avatar"), base / "ckpt")
    (base / "gt").mkdir()
    return layout, base / "gt", metrics


def _pieces(layout):
    out = layout.training_dir("S1", "avatar")
    config = json.loads((out / "config.json").read_text())
    folder = read_avatar_folder(layout.export_dir("S1", "gaussianavatars"))
    head = AvatarHead.from_dir(layout.flame_model_dir, True)
    frames = Frames(folder, head, int(config["downscale"]))
    return AvatarModel.load(out / "avatar.pt"), folder, head, frames


def test_lpips_of_the_evaluator_is_the_lpips_packages_on_the_same_images(trained, monkeypatch):
    from training.perceptual.lpips import LPIPS

    layout, gt, metrics = trained
    judged = avatar_eval.evaluate(layout, gt, ItemFilter())
    model, folder, _, frames = _pieces(layout)
    _, held_out = held_out_split(folder, None)
    for net, prefix in avatar_eval.LPIPS_NETS.items():
        ref = reference_lpips(LPIPS(net), net, monkeypatch)
        with torch.no_grad():
            theirs = [float(ref(render_view(model, frames, v, "auto", None).permute(2, 0, 1)[None],
                                frames.image(v)[0].permute(2, 0, 1)[None], normalize=True)) for v in held_out]
        assert judged.metrics[f"{prefix}_val"] == pytest.approx(float(np.mean(theirs)), abs=1e-5)
        assert 0.0 < judged.metrics[f"{prefix}_val"] < 1.0 and 0.0 < judged.metrics[f"{prefix}_test"] < 1.0
        assert judged.details["lpips"][net]["weights"].endswith(("vgg16.ckpt", "alexnet.ckpt"))
    assert judged.metrics["psnr_val"] == pytest.approx(metrics["psnr_val"], abs=1e-6)
    assert judged.metrics["n_gaussians"] == metrics["n_gaussians"]
