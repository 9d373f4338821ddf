"""Background-difference matting on a synthetic composite with noise and a soft shadow; the
learned backend's weight handling."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tracking.matting.background import BackgroundModel, MatteInputError, foreground_score, noise_sigma, srgb8_to_linear
from tracking.matting.config import MatteConfig
from tracking.matting.learned import RVM, LearnedMatting, MattingWeightsError
from tracking.matting.matte import DifferenceMatting
from tracking.matting.trimap import BACKGROUND, FOREGROUND, UNKNOWN, fill_holes, trimap

H, W = 120, 160


def linear_to_srgb8(linear: np.ndarray) -> np.ndarray:
    x = np.clip(linear, 0, 1)
    return np.round(255 * np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)).astype(np.uint8)


def scene(seed: int, shadow: bool, shift: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(plate, frame) sRGB8 and the true alpha: a soft-edged skin-coloured ellipse over a grey-blue
    gradient, sensor noise, and optionally a soft shadow on the background beside it."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    plate = np.stack([0.18 + 0.05 * xx / W, 0.2 + 0.03 * yy / H, np.full_like(xx, 0.3)], axis=-1)
    r = np.sqrt(((xx - 70 - shift) / 32) ** 2 + ((yy - 60) / 40) ** 2)
    alpha = np.clip((1.0 - r) * 32 / 1.5 + 0.5, 0, 1)
    fg = np.stack([0.55 + 0.1 * np.sin(xx / 5), 0.35 + 0.05 * np.cos(yy / 7), 0.25 + 0 * xx], axis=-1)
    background = plate.copy()
    if shadow:
        darkening = 1.0 - 0.35 * np.exp(-(((xx - 125) / 14) ** 2 + ((yy - 80) / 25) ** 2))
        background *= darkening[..., None]
    frame = alpha[..., None] * fg + (1 - alpha[..., None]) * background
    noisy = lambda im: linear_to_srgb8(im + rng.normal(scale=0.004, size=im.shape))  # noqa: E731
    return noisy(plate), noisy(frame), alpha


def test_matte_with_noise_and_soft_shadow() -> None:
    plates = [scene(s, shadow=False)[0] for s in range(3)]
    _, frame, alpha = scene(10, shadow=True)
    matting = DifferenceMatting(BackgroundModel.from_plates(plates, "test plates"), MatteConfig())
    out = matting.matte(frame).alpha
    assert np.abs(out - alpha).mean() < 0.01
    iou = ((out > 0.5) & (alpha > 0.5)).sum() / ((out > 0.5) | (alpha > 0.5)).sum()
    assert iou > 0.98
    assert out[60:100, 115:135].max() < 0.05  # the shadow is not foreground


def test_shadow_scores_low_but_dark_foreground_does_not() -> None:
    plate = np.full((4, 4, 3), 0.3, np.float32)
    frame = plate.copy()
    frame[0] *= 0.6  # shadow: darker, same colour
    frame[1] = [0.05, 0.1, 0.02]  # dark, different colour
    sigma = np.full(3, 0.004, np.float32)
    score = foreground_score(frame, plate, sigma, shadow_min=0.45, shadow_chroma_sigma=6.0)
    assert (score[0] == 0).all() and (score[1] > 20).all() and (score[2:] == 0).all()


def test_noise_estimate_ignores_the_subject() -> None:
    rng = np.random.default_rng(0)
    plate = np.full((100, 100, 3), 0.3, np.float32)
    frame = plate + rng.normal(scale=0.01, size=plate.shape).astype(np.float32)
    frame[:30] = 0.9
    assert np.allclose(noise_sigma(frame, plate, 0.001), 0.01, rtol=0.15)


def test_temporal_blend_reduces_boundary_flicker() -> None:
    plates = [scene(s, shadow=False)[0] for s in range(3)]
    frames = [scene(20 + k, shadow=False)[1] for k in range(4)]
    change = {}
    for blend in (0.0, 0.6):
        matting = DifferenceMatting(BackgroundModel.from_plates(plates, "plates"), MatteConfig(temporal_blend=blend))
        alphas = [matting.matte(f).alpha for f in frames]
        change[blend] = np.mean([np.abs(a - b).mean() for a, b in zip(alphas, alphas[1:])])
    assert change[0.6] < 0.8 * change[0.0]


def test_trimap_and_holes() -> None:
    mask = np.zeros((20, 20), bool)
    mask[5:15, 5:15] = True
    mask[9:11, 9:11] = False
    filled = fill_holes(mask)
    assert filled[9:11, 9:11].all() and not filled[0].any()
    tri = trimap(filled, 2)
    assert tri[10, 10] == FOREGROUND and tri[0, 0] == BACKGROUND and tri[5, 10] == UNKNOWN


def test_plate_errors_name_the_folder() -> None:
    with pytest.raises(MatteInputError, match="cam0 plates"):
        BackgroundModel.from_plates([], "cam0 plates")
    with pytest.raises(MatteInputError, match="cam0 plates"):
        BackgroundModel.from_plates([np.zeros((4, 4, 3), np.uint8), np.zeros((5, 4, 3), np.uint8)], "cam0 plates")
    assert srgb8_to_linear(np.array([[255]], np.uint8))[0, 0] == pytest.approx(1.0)


def test_learned_backend_needs_weights(tmp_path: Path) -> None:
    with pytest.raises(MattingWeightsError, match="matte.weights"):
        LearnedMatting(RVM, None)
    with pytest.raises(MattingWeightsError, match="no such file"):
        LearnedMatting(RVM, tmp_path / "rvm.torchscript")
    bad = tmp_path / "bad.torchscript"
    bad.write_bytes(b"not a model")
    with pytest.raises(MattingWeightsError, match="TorchScript"):
        LearnedMatting(RVM, bad)


class _RvmLike(torch.nn.Module):
    """RVM's calling convention: (src, r1..r4, downsample_ratio) -> (fgr, pha, r1..r4); alpha is
    the red channel, and r1 counts the frames seen."""

    def forward(self, src: torch.Tensor, r1: torch.Tensor | None, r2: torch.Tensor | None, r3: torch.Tensor | None,
                r4: torch.Tensor | None, downsample_ratio: float):
        count = torch.ones(1) if r1 is None else r1 + 1
        return src, src[:, :1], count, count, count, count


def test_learned_backend_runs_a_torchscript_model(tmp_path: Path) -> None:
    path = tmp_path / "rvm.torchscript"
    torch.jit.script(_RvmLike()).save(str(path))
    model = LearnedMatting(RVM, path)
    frame = np.zeros((8, 6, 3), np.uint8)
    frame[..., 0] = 51
    alpha = model.matte(frame, frame)
    assert alpha.shape == (8, 6) and np.allclose(alpha, 0.2)
    model.matte(frame, frame)
    assert float(model.state[0]) == 2.0
    model.reset()
    assert model.state == [None] * 4


def test_the_weights_field_and_the_readme_say_torchscript_runs_its_code() -> None:
    from gsdata.config import config_fields
    from tracking.matting.config import MatteConfig

    doc = next(f.doc for f in config_fields(MatteConfig) if f.name == "weights")
    assert "runs the code" in doc and "trust" in doc
    readme = (Path(__file__).parents[2] / "README.md").read_text()
    assert "`[matte] weights = " in readme and "torch.jit.load" in readme
