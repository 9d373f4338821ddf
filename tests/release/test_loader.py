"""gsdata.data.MultiViewFrames on a tiny hand-made root, local and released-then-extracted: what a sample
holds, and one training step of a tiny model on it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from release_roots import TODAY, consent

from gsdata import schema
from gsdata.dataset import init_root
from gsdata.errors import GsdataError
from gsdata.geometry.camera import CalibratedCamera, opencv_pose
from gsdata.layout import Layout
from gsdata.media.image import write_alpha
from gsdata.records.cameras import write_cameras_json
from gsdata.rig import AudioChannel, Rig, RigCamera, write_rig

CAMS = ("c0", "c1")
W, H, N = 32, 24, 4


def tiny_root(path: Path) -> Layout:
    import cv2
    from scipy.io import wavfile

    layout = init_root(path)
    rig = Rig(name="tiny", fps=30.0, exposure_ms=3.0, cameras=tuple(RigCamera(c, W, H) for c in CAMS),
              sample_rate=16000, channels=(AudioChannel(0, "speech"),))
    write_rig(layout.rig_file("S1"), rig)
    K = np.array([[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]])
    write_cameras_json(layout.cameras_file("S1"), {c: CalibratedCamera(W, H, K, np.zeros(5), opencv_pose(np.eye(4)))
                                                   for c in CAMS})
    rng = np.random.default_rng(0)
    for q in ("A", "B"):
        frames = {c: {"valid": [True, True, c != "c1", True], "issues": []} for c in CAMS}
        schema.write(layout.sequence_meta("S1", q), "sequence-meta", {
            "subject": "S1", "sequence": q, "fps": 30.0, "n_frames": N, "cameras": list(CAMS), "frames": frames,
            "sync": {"offset_s": 0.1, "drift_ppm": 0.0, "within_tolerance": True}})
        for c in CAMS:
            for k in range(N):
                for ds in (1, 2):
                    img = layout.image("S1", q, c, k, ds)
                    img.parent.mkdir(parents=True, exist_ok=True)
                    cv2.imwrite(str(img), rng.integers(0, 255, (H // ds, W // ds, 3), dtype=np.uint8))
                matte = layout.matte("S1", q, c, k)
                matte.parent.mkdir(parents=True, exist_ok=True)
                write_alpha(matte, np.full((H, W), 0.5, np.float32))
        layout.audio_speech("S1", q).parent.mkdir(parents=True, exist_ok=True)
        wavfile.write(layout.audio_speech("S1", q), 16000, np.linspace(-1, 1, 16000, dtype=np.float32))
        schema.write(layout.alignment_file("S1", q), "alignment", {
            "subject": "S1", "sequence": q, "text": "hello", "method": "dtw",
            "mismatch": {"flagged": False, "score": None},
            "words": [{"label": "hello", "start_s": 0.1, "end_s": 0.15}], "phones": [],
            "speech_onset_s": 0.1, "speech_offset_s": 0.15})
        for k in range(N):
            path = layout.flame_param("S1", q, k)
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path, expr=np.full((1, 100), k, np.float32), jaw_pose=np.zeros((1, 3), np.float32))
    schema.write(layout.splits_file("S1"), "splits", {"subject": "S1", "seed": 0, "avatar": [], "train": ["A"],
                                                      "val": ["B"], "test": [], "excluded": []})
    return layout


def test_a_sample_holds_views_masks_cameras_flame_audio_and_words(tmp_path: Path) -> None:
    from gsdata.data import MultiViewFrames

    data = MultiViewFrames(tiny_root(tmp_path / "root").root, split="train", resolution=2)
    assert [i.frame for i in data.items] == [0, 1, 3]  # frame 2 is invalid in c1
    s = data[0]
    assert s["image"].shape == (2, 3, H // 2, W // 2) and 0 <= s["image"].min() and s["image"].max() <= 1
    assert s["has_mask"] and s["mask"].shape == (2, 1, H // 2, W // 2)
    assert torch.allclose(s["mask"], torch.full_like(s["mask"], 0.5), atol=1 / 255)
    assert s["K"][0, 0, 0] == 20.0 and s["K"][0, 0, 2] == pytest.approx(7.5)  # the /2 pyramid
    assert s["world_2_cam"].shape == (2, 4, 4)
    assert s["word"] == "hello"  # frame 0 sits at 0.1 s of the audio through the sync offset
    centre = s["audio"][len(s["audio"]) // 2].item()
    assert centre == pytest.approx(-1 + 2 * 1600 / 15999, abs=1e-3)
    assert data[2]["flame"]["expr"][0, 0] == 3 and data[2]["word"] == ""
    assert len(MultiViewFrames(data.layout.root, split="val", cameras=["c0"])) == N
    with pytest.raises(GsdataError, match="no camera.*c9"):
        MultiViewFrames(data.layout.root, cameras=["c9"])


def test_one_training_step_on_a_released_and_extracted_root(tmp_path: Path) -> None:
    from gsdata.data import MultiViewFrames
    from gsdata.release.config import ReleaseConfig
    from gsdata.release.extract import extract_release
    from gsdata.release.pack import build_release

    layout = tiny_root(tmp_path / "root")
    consent(layout, "S1")
    parts = ("meta", "images_ds2", "mattes", "audio", "alignment", "calibration", "tracking", "splits")
    build_release(layout, ReleaseConfig(parts=parts), "v1", today=TODAY)
    extract_release(layout.release_dir("v1"), tmp_path / "users", parts, 10**9)
    local, released = MultiViewFrames(layout.root), MultiViewFrames(tmp_path / "users")
    assert len(local) == len(released) == 3
    assert torch.equal(local[1]["image"], released[1]["image"]) and torch.equal(local[1]["audio"], released[1]["audio"])

    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3, padding=1), torch.nn.ReLU(), torch.nn.Conv2d(4, 1, 1))
    audio_head = torch.nn.Linear(8000, 100)
    params = [*model.parameters(), *audio_head.parameters()]
    before = [p.detach().clone() for p in params]
    opt = torch.optim.Adam(params, lr=1e-2)
    batch = next(iter(torch.utils.data.DataLoader(released, batch_size=2, shuffle=False)))
    views = batch["image"].flatten(0, 1)
    loss = torch.nn.functional.mse_loss(torch.sigmoid(model(views)), batch["mask"].flatten(0, 1)) + \
        torch.nn.functional.mse_loss(audio_head(batch["audio"]), batch["flame"]["expr"][:, 0])
    opt.zero_grad()
    loss.backward()
    opt.step()
    assert torch.isfinite(loss) and all(not torch.equal(a, b) for a, b in zip(before, params, strict=True))
