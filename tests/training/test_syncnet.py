"""SyncNet (syncnet_python's layers and weight names) and the LSE-D / LSE-C protocol."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from training.speech import lipsync
from training.speech.syncnet import SyncNet, SyncNetWeightsError, load_syncnet, syncnet_weights

# python_speech_features 0.6 mfcc(x, 16000) of the signal in test_mfcc_is_python_speech_features', rows 0, 4, 13
REFERENCE_MFCC = np.array([
    [17.0838, 21.7038, 5.3229, -10.4091, -23.8097, -30.4404, -27.2526, -16.5602, -1.9841, 10.841, 18.4015, 17.9286,
     11.7084],
    [18.2472, 4.2802, -14.3325, -4.5963, 6.9049, -31.2359, -58.0507, -21.1541, 25.4372, 17.5652, -2.5206, 12.7394,
     28.8971],
    [18.3774, 14.5499, -25.0107, -10.2985, 8.8664, -25.8965, -56.2219, -20.2774, 25.7747, 15.6529, -5.6419, 12.0825,
     28.9481]])
# syncnet_v2.model's names and shapes, as syncnet_python's SyncNetModel.S declares them (spot checks)
THEIR_SHAPES = {"netcnnaud.0.weight": (64, 1, 3, 3), "netcnnaud.18.weight": (512, 256, 5, 4),
                "netcnnaud.19.running_var": (512,), "netfcaud.0.weight": (512, 512), "netfcaud.3.weight": (1024, 512),
                "netcnnlip.0.weight": (96, 3, 5, 7, 7), "netcnnlip.4.weight": (256, 96, 1, 5, 5),
                "netcnnlip.18.weight": (512, 256, 1, 6, 6), "netfclip.1.running_mean": (512,),
                "netfclip.3.bias": (1024,)}


def _random_state(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {k: (torch.rand(v.shape, generator=g) + 0.5 if v.is_floating_point() else v.clone())
            for k, v in SyncNet().state_dict().items()}


def test_towers_take_syncnet_pythons_input_sizes():
    net = SyncNet().eval()
    assert net.audio_embedding(torch.zeros(3, 1, 13, 20)).shape == (3, 1024)
    assert net.video_embedding(torch.zeros(2, 3, 5, 224, 224)).shape == (2, 1024)
    own = net.state_dict()
    assert {k: tuple(own[k].shape) for k in THEIR_SHAPES} == THEIR_SHAPES
    assert len([k for k in own if not k.endswith("num_batches_tracked")]) == 88  # 12 conv, 4 linear, 14 norms


def test_their_state_dict_loads_by_name(tmp_path):
    state = _random_state()
    del state["netcnnaud.1.num_batches_tracked"]  # files from before torch 0.4.1 have no batch counters
    path = tmp_path / "syncnet_v2.model"
    torch.save(state, path)
    net = load_syncnet(path)
    assert not net.training
    assert torch.equal(net.netcnnlip[18].weight, state["netcnnlip.18.weight"])
    assert torch.equal(net.netfcaud[1].running_var, state["netfcaud.1.running_var"])


@pytest.mark.parametrize("change, words", [
    (lambda s: s.pop("netfclip.3.weight"), "'netfclip.3.weight' is missing"),
    (lambda s: s.update({"netcnnaud.4.weight": torch.zeros(192, 64, 5, 5)}), "'netcnnaud.4.weight' has shape"),
    (lambda s: s.update({"module.fc.weight": torch.zeros(2)}), "'module.fc.weight' is not one of SyncNet's"),
])
def test_a_file_that_is_not_theirs_is_refused_naming_the_parameter(tmp_path, change, words):
    state = _random_state()
    change(state)
    path = tmp_path / "other.model"
    torch.save(state, path)
    with pytest.raises(SyncNetWeightsError, match=words) as err:
        load_syncnet(path)
    assert str(path) in str(err.value)


def test_weights_come_from_config_then_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("GSDATA_SYNCNET_WEIGHTS", raising=False)
    assert syncnet_weights(None) is None
    monkeypatch.setenv("GSDATA_SYNCNET_WEIGHTS", str(tmp_path / "env.model"))
    assert syncnet_weights(None) == tmp_path / "env.model"
    assert syncnet_weights("/x/conf.model").name == "conf.model"


def test_mfcc_is_python_speech_features():
    t = np.arange(2400) / 16000
    x = np.round(3000 * np.sin(2 * np.pi * 437 * t) + 1500 * np.sin(2 * np.pi * 1703 * t) * (t > 0.05))
    out = lipsync.mfcc(x)
    assert out.shape == (14, 13)
    np.testing.assert_allclose(out[[0, 4, 13]], REFERENCE_MFCC, atol=2e-4)


def test_the_offset_search_finds_the_shift_and_is_confident_only_in_sync():
    rng = np.random.default_rng(0)
    video = torch.from_numpy(rng.normal(size=(80, 32)).astype(np.float32))
    for k in (-4, 0, 3, 7):
        # audio window i carries video window i + k (the audio leads by k frames)
        idx = np.clip(np.arange(80) + k, 0, 79)
        audio = video[idx] + 0.3 * torch.from_numpy(rng.normal(size=(80, 32)).astype(np.float32))
        score = lipsync.sync_score(video, audio)
        assert score.offset_frames == k
        shuffled = lipsync.sync_score(video, audio[torch.from_numpy(rng.permutation(80))])
        assert score.lse_c > shuffled.lse_c + 1.0 and score.lse_d < shuffled.lse_d
        assert score.windows == 80


def test_resampling_to_25_fps_takes_the_nearest_frame():
    assert lipsync.resample_frames(6, 30.0).tolist() == [0, 1, 2, 4, 5]
    assert lipsync.resample_frames(4, 25.0).tolist() == [0, 1, 2, 3]


def test_the_crop_is_theirs_around_the_face_box():
    frames = np.zeros((13, 200, 300, 3), np.uint8)
    frames[:, 100:, :, 0] = 255  # lower half red: the crop starts s above the box centre
    boxes = np.tile([100.0, 60.0, 180.0, 140.0], (13, 1))  # centre (140, 100), s = 40
    crops = lipsync.face_crops(frames, boxes)
    assert crops.shape == (13, 224, 224, 3)
    # the crop spans rows 60 .. 60 + 40 * 2.8 = 172: red from (100 - 60) / 112 of its height
    red_rows = np.flatnonzero(crops[0, :, 112, 0] > 128)
    assert abs(red_rows[0] - 224 * 40 / 112) <= 2


def test_the_whole_chain_runs_on_a_rendered_clip(scenes):
    from training.speech.animate import shaded_frames, virtual_view

    verts0, faces = scenes["ellipsoid"]()
    n, fps, rate = 9, 30.0, 16_000
    jaw = 0.01 * np.sin(np.linspace(0, 6, n))
    lower = verts0[:, 1] < -0.03
    verts = np.repeat(verts0[None], n, 0)
    verts[:, lower, 1] -= jaw[:, None]
    view = virtual_view(verts0.mean(0), n, orbit=False)
    frames = np.stack(shaded_frames(verts, faces, view))
    front = np.flatnonzero(verts0[:, 2] > 0.03)
    boxes = lipsync.project_boxes(verts, front, view)
    assert np.all(boxes[:, 2] > boxes[:, 0]) and np.all(boxes[:, 3] > boxes[:, 1])
    audio = np.sin(np.arange(int(n / fps * rate)) * 0.05).astype(np.float32) * 0.3
    torch.manual_seed(0)
    score = lipsync.score_clip(SyncNet().eval(), frames, boxes, fps, audio, rate)
    # 0.3 s: 8 frames at 25 fps, 7 whole 640-sample audio frames (4800 samples), 7 - 5 windows
    assert score.windows == 2
    assert np.isfinite(score.lse_d) and score.lse_c >= 0 and -15 <= score.offset_frames <= 15


def test_a_clip_shorter_than_a_window_is_refused():
    with pytest.raises(ValueError, match="too short"):
        lipsync.embeddings(SyncNet().eval(), np.zeros((5, 224, 224, 3), np.uint8), np.zeros((19, 13)))
