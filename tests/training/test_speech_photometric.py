"""Step (b) of the speech model (App. B, Eq. 18-21) and the avatar-rendered animation, on the avatar tests'
tiny scene (tests/avatar_scene.py) copied into a root with a 10-iteration avatar."""

from __future__ import annotations

import shutil
from dataclasses import replace

import avatar_scene
import numpy as np
import pytest
import torch

from gsdata import schema
from gsdata.media.wav import write_wav
from synth.avatar_scene import SEQUENCE
from training.speech.config import SpeechAudioConfig, SpeechConfig, SpeechModelConfig, SpeechScheduleConfig
from training.speech.data import SpeechSequence, SubjectModel
from training.speech.model import Sizes
from training.speech.photometric import AvatarRefiner, AvatarRig, save_colour
from training.speech.train import Stats, _iteration, build_model, frozen_features, train

FPS, RATE, SUBJECT = 25.0, 16_000, "S1"
TINY_MODEL = SpeechModelConfig(lip_dim=8, wrinkle_dim=8, expr_dim=8, decoder_dim=8, heads=1, feedforward=16,
                               encoder_layers=1, decoder_layers=1)


def speech_config(**schedule) -> SpeechConfig:
    return SpeechConfig(model=TINY_MODEL, audio=SpeechAudioConfig(train_encoder=False),
                        schedule=SpeechScheduleConfig(encoder_iterations=0, vertex_iterations=0, **schedule))


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """A root holding the tiny scene's export and head model and a 10-iteration avatar of subject S1."""
    from gsdata.dataset import init_root
    from training.avatar.run import train_and_write

    base = tmp_path_factory.mktemp("speech_photo")
    scene = avatar_scene.write_scene(base / "scene")
    layout = init_root(base / "root")
    layout.subject_dir(SUBJECT).mkdir(parents=True)
    shutil.copytree(scene / "export", layout.export_dir(SUBJECT, "gaussianavatars"))
    shutil.copytree(scene / "flame", layout.flame_model_dir)
    train_and_write(layout.export_dir(SUBJECT, "gaussianavatars"), layout.flame_model_dir,
                    replace(avatar_scene.TINY_CONFIG, iterations=10), layout.training_dir(SUBJECT, "avatar"),
                    base / "ckpt")
    return layout


def scene_speech(rig: AvatarRig, n: int = 4) -> tuple[SpeechSequence, SubjectModel]:
    """The scene's sequence as the speech model reads it: its tracked canonical meshes and expressions."""
    verts = torch.stack([rig._canonical(t) for t in range(n)]).numpy()
    flame = rig.folder.flame
    expr = torch.cat([flame.expr[:n], flame.poses["jaw_pose"][:n]], 1).numpy()
    wave = np.random.default_rng(0).normal(scale=0.1, size=int(n / FPS * RATE)).astype(np.float32)
    seq = SpeechSequence(SEQUENCE, wave, np.arange(n), verts, expr, None)
    lips = avatar_scene.tiny_head().masks["lips"]
    subject = SubjectModel(verts[0], rig.head.faces.numpy(), lips, np.arange(5), True)
    return seq, subject


def tiny_model(seq: SpeechSequence, subject: SubjectModel, config: SpeechConfig):
    sizes = Sizes(len(subject.template), len(subject.lips), config.data.wrinkle_grid ** 2, seq.expr.shape[1])
    return build_model(sizes, config, 0)


def test_a_predicted_mesh_equal_to_the_tracked_one_renders_as_the_avatar_does(root):
    from training.avatar.evaluate import render_view

    rig = AvatarRig.of(root, SUBJECT)
    view = rig.views(SEQUENCE, 2, held_out=True)[0]
    assert view.camera_id == rig.held_out_camera == "cam1"
    with torch.no_grad():
        ours = rig.draw_view(rig._canonical(2), rig.folder.flame.expr[2], view)
    own = render_view(rig.model, rig.frames, view, "auto", rig.config.splat)
    assert torch.allclose(ours.clamp(0, 1), own, atol=2e-3)


def test_step_b_lowers_l_photo_and_leaves_the_speech_model_unchanged(root):
    rig = AvatarRig.of(root, SUBJECT)
    seq, subject = scene_speech(rig, n=2)  # every frame and training view each time: the loss is not sampled
    config = speech_config(alternating_iterations=20, photo_learning_rate=1e-2, photo_frames=10, photo_views=10)
    model = tiny_model(seq, subject, config)
    stats = Stats.of([seq], config.data.wrinkle_grid ** 2)
    refiner = AvatarRefiner(rig, 10, 10, 0)
    speech_before = {k: v.clone() for k, v in model.state_dict().items()}
    means, latents = rig.model.means.detach().clone(), rig.model.latents.detach().clone()
    opt = torch.optim.Adam(refiner.parameters(), lr=config.schedule.photo_learning_rate)
    cache = frozen_features(model, [seq])
    losses = [_iteration(i, model, [seq], subject, stats, FPS, config, refiner, (None, None, opt), cache)["photo"]
              for i in range(1, 10, 2)]
    assert losses[-1] < 0.95 * losses[0], losses
    assert all(torch.equal(v, speech_before[k]) for k, v in model.state_dict().items())
    assert torch.equal(rig.model.means, means) and not torch.equal(rig.model.latents, latents)


def test_training_alternates_and_checkpoints_the_refined_colours(root, tmp_path):
    rig = AvatarRig.of(root, SUBJECT)
    seq, subject = scene_speech(rig)
    config = speech_config(alternating_iterations=4, photo_frames=1, photo_views=1, checkpoint_every=2)
    refiner = AvatarRefiner(rig, 1, 1, 0)
    _, _, result = train([seq], subject, FPS, config, tmp_path / "ck.pt", refiner=refiner)
    assert result.photo and refiner.steps == 2 and "photo" in result.losses and "vertices" in result.losses
    state = torch.load(tmp_path / "ck.pt", weights_only=True)
    assert torch.equal(state["refiner"]["colour"]["latents"], rig.model.latents.detach())


def test_animate_and_eval_use_the_refined_colours_when_present(root):
    from training.speech import animate
    from training.speech.command import _avatar
    from training.speech.paths import refined_colour_file

    path = refined_colour_file(root, SUBJECT)
    path.unlink(missing_ok=True)
    seq, _ = scene_speech(AvatarRig.of(root, SUBJECT))
    own, look = _avatar(root, SUBJECT, len(seq.vertices[0]))
    assert not own.refined and "its own" in look
    view = animate.virtual_view(seq.vertices[0].mean(0), 1, orbit=False)
    expr = seq.expr[:1, :-3]
    before = animate.avatar_frames(own, seq.vertices[:1], expr, view)[0]
    assert before.std() > 0
    with torch.no_grad():
        own.model.latents.add_(0.5)
    save_colour(own, path)
    try:
        refined, look = _avatar(root, SUBJECT, len(seq.vertices[0]))
        assert refined.refined and "refined" in look
        assert torch.equal(refined.model.latents, own.model.latents)
        after = animate.avatar_frames(refined, seq.vertices[:1], expr, view)[0]
        assert np.abs(after.astype(int) - before).max() > 10
    finally:
        path.unlink()


def test_the_speech_step_is_keyed_by_the_trained_avatar(root, tmp_path):
    from gsdata.fingerprint import Fingerprinter
    from gsdata.step import Item
    from training.config import TrainConfig
    from training.speech.steps import Speech

    step, item, params = Speech(), Item(subject=SUBJECT), TrainConfig()

    def key():
        return [Fingerprinter().path(str(p)) for p in step.inputs(root, item, params)]

    avatar = root.training_dir(SUBJECT, "avatar")
    trained = key()
    stash = tmp_path / "avatar"
    shutil.move(avatar, stash)
    try:
        assert key() != trained
    finally:
        shutil.move(stash, avatar)
    assert key() == trained
    model = torch.load(avatar / "avatar.pt", weights_only=True)
    retrained = tmp_path / "avatar.pt"
    shutil.copy2(avatar / "avatar.pt", retrained)
    model["tensors"]["latents"] += 0.1
    torch.save(model, avatar / "avatar.pt")
    try:
        assert key() != trained
    finally:
        shutil.copy2(retrained, avatar / "avatar.pt")


def test_the_speech_eval_scores_the_rendered_animation_on_the_held_out_camera(root, tmp_path):
    from gsdata.dataset import init_root
    from synth.eval.speech import photometric
    from training.speech.artifact import TrainedSpeech

    rig = AvatarRig.of(root, SUBJECT)
    seq, subject = scene_speech(rig)
    config = speech_config()
    trained = TrainedSpeech(tiny_model(seq, subject, config), Stats.of([seq], 16), subject, FPS, config)
    q, n = SEQUENCE, 5
    schema.write(root.sequence_meta(SUBJECT, q), "sequence-meta", {
        "subject": SUBJECT, "sequence": q, "fps": FPS, "n_frames": n, "cameras": ["cam0", "cam1", "cam2", "cam3"]})
    root.audio_speech(SUBJECT, q).parent.mkdir(parents=True, exist_ok=True)
    write_wav(root.audio_speech(SUBJECT, q), np.zeros((1, int(n / FPS * RATE)), np.float32), RATE)
    scores = photometric(root, SUBJECT, trained, [q])
    assert scores["photo_reason"] is None and scores["photo_camera"] == "cam1"
    assert scores["photo_frames"] == n and scores["lpips_frames"] == n
    assert 5 < scores["psnr"] < 60 and 0 < scores["ssim"] <= 1 and 0 < scores["lpips"] < 1
    bare = init_root(tmp_path / "bare")
    missing = photometric(bare, SUBJECT, trained, [q])
    assert missing["psnr"] is None and missing["photo_frames"] == 0
    assert "no trained Gaussian avatar" in missing["photo_reason"]



def test_the_speech_step_builds_the_refiner_only_where_a_trained_avatar_is(root, tmp_path):
    from gsdata.dataset import init_root
    from training.speech.run import _refiner

    rig = AvatarRig.of(root, SUBJECT)
    _, subject = scene_speech(rig)
    warnings: list[str] = []
    refiner = _refiner(root, SUBJECT, speech_config(), subject, [SEQUENCE, "SX9"], warnings)
    assert isinstance(refiner, AvatarRefiner) and refiner.rig.identity == rig.identity
    assert refiner.covers(SEQUENCE) and not refiner.covers("SX9")
    assert len(warnings) == 1 and "SX9" in warnings[0] and "step (b) skips" in warnings[0]
    assert _refiner(init_root(tmp_path / "bare"), SUBJECT, speech_config(), subject, [SEQUENCE], []) is None
    small = SubjectModel(subject.template[:10], subject.faces, subject.lips, subject.upper_face, True)
    with pytest.raises(ValueError, match="the speech model's meshes have 10 vertices"):
        _refiner(root, SUBJECT, speech_config(), small, [SEQUENCE], [])
