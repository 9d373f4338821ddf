"""The Gaussian avatar on a tiny GaussianAvatars-format scene (tests/avatar_scene.py)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import avatar_scene
import numpy as np
import pytest
import torch

from training.avatar.binding import face_frames, quaternion_from_matrix, to_world
from training.avatar.checkpoint import CHECKPOINT_FILE, Checkpoint
from training.avatar.dataset import AvatarDataError, frontal_camera, held_out_split, read_avatar_folder
from training.avatar.densify import DensifyStats, densify, keep_mask, prune
from training.avatar.head import AvatarHead, subdivided_teeth
from training.avatar.model import AvatarModel, initial_model
from training.avatar.train import make_optimizer, train_avatar
from training.splat.reference import quat_to_rotmat

TINY = avatar_scene.TINY_CONFIG


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    return avatar_scene.write_scene(tmp_path_factory.mktemp("avatar"))


@pytest.fixture(scope="module")
def head(scene) -> AvatarHead:
    return AvatarHead.from_dir(scene / "flame", subdivide=True)


def test_reader_builds_gaussianavatars_camera(scene):
    folder = read_avatar_folder(scene / "export")
    view = folder.views("train")[0]
    w2c, fovx = avatar_scene.camera(avatar_scene.ANGLES[view.camera_index])
    np.testing.assert_allclose(view.world_2_cam, w2c, atol=1e-9)
    camera = view.camera(2)
    w, h = avatar_scene.SIZE[0] // 2, avatar_scene.SIZE[1] // 2
    assert (camera.width, camera.height) == (w, h)
    # fx = fy from camera_angle_x alone, principal point at the centre (pixel-centre convention).
    f = w / (2 * math.tan(fovx / 2))
    np.testing.assert_allclose(camera.K.numpy(), [[f, 0, w / 2 - 0.5], [0, f, h / 2 - 0.5], [0, 0, 1]], rtol=1e-6)
    image, alpha = view.load(2, 1.0)
    assert image.shape == (h, w, 3) and alpha.shape == (h, w)
    assert float(image[alpha < 0.01].min()) > 0.95  # composited over white
    assert folder.flame.expr.shape == (5, avatar_scene.N_EXPR)


def test_reader_names_file_and_frame_of_bad_entry(scene, tmp_path):
    doc = json.loads((scene / "export" / "transforms_train.json").read_text())
    del doc["frames"][2]["transform_matrix"]
    bad = tmp_path / "export"
    bad.mkdir()
    (bad / "transforms_train.json").write_text(json.dumps(doc))
    with pytest.raises(AvatarDataError, match=r"transforms_train.json: frame 2: needs transform_matrix"):
        read_avatar_folder(bad)


def test_held_out_camera_is_the_frontal_one_without_a_val_split(scene):
    folder = read_avatar_folder(scene / "export")
    pool = folder.views("train") + folder.views("val")
    no_val = replace(folder, splits={**folder.splits, "train": pool, "val": ()})
    assert frontal_camera(pool) == "cam1"  # yaws -50, -20, 5, 30: the mean is -8.75
    train, held = held_out_split(no_val, None)
    assert {v.camera_id for v in held} == {"cam1"} and "cam1" not in {v.camera_id for v in train}
    train, held = held_out_split(folder, "cam3")
    assert {v.camera_id for v in held} == {"cam3"} and len(train) == 12


def test_binding_frame_is_anchors():
    v = torch.tensor([[0.0, 0, 0], [2.0, 0, 0], [0.5, 1.0, 0]])
    frames = face_frames(v, torch.tensor([[0, 1, 2]]))
    # a0 = x, a1 = n(a0 x (v2 - v0)) = z, a2 = -n(a1 x a0) = -y; k = (2 + |a2 . (v2 - v0)|) / 2 = 1.5
    np.testing.assert_allclose(frames.rotation[0].numpy(), [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-7)
    assert float(frames.scale[0]) == pytest.approx(1.5)
    means, log_scales, quats = to_world(frames, torch.tensor([0]), torch.tensor([[0.0, 0, 1.0]]),
                                        torch.zeros(1, 3), torch.tensor([[1.0, 0, 0, 0]]))
    centroid = v.mean(0)
    np.testing.assert_allclose(means[0].numpy(), (centroid + 1.5 * frames.rotation[0][:, 2]).numpy(), atol=1e-6)
    assert float(log_scales[0, 0]) == pytest.approx(math.log(1.5))
    np.testing.assert_allclose(quat_to_rotmat(quats)[0].numpy(), frames.rotation[0].numpy(), atol=1e-6)


def test_quaternion_from_matrix_round_trips():
    q = torch.nn.functional.normalize(torch.randn(200, 4, generator=torch.Generator().manual_seed(0)), dim=-1)
    back = quaternion_from_matrix(quat_to_rotmat(q))
    np.testing.assert_allclose(quat_to_rotmat(back).numpy(), quat_to_rotmat(q).numpy(), atol=1e-5)


def test_teeth_subdivision_detected_and_switchable(scene, head):
    corners = subdivided_teeth(avatar_scene.tiny_head())
    assert corners is not None and len(corners) % 3 == 0
    plain = AvatarHead.from_dir(scene / "flame", subdivide=False)
    assert len(head.initial_faces) == len(head.faces)
    assert len(plain.initial_faces) == len(head.faces) - len(corners)


def test_densify_keeps_binding_and_moves_adam_state(head):
    model = initial_model(head.faces, torch.as_tensor(head.initial_faces), 3, "mlp", 4, 8, 1, 0)
    optimizer = make_optimizer(model, TINY)
    model.means.grad = torch.ones_like(model.means)
    optimizer.step()
    n = len(model)
    stats = DensifyStats(grad_sum=torch.zeros(n), count=torch.ones(n))
    stats.grad_sum[:10] = 1.0  # high gradient on the first ten
    scale = torch.ones(len(head.faces)) * 0.01
    parents = model.binding[:10].clone()
    cloned, split = densify(model, optimizer, stats, scale, extent=10.0, config=TINY.densify,
                            generator=torch.Generator().manual_seed(0))
    assert (cloned, split) == (10, 0) and len(model) == n + 10
    assert torch.equal(model.binding[-10:], parents)
    state = optimizer.state[model.means]
    assert state["exp_avg"].shape == (n + 10, 3) and float(state["exp_avg"][-10:].abs().sum()) == 0.0
    big = torch.ones(len(head.faces))
    stats = DensifyStats(grad_sum=torch.zeros(len(model)), count=torch.ones(len(model)))
    stats.grad_sum[:5] = 1.0
    cloned, split = densify(model, optimizer, stats, big, extent=1.0, config=TINY.densify,
                            generator=torch.Generator().manual_seed(0))
    assert (cloned, split) == (0, 5) and len(model) == n + 15


def test_volume_pruning_keeps_top_k_and_every_face(head):
    model = initial_model(head.faces, torch.as_tensor(head.initial_faces).repeat(3), 3, "sh", 4, 8, 0, 0)
    with torch.no_grad():
        model.opacity_logits.copy_(torch.linspace(-5, 5, len(model)))
    scale = torch.ones(len(head.faces))
    n_faces = len(head.faces)
    config = replace(TINY.densify, max_gaussians=n_faces + 10)
    keep = keep_mask(model, scale, config)
    assert int(keep.sum()) == n_faces + 10
    assert keep[-(n_faces + 10):].all()  # the most opaque (same volume)
    config = replace(TINY.densify, max_gaussians=5)
    optimizer = make_optimizer(model, TINY)
    prune(model, optimizer, scale, config)
    assert len(model) == n_faces and torch.equal(model.binding.sort().values, torch.arange(n_faces))


def test_training_learns_and_is_deterministic(scene, head, tmp_path):
    folder = read_avatar_folder(scene / "export")
    train, held = held_out_split(folder, None)
    a = train_avatar(folder, head, train, TINY, tmp_path / "a")
    b = train_avatar(folder, head, train, TINY, tmp_path / "b")
    assert a.curves.psnr[-1] > a.curves.psnr[0] + 3.0
    assert a.curves.n_gaussians[-1] != a.curves.n_gaussians[0]  # densification ran
    for name, value in a.model.state_dict().items():
        assert torch.equal(value, b.model.state_dict()[name]), name
    assert (tmp_path / "a" / CHECKPOINT_FILE).is_file()


@pytest.mark.slow
def test_killed_run_resumes_from_its_checkpoint(scene, head, tmp_path):
    folder = read_avatar_folder(scene / "export")
    train, _ = held_out_split(folder, None)
    config = avatar_scene.RESUME_CONFIG
    whole = train_avatar(folder, head, train, config, tmp_path / "whole")
    ckpt = tmp_path / "killed"
    script = (f"import sys; sys.path.insert(0, {str(Path(__file__).parents[1])!r})\n"
              f"import avatar_scene; avatar_scene.train_resume_config({str(scene)!r}, {str(ckpt)!r})\n")
    proc = subprocess.Popen([sys.executable, "-c", script], env={**os.environ, "PYTHONHASHSEED": "0"})
    path = ckpt / CHECKPOINT_FILE
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if path.is_file() and Checkpoint.load(path).iteration >= 10:
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    reached = Checkpoint.load(path).iteration
    assert 10 <= reached < 60, "the subprocess must be killed mid-training"
    resumed = train_avatar(folder, head, train, config, ckpt)
    assert resumed.resumed_from == reached
    for name, value in whole.model.state_dict().items():
        assert torch.equal(value, resumed.model.state_dict()[name]), name
    assert resumed.curves.iteration == whole.curves.iteration


def test_model_loads_with_weights_only(head, tmp_path):
    model = initial_model(head.faces, torch.as_tensor(head.initial_faces), 3, "mlp", 4, 8, 1, 0)
    model.save(tmp_path / "avatar.pt")
    back = AvatarModel.load(tmp_path / "avatar.pt")
    assert back.meta() == model.meta()
    for name, value in model.state_dict().items():
        assert torch.equal(value, back.state_dict()[name])


def test_outputs_of_a_run(scene, tmp_path):
    import av

    from training.avatar.run import train_and_write
    from training.splat.ply import read_ply
    from training.splat.reference import SH_C0

    out = tmp_path / "avatar"
    metrics, warnings = train_and_write(scene / "export", scene / "flame", replace(TINY, iterations=20), out,
                                        tmp_path / "ckpt")
    assert metrics["n_val_views"] == 4 and metrics["n_test_views"] == 4 and metrics["iterations"] == 20
    assert 5.0 < metrics["psnr_val"] < 60.0 and 0.0 < metrics["ssim_val"] <= 1.0
    assert any("perceptual" in w for w in warnings)
    model = AvatarModel.load(out / "avatar.pt")
    ply = read_ply(out / "point_cloud.ply")
    assert torch.equal(ply.binding.long(), model.binding)
    np.testing.assert_allclose(ply.means.numpy(), model.means.detach().numpy(), atol=1e-6)  # local, as GA stores
    np.testing.assert_allclose((ply.sh[:, 0] * SH_C0 + 0.5).numpy(), model.neutral_frontal_rgb().numpy(), atol=1e-5)
    with np.load(out / "flame_param.npz") as table:
        assert table["expr"].shape == (5, avatar_scene.N_EXPR) and table["rotation"].shape == (5, 3)
    colour = torch.load(out / "colour_mlp.pt", weights_only=True)
    assert colour["latents"].shape == (len(model), model.meta()["latent_dim"])
    report = json.loads((out / "report.json").read_text())
    assert report["held_out_camera"] == "cam1" and report["perceptual"] == "off"
    with av.open(str(out / "orbit.mp4")) as video:
        assert sum(1 for _ in video.decode(video=0)) == TINY.video_frames
    for picture in ("heldout.png", "curves.png"):
        assert (out / picture).stat().st_size > 1000


def test_from_export_needs_flame_dir(scene, tmp_path):
    gsdata = str(Path(sys.executable).with_name("gsdata"))
    done = subprocess.run([gsdata, "train", "--from-export", str(scene / "export"), "-o", str(tmp_path / "out")],
                          capture_output=True, text=True)
    assert done.returncode != 0 and "--flame-dir" in done.stderr


def test_eval_rerenders_the_saved_avatar(scene, tmp_path):
    import shutil

    from gsdata.dataset import init_root
    from gsdata.step import ItemFilter
    from synth.eval.avatar import evaluate
    from training.avatar.run import train_and_write

    layout = init_root(tmp_path / "root")
    layout.subject_dir("S1").mkdir(parents=True)
    shutil.copytree(scene / "export", layout.export_dir("S1", "gaussianavatars"))
    shutil.copytree(scene / "flame", layout.flame_model_dir)
    out = layout.training_dir("S1", "avatar")
    metrics, _ = train_and_write(layout.export_dir("S1", "gaussianavatars"), layout.flame_model_dir,
                                 replace(TINY, iterations=10), out, tmp_path / "ckpt")
    judged = evaluate(layout, tmp_path / "no-gt", ItemFilter()).metrics
    assert judged["psnr_val"] == pytest.approx(metrics["psnr_val"], abs=1e-6)
    assert judged["psnr_test"] == pytest.approx(metrics["psnr_test"], abs=1e-6)
    assert judged["n_gaussians"] == metrics["n_gaussians"]


@pytest.mark.slow
def test_train_stage_runs_the_avatar_step(scene, tmp_path):
    import shutil

    from gsdata.dataset import init_root

    layout = init_root(tmp_path / "root")
    layout.subject_dir("S1").mkdir(parents=True)
    shutil.copytree(scene / "export", layout.export_dir("S1", "gaussianavatars"))
    shutil.copytree(scene / "flame", layout.flame_model_dir)
    gsdata = str(Path(sys.executable).with_name("gsdata"))
    done = subprocess.run([gsdata, "train", "--root", str(layout.root), "--avatar.iterations", "6",
                           "--avatar.downscale", "1", "--avatar.video-frames", "2"], capture_output=True, text=True)
    # the root holds only an export: the avatar trains, the speech model (no splits, no tracking) fails by name
    assert done.returncode == 1 and "avatar: 1/1 done" in done.stderr, done.stderr
    assert f"speech S1: missing input {Path('subjects') / 'S1' / 'splits.json'}" in done.stderr, done.stderr
    out = layout.training_dir("S1", "avatar")
    assert (out / "checkpoint.pt").is_file() and (out / "point_cloud.ply").is_file()
    assert not layout.training_checkpoints("S1", "avatar").exists()  # the working checkpoint is cleared
    report = json.loads(next((layout.root / "reports" / "avatar").glob("*.json")).read_text())
    assert report["metrics"]["iterations"] == 6
    assert all((layout.root / p).is_file() for p in report["pictures"])


def test_opacity_pruning_recipe_drops_transparent_but_keeps_every_face(head):
    model = initial_model(head.faces, torch.as_tensor(head.initial_faces).repeat(2), 3, "sh", 4, 8, 0, 0)
    n_faces = len(head.faces)
    with torch.no_grad():
        model.opacity_logits[:n_faces] = -10.0  # first copy of every face transparent
        model.opacity_logits[:5] = -12.0
        model.opacity_logits[n_faces:n_faces + 5] = -11.0  # ... and the second copy too for faces 0..4
    keep = keep_mask(model, torch.ones(n_faces), replace(TINY.densify, volume_pruning=False))
    assert not keep[5:n_faces].any() and keep[n_faces + 5:].all()
    # faces 0..4 lost both Gaussians by the threshold: each keeps its most opaque one
    assert keep[n_faces:n_faces + 5].all() and not keep[:5].any()


def test_parameters_that_do_not_fit_the_head_are_refused(scene, head):
    folder = read_avatar_folder(scene / "export")
    big = replace(folder.flame, static_offset=torch.zeros(1, head.layer.n_vertices + 7, 3))
    with pytest.raises(AvatarDataError, match=r"static_offset has \d+ vertices, the head model"):
        head.check(big, scene / "export")
    wide = replace(folder.flame, expr=torch.zeros(len(folder.flame.timesteps), head.layer.n_expr + 1))
    with pytest.raises(AvatarDataError, match="expression"):
        head.check(wide, scene / "export")


def test_perceptual_terms_train(scene, head, tmp_path):
    folder = read_avatar_folder(scene / "export")
    train, _ = held_out_split(folder, None)
    config = replace(TINY, iterations=4, loss=replace(TINY.loss, perceptual=True, global_backbone="vgg"))
    result = train_avatar(folder, head, train, config, tmp_path / "p")
    assert result.global_backbone.startswith("VGG16")
    plain = train_avatar(folder, head, train, replace(config, loss=replace(config.loss, perceptual=False)),
                         tmp_path / "q")
    assert result.curves.loss[-1] > plain.curves.loss[-1]  # the perceptual terms join the total


def test_a_perceptual_term_weighted_zero_is_not_computed():
    from training.avatar.perceptual_terms import PerceptualTerms

    terms = PerceptualTerms.build(replace(TINY.loss, perceptual=True, global_backbone="vgg", lambda_wrinkle=0.0))
    image = torch.rand(40, 48, 3, generator=torch.Generator().manual_seed(0))
    out = terms(image, image.flip(0), torch.ones(40, 48), torch.Generator().manual_seed(1))
    assert set(out) == {"global", "patch"} and all(float(v) > 0 for v in out.values())
