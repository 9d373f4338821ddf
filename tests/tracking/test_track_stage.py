"""The track steps on the demo's dataset (the canonical flow: synth-rig, ingest, run all), read back the way
NeRSemble's and GaussianAvatars' own loaders read them; and the steps' errors on bad input."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from gsdata import schema
from gsdata.layout import Layout
from tracking.fitting.model import ModelError, prepare_model

NERSEMBLE_KEYS = {"shape": (1, None), "expression": (None, None), "rotation": (None, 3), "translation": (None, 3),
                  "jaw": (None, 3), "neck": (None, 3), "eyes": (None, 6), "frames": (None,), "scale": (1, 1)}
GA_FRAME_KEYS = {"file_path", "fg_mask_path", "flame_param_path", "transform_matrix", "camera_angle_x",
                 "camera_angle_y", "cx", "cy", "fl_x", "fl_y", "w", "h", "timestep_index", "camera_index"}
GA_PARAM_SHAPES = {"translation": (1, 3), "rotation": (1, 3), "neck_pose": (1, 3), "jaw_pose": (1, 3),
                   "eyes_pose": (1, 6)}

pytestmark = pytest.mark.timeout(2700)
"""Run alone, this module's first test sets up the session's demo fixture (~700 s on 2 cores)."""


def _fits(shape: tuple[int, ...], expected: tuple[int | None, ...]) -> bool:
    return len(shape) == len(expected) and all(e is None or e == s for s, e in zip(shape, expected))


@pytest.fixture(scope="module")
def layout(demo_run: Path) -> Layout:
    return Layout(demo_run / "data")


def test_tracking_files_have_the_nersemble_and_gaussianavatars_keys(layout: Layout) -> None:
    s = layout.subjects()[0]
    assert layout.canonical_mesh(s, "obj").is_file() and layout.canonical_mesh(s, "ply").is_file()
    for q in layout.sequences(s):
        manifest = schema.read(layout.tracking_manifest(s, q), "tracking-manifest")
        assert manifest["flame_version"] == "synthetic"
        with np.load(layout.tracking_npz(s, q)) as npz:
            for key, shape in NERSEMBLE_KEYS.items():
                assert _fits(npz[key].shape, shape), (key, npz[key].shape)
            T = len(npz["frames"])
            assert npz["expression"].shape[0] == T == manifest["n_frames"]
            assert np.isfinite(npz["expression"]).all() and float(npz["scale"][0, 0]) == 1.0
        frames = sorted(layout.flame_param_dir(s, q).glob("*.npz"))
        assert len(frames) == T and len(manifest["files"]) == T + 1
        with np.load(frames[T // 2]) as param:
            for key, shape in GA_PARAM_SHAPES.items():
                assert param[key].shape == shape
            assert param["static_offset"].shape[0] == 1 and param["static_offset"].shape[2] == 3
        assert set(manifest["qa"]) >= {"flagged_frames", "lmk_reproj_px_mean", "silhouette_iou_mean"}
        with np.load(layout.tracking_mesh(s, q)) as mesh:  # the posed mesh viewers read
            assert mesh["vertices"].shape[0] == T and mesh["vertices"].shape[2] == 3
            assert mesh["faces"].max() < mesh["vertices"].shape[1] and (mesh["frames"] == npz_frames(layout, s,
                                                                                                     q)).all()
        report = schema.read(layout.report("track", s, q), "stage-report")
        assert report["metrics"]["silhouette_iou_mean"] > 0.9, report["metrics"]
        assert any("synthetic FLAME-format" in w for w in report["warnings"])
        assert layout.report("track", s, q, suffix=".png").exists()


def test_gaussianavatars_export_reads_as_gaussianavatars_does(layout: Layout) -> None:
    """A reader written from GaussianAvatars' documented dataset format (transforms + per-timestep files)."""
    s = layout.subjects()[0]
    folder = layout.export_dir(s, "gaussianavatars")
    splits = {}
    for split in ("train", "val", "test"):
        doc = json.loads((folder / f"transforms_{split}.json").read_text())
        splits[split] = doc["frames"]
        for frame in doc["frames"]:
            assert GA_FRAME_KEYS <= set(frame), set(frame) ^ GA_FRAME_KEYS
            image = cv2.imread(str(folder / frame["file_path"]), cv2.IMREAD_UNCHANGED)
            mask = cv2.imread(str(folder / frame["fg_mask_path"]), cv2.IMREAD_UNCHANGED)
            assert image.shape[:2] == (frame["h"], frame["w"]) == mask.shape[:2]
            assert np.isclose(frame["fl_x"], frame["w"] / (2 * np.tan(frame["camera_angle_x"] / 2)))
            # The camera GaussianAvatars builds from camera_angle_x alone: fx = fy, principal point centred.
            assert frame["fl_y"] == frame["fl_x"] and (frame["cx"], frame["cy"]) == (frame["w"] / 2, frame["h"] / 2)
            c2w = np.array(frame["transform_matrix"])
            assert c2w.shape == (4, 4) and np.allclose(c2w[:3, :3] @ c2w[:3, :3].T, np.eye(3), atol=1e-6)
            with np.load(folder / frame["flame_param_path"]) as param:
                assert param["expr"].shape[0] == 1 and param["shape"].ndim == 1
    train_cams = {f["camera_index"] for f in splits["train"]}
    val_cams = {f["camera_index"] for f in splits["val"]}
    assert splits["train"] and splits["val"] and len(val_cams) == 1 and not val_cams & train_cams
    timesteps = sorted({f["timestep_index"] for split in splits.values() for f in split})
    assert timesteps == list(range(len(timesteps)))
    assert (folder / "canonical_flame_param.npz").exists()


def test_flame_model_reads_a_synthetic_flame_format_folder_as_it_reads_flame(head, tmp_path: Path,
                                                                             monkeypatch) -> None:
    from conftest import run_cli

    from gsdata.dataset import init_root
    from tracking.flame import save_flame_dir

    monkeypatch.delenv("GSDATA_PLUGINS", raising=False)
    save_flame_dir(head.assets, tmp_path / "flame")
    root = init_root(tmp_path / "root").root
    (root / "gsdata.toml").write_text(f'[track.model]\nflame_dir = "{tmp_path / "flame"}"\nteeth = false\n')
    rc, out, err = run_cli("run", "flame-model", "--root", str(root))
    assert rc == 0, err
    info = json.loads((root / "models" / "flame" / "model.json").read_text())
    assert info["synthetic"] is True and info["version"] == "synthetic" and str(tmp_path / "flame") in info["source"]
    assert info["n_vertices"] == head.assets.n_vertices


def test_configured_flame_folder_without_embedding_is_refused(head, tmp_path: Path) -> None:
    from tracking.flame import save_flame_dir

    save_flame_dir(head.assets.replace(landmarks=None), tmp_path / "flame")
    with pytest.raises(ModelError, match="landmark_embedding.npy"):
        prepare_model(tmp_path / "flame", teeth=False)


def test_track_subject_names_the_missing_landmarks(layout: Layout, tmp_path: Path) -> None:
    from tracking.fitting.config import TrackConfig
    from tracking.fitting.observations import ObservationError
    from tracking.fitting.run import sequence_observations

    s = layout.subjects()[0]
    q = layout.sequences(s)[0]
    copy = Layout(tmp_path / "root")
    for path in (layout.sequence_meta(s, q), layout.cameras_file(s), layout.rig_file(s)):
        target = copy.absolute(layout.relative(path))
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(path.read_bytes())
    with pytest.raises(ObservationError, match="landmarks_3d.npz: missing"):
        sequence_observations(copy, s, q, TrackConfig())


def test_jaw_contour_weight_scales_only_the_contour_points(layout: Layout) -> None:
    from tracking.fitting.config import TrackConfig
    from tracking.fitting.observations import JAW_CONTOUR
    from tracking.fitting.run import sequence_observations

    s = layout.subjects()[0]
    q = layout.sequences(s)[0]
    full = sequence_observations(layout, s, q, TrackConfig(w_landmark_contour=1.0))
    half = sequence_observations(layout, s, q, TrackConfig(w_landmark_contour=0.5))
    assert full.lmk2d_weight[:, :, :JAW_CONTOUR].sum() > 0
    assert np.allclose(half.lmk2d_weight[:, :, :JAW_CONTOUR], 0.5 * full.lmk2d_weight[:, :, :JAW_CONTOUR])
    assert np.array_equal(half.lmk2d_weight[:, :, JAW_CONTOUR:], full.lmk2d_weight[:, :, JAW_CONTOUR:])


def npz_frames(layout: Layout, s: str, q: str) -> np.ndarray:
    with np.load(layout.tracking_npz(s, q)) as npz:
        return npz["frames"]
