"""The torch port of dlib's face-recognition ResNet against dlib's own descriptors."""

from __future__ import annotations

import dlib
import numpy as np
import pytest
import torch
from skimage import data, transform

from tracking.landmarks.models import face_models
from training.perceptual.backbones import global_backbone
from training.perceptual.facerec import CHIP_SIZE, FaceRecNet, facerec_dat
from training.perceptual.weights import WeightFileError

# measured: <= 3e-7 per component on descriptors of norm ~1.5 (float32 on both sides)
TOL = 1e-5


@pytest.fixture(scope="module")
def net() -> FaceRecNet:
    return FaceRecNet()


@pytest.fixture(scope="module")
def chips() -> np.ndarray:
    """(3,150,150,3) uint8: the astronaut's aligned face chip, the chip of her mirrored photo, and a cat."""
    models = face_models()
    out = []
    for image in (data.astronaut(), np.ascontiguousarray(data.astronaut()[:, ::-1])):
        box = models.detector(image, 1)[0]
        out.append(dlib.get_face_chip(image, models.predictor(image, box), size=CHIP_SIZE, padding=0.25))
    cat = transform.resize(data.chelsea(), (CHIP_SIZE, CHIP_SIZE), anti_aliasing=True)
    out.append((cat * 255).round().astype(np.uint8))
    return np.stack(out)


def test_descriptors_match_dlib(net, chips):
    rec = dlib.face_recognition_model_v1(str(facerec_dat()))
    want = np.stack([np.array(rec.compute_face_descriptor(c)) for c in chips])
    x = torch.from_numpy(chips.transpose(0, 3, 1, 2).copy()).float() / 255
    with torch.no_grad():
        got = net(x).numpy()
    assert got.shape == (3, 128)
    np.testing.assert_allclose(got, want, atol=TOL, rtol=0)
    assert np.linalg.norm(want[0] - want[1]) < 0.6 < np.linalg.norm(want[0] - want[2])  # dlib's same-person rule


def test_feature_maps_for_the_global_loss(net, chips):
    feats, name = global_backbone("facerec")
    assert "dlib" in name
    x = (torch.from_numpy(chips[:1].transpose(0, 3, 1, 2).copy()).float() / 255).requires_grad_(True)
    maps = feats(x)
    assert [tuple(m.shape[1:]) for m in maps] == [(32, 35, 35), (64, 17, 17), (128, 8, 8), (256, 4, 4), (256, 2, 2)]
    sum(m.mean() for m in maps).backward()
    assert x.grad.abs().sum() > 0 and not any(p.requires_grad for p in feats.parameters())


def test_vgg_stands_in():
    feats, name = global_backbone("vgg")
    assert "VGG16" in name and len(feats(torch.rand(1, 3, 32, 32))) == 5
    with pytest.raises(ValueError, match="arcface"):
        global_backbone("arcface")


def test_bad_files_are_named(tmp_path):
    with pytest.raises(WeightFileError, match="absent.dat"):
        FaceRecNet(tmp_path / "absent.dat")
    cut = tmp_path / "cut.dat"
    cut.write_bytes(facerec_dat().read_bytes()[:200_000])
    with pytest.raises(WeightFileError, match="cut.dat"):
        FaceRecNet(cut)
    other = tmp_path / "other.dat"
    other.write_bytes(b"\x01\x01\x01\x05hello" + b"\x00" * 50)
    with pytest.raises(WeightFileError, match="other.dat.*loss_metric_2"):
        FaceRecNet(other)
