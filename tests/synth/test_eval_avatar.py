"""`gsdata eval --stage avatar`: LPIPS against the `lpips` package, PSNR inside the rig's wrinkle regions, and
the Table 2 ablation (`--ablate`), on the avatar tests' tiny scene (tests/avatar_scene.py)."""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

import avatar_scene
import numpy as np
import pytest
import torch
from lpips_reference import reference_lpips

from gsdata.step import ItemFilter
from synth.eval import avatar as avatar_eval
from synth.eval.wrinkle_regions import WrinkleRegions
from training.avatar.dataset import held_out_split, read_avatar_folder
from training.avatar.evaluate import render_view, score_views
from training.avatar.head import AvatarHead
from training.avatar.model import AvatarModel
from training.avatar.train import Frames
from training.splat.camera import SplatCamera

TRAINED_ITERATIONS = 10


def write_wrinkle_truth(gt: Path, flame_dir: Path) -> Path:
    """ground_truth/head's wrinkle files for the tiny head: uv a frontal projection (the back of the head in a
    corner), and one wrinkle map darkening the upper front (a 'forehead')."""
    from tracking.flame import load_flame_dir

    v = load_flame_dir(flame_dir).v_template
    uv = np.column_stack([0.5 + v[:, 0] / 0.2, 0.5 - v[:, 1] / 0.24])
    uv[v[:, 2] < 0.02] = 0.99
    size = 64
    wrinkles = np.zeros((avatar_scene.N_EXPR, size, size, 3), np.float32)
    wrinkles[1, 8:26, 12:52] = -0.3  # v 0.125..0.4: y 0.024..0.09 on the front
    wrinkles[2, 40:44, 0:4] = -0.01  # a weak map: its region is its own strongest texels
    head = gt / "head"
    head.mkdir(parents=True)
    np.savez_compressed(head / "wrinkles.npz", wrinkles=wrinkles)
    np.save(head / "uv.npy", np.clip(uv, 0.0, 1.0))
    return gt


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
    return layout, write_wrinkle_truth(base / "gt", layout.flame_model_dir), metrics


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
    assert judged.metrics["lpips_views_val"] == len(held_out)
    assert judged.metrics["psnr_val"] == pytest.approx(metrics["psnr_val"], abs=1e-6)
    assert judged.metrics["n_gaussians"] == metrics["n_gaussians"]


def test_lpips_on_a_spread_of_the_views(trained):
    from training.avatar.evaluate import spread
    from training.perceptual.lpips import LPIPS

    assert spread(10, 3) == {0, 4, 9} and spread(3, 16) == {0, 1, 2} and spread(5, None) == set(range(5))
    layout, _, _ = trained
    model, folder, _, frames = _pieces(layout)
    views = folder.views("train")
    scores = score_views(model, frames, views, "auto", None, {"alex": LPIPS("alex")}, lpips_views=2)
    assert [bool(s.lpips) for s in scores.views] == [i in (0, len(views) - 1) for i in range(len(views))]
    assert scores.lpips_views == 2 and scores.lpips("alex") == pytest.approx(
        (scores.views[0].lpips["alex"] + scores.views[-1].lpips["alex"]) / 2)


def test_wrinkle_mask_is_the_region_texels_seen_through_the_mesh():
    """A square facing the camera, filling it, uv linear in x: the left half of the atlas is wrinkle skin."""
    wrinkles = np.zeros((2, 4, 4, 3), np.float32)
    wrinkles[0, :, :2] = -0.5
    wrinkles[0, :, 2] = -0.04  # below REGION_LEVEL of the map's peak: not a region
    vertices = torch.tensor([[-1.0, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
    regions = WrinkleRegions.from_maps(wrinkles, (vertices[:, :2].numpy() + 1) / 2)
    camera = SplatCamera(K=torch.tensor([[10.0, 0, 9.5], [0, 10, 9.5], [0, 0, 1]]), world_2_cam=torch.eye(4),
                         width=20, height=20)
    mask = regions.mask(vertices, faces, camera)
    expected = torch.zeros(20, 20, dtype=torch.bool)
    expected[:, :10] = True  # column 9's centre is at x = -0.05 (texel 1), column 10's at +0.05 (texel 2)
    assert torch.equal(mask, expected)
    with pytest.raises(ValueError, match="3 vertices, the rig's head 4"):
        regions.mask(vertices[:3], faces[:1], camera)


def test_region_psnr_is_known_when_the_target_is_wrong_only_inside(trained):
    """Targets equal to the render outside the wrinkle mask and off by 0.1 inside: 20 dB inside, and the
    whole image's PSNR is 20 dB plus the dilution by the mask's share of the pixels."""
    layout, gt, _ = trained
    model, folder, head, frames = _pieces(layout)
    regions = WrinkleRegions.read(gt / "head")

    def region(view, camera):
        return regions.mask(frames.vertices(view.timestep), head.faces, camera)

    class WrongInside(Frames):
        def image(self, view):
            rendered = render_view(model, frames, view, "auto", None)
            mask = region(view, view.camera(self.downscale))[..., None]
            return torch.where(mask, rendered + torch.where(rendered > 0.5, -0.1, 0.1), rendered), None

    wrong = WrongInside(folder, head, frames.downscale)
    views = folder.views("train") + folder.views("val")
    scores = score_views(model, wrong, views, "auto", None, region=region)
    inside = [s for s in scores.views if s.region_psnr is not None]
    assert len(inside) >= len(views) // 2
    for s in inside:
        assert s.region_psnr == pytest.approx(20.0, abs=1e-3)
        share = s.region_pixels / (frames.image(s.view)[0].shape[0] * frames.image(s.view)[0].shape[1])
        assert s.psnr == pytest.approx(20.0 - 10 * math.log10(share), abs=1e-3)
    assert all(s.psnr == math.inf for s in scores.views if s.region_psnr is None)


def test_evaluator_reports_wrinkle_psnr_and_says_when_it_cannot(trained, tmp_path):
    layout, gt, _ = trained
    judged = avatar_eval.evaluate(layout, gt, ItemFilter())
    assert math.isfinite(judged.metrics["wrinkle_psnr_val"]) and math.isfinite(judged.metrics["wrinkle_psnr_test"])
    assert judged.metrics["wrinkle_views_val"] >= 1 and judged.details["wrinkle_regions"]["measured"]
    (tmp_path / "gt").mkdir()
    blind = avatar_eval.evaluate(layout, tmp_path / "gt", ItemFilter())
    assert math.isnan(blind.metrics["wrinkle_psnr_val"]) and math.isfinite(blind.metrics["psnr_val"])
    assert "wrinkles.npz: missing" in blind.details["wrinkle_regions"]["why"]


def test_every_ablation_row_is_a_change_of_the_config():
    from synth.eval.speech import ABLATIONS as SPEECH
    from training.config import AvatarConfig, LossConfig
    from training.speech.config import SpeechConfig

    on = replace(AvatarConfig(), loss=LossConfig(perceptual=True))
    for ablation in avatar_eval.ABLATIONS:
        assert ablation.apply(on) != on, ablation.name
    ga = next(a for a in avatar_eval.ABLATIONS if a.name == "gaussianavatars").apply(on)
    assert (ga.colour.mode, ga.densify.volume_pruning, ga.loss.perceptual, ga.teeth_subdivision) == \
        ("sh", False, False, False)
    no_wrinkle = next(a for a in avatar_eval.ABLATIONS if a.name == "no_wrinkle")
    assert avatar_eval._trains_alike(no_wrinkle.apply(AvatarConfig()), AvatarConfig())  # perceptual off: unused
    assert not avatar_eval._trains_alike(no_wrinkle.apply(on), on)
    for ablation in SPEECH:
        assert ablation.apply(SpeechConfig()) != SpeechConfig(), ablation.name


def test_ablate_trains_every_row_beside_the_avatar_and_prints_one_table(trained, capsys):
    from gsdata.cli import main

    layout, gt, _ = trained
    real = layout.training_dir("S1", "avatar")
    before = {p.name: p.read_bytes() for p in real.iterdir() if p.is_file()}
    rc = main(["eval", "--root", str(layout.root), "--gt", str(gt), "--stage", "avatar", "--json", "--ablate",
               "--ablate-iterations", "2"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    metrics = json.loads(out)["avatar"]["metrics"]
    assert metrics["ablation_iterations"] == 2 and isinstance(metrics["wrinkle_psnr_gain_db"], float)
    report = json.loads(layout.eval_report("avatar").read_text())
    rows = report["details"]["ablation"]["rows"]
    assert metrics["wrinkle_psnr_gain_db"] == pytest.approx(
        rows["full"]["metrics"]["wrinkle_psnr_val"] - metrics["wrinkle_psnr_val_no_colour_mlp"], abs=1e-9)
    (table,) = report["tables"]
    assert [row[0] for row in table["rows"]] == [a.label for a in (*avatar_eval.ABLATIONS, avatar_eval.FULL)]
    assert table["text"] in err
    # perceptual losses are off in the tiny config: those rows are the full recipe, not trained again
    assert rows["no_perceptual"]["source"].startswith("= full") and rows["no_wrinkle"]["source"].startswith("= full")
    for name in ("full", "gaussianavatars", "no_mouth_subdivision", "no_colour_mlp"):
        assert rows[name]["source"].startswith("retrained"), name
        assert AvatarModel.load(layout.ablation_dir("S1", "avatar", name) / "avatar.pt").mode == \
            ("sh" if name in ("gaussianavatars", "no_colour_mlp") else "mlp")
    assert {p.name: p.read_bytes() for p in real.iterdir() if p.is_file()} == before
    assert main(["eval", "--root", str(layout.root), "--gt", str(gt), "--ablate-iterations", "2"]) == 2
    assert "needs --ablate" in capsys.readouterr().err
