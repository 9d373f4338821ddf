"""The speech rig (`gsdata synth-rig --tracked`): one frontal camera, sequence takes only, each take's performance
supplied as its tracking; after ingest, `gsdata run all` writes the tracking outputs from it (marked
synthetic-ground-truth) and trains the speech model without calibrating, matting, landmarking or fitting."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli

from gsdata import schema
from gsdata.layout import Layout
from gsdata.media.image import read_rgb
from synth.config import SynthRigConfig
from synth.takes import plan_session
from synth.truth import TruthLayout

pytestmark = pytest.mark.xdist_group("speech-rig")
"""One worker builds the rig once and runs these in order (the dry run before the run)."""

SUBJECT = "S4"
FITTING_STEPS = ("calibrate", "matte", "landmarks", "landmarks-3d", "track-subject", "track-canonical", "track",
                 "track-export", "avatar")
"""Steps that only serve fitting: none of them is planned for a subject whose tracking is supplied."""
TINY_SPEECH = ("--set", "speech.speech.schedule.encoder_iterations=1", "--set",
               "speech.speech.schedule.vertex_iterations=1", "--set", "speech.speech.audio.train_encoder=false")


def test_subjects_are_numbered_from_first_subject():
    assert plan_session(SynthRigConfig(subjects=2, first_subject=4), ["a", "b"]).subjects == ("S4", "S5")
    assert plan_session(SynthRigConfig(), ["a"]).subjects == ("S1",)


def test_the_speech_rig_plans_no_calibration_take():
    takes = plan_session(SynthRigConfig(tracked=True, sentences=2), ["a"]).takes
    assert [t.kind for t in takes] == ["sequence", "sequence"]


@pytest.fixture(scope="module")
def speech_rig(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny speech rig: 1 sentence, one 64 x 64 camera, short idles; ingested into OUT/data."""
    from synth.generate import synth_rig

    out = tmp_path_factory.mktemp("speech_rig")
    synth_rig(out, SynthRigConfig(tracked=True, sentences=1, tracked_width=64, tracked_height=64, idle_s=0.1,
                                  first_subject=4, supersample=1))
    rc, _, err = run_cli("ingest", str(out / "recording"), "--root", str(out / "data"))
    assert rc == 0, err
    return out


@pytest.fixture(scope="module")
def flame_env(speech_rig: Path):
    saved = os.environ.get("GSDATA_FLAME_DIR")
    os.environ["GSDATA_FLAME_DIR"] = str(speech_rig / "flame")
    yield
    if saved is None:
        os.environ.pop("GSDATA_FLAME_DIR")
    else:
        os.environ["GSDATA_FLAME_DIR"] = saved


def test_the_recording_holds_one_frontal_camera_and_each_take_its_performance(speech_rig: Path):
    rig = json.loads((speech_rig / "recording" / "rig.json").read_text())
    assert [(c["width"], c["height"]) for c in rig["cameras"]] == [(64, 64)]
    manifest = json.loads((speech_rig / "recording" / "manifest.json").read_text())
    assert {t["kind"] for t in manifest["takes"]} == {"sequence"}
    truth = TruthLayout(speech_rig / "ground_truth")
    for take in manifest["takes"]:
        assert take["tracking"] == {"path": f"takes/{take['take']}/tracking.npz", "source": "synthetic-ground-truth"}
        with np.load(speech_rig / "recording" / take["tracking"]["path"]) as supplied, \
                np.load(truth.flame(take["take"])) as performed:
            assert np.array_equal(supplied["jaw"], performed["jaw_pose"])
            assert np.array_equal(supplied["expression"], performed["expr"])


def test_run_all_plans_no_fitting_step_on_the_speech_rig(speech_rig: Path, flame_env):
    rc, out, err = run_cli("run", "all", "--root", str(speech_rig / "data"), "--dry-run", "--json")
    assert rc == 0, err
    plan = json.loads(out)
    assert not any(plan.get(step) for step in FITTING_STEPS), {s: plan.get(s) for s in FITTING_STEPS}
    assert [p["item"] for p in plan["track-supplied"]] == [f"{SUBJECT}/SA1"]
    assert [p["item"] for p in plan["speech"]] == [SUBJECT]


def test_run_all_writes_the_performance_as_tracking_and_trains_the_speech_model(speech_rig: Path, flame_env):
    root = speech_rig / "data"
    rc, _, err = run_cli("run", "all", "--root", str(root), *TINY_SPEECH)
    assert rc == 0, err
    layout, truth = Layout(root), TruthLayout(speech_rig / "ground_truth")
    for q in ("SA1",):
        manifest = schema.read(layout.tracking_manifest(SUBJECT, q), "tracking-manifest")
        assert manifest["source"] == "synthetic-ground-truth" and "qa" not in manifest
        performed = np.load(truth.vertices(f"{SUBJECT}_{q}"))
        with np.load(layout.tracking_mesh(SUBJECT, q)) as mesh:
            # posed on the root's head model (teeth added after the head's own vertices)
            assert np.allclose(mesh["vertices"][:, :performed.shape[1]], performed, atol=1e-6)
        assert len(list(layout.flame_param_dir(SUBJECT, q).glob("*.npz"))) == manifest["n_frames"] == len(performed)
    assert (layout.training_dir(SUBJECT, "speech") / "model.pt").is_file()
    video, strip = speech_rig / "SA1.mp4", speech_rig / "SA1_strip.png"
    rc, _, err = run_cli("animate", "--root", str(root), "--subject", SUBJECT, "--audio",
                         str(layout.audio_speech(SUBJECT, "SA1")), "-o", str(video), "--strip", str(strip))
    assert rc == 0 and video.stat().st_size > 0, err
    picture = read_rgb(strip)
    assert picture.shape[1] >= 6 * picture.shape[0] // 2 and picture.std() > 0
    rc, out, err = run_cli("run", "all", "--root", str(root), "--dry-run", "--json", *TINY_SPEECH)
    assert rc == 0 and not any(json.loads(out).values()), out
    rc, _, err = run_cli("release", "--root", str(root), "--version", "v1")
    assert rc != 0 and "synthetic-ground-truth" in err and "never released" in err, err
    # the track evaluator refuses to score the supplied tracking against itself (the truth it was copied from)
    rc, out, err = run_cli("eval", "--root", str(root), "--gt", str(speech_rig / "ground_truth"), "--stage", "track")
    assert rc != 0 and "came with the recording" in err and "track.vertex_err_mm_mean" not in out, (out, err)
    # one sentence holds none out: the speech eval scores the train split, and says so
    rc, out, err = run_cli("eval", "--root", str(root), "--gt", str(speech_rig / "ground_truth"), "--stage", "speech",
                           "--json")
    assert rc == 0, err
    speech = json.loads(out)["speech"]["metrics"]
    assert speech["eval_split"] == "train" and speech["lve_mm"] > 0 and speech["psnr"] is None, speech


def test_a_supplied_tracking_that_does_not_cover_the_sequence_is_named(speech_rig: Path, tmp_path: Path, flame_env):
    from tracking.fitting.formats import read_tracking_npz, write_tracking_npz
    from tracking.fitting.model import read_model
    from tracking.fitting.supplied import SuppliedTrackingError, read_supplied

    layout = Layout(speech_rig / "data")
    if not layout.flame_model_dir.is_dir():
        rc, _, err = run_cli("run", "flame-model", "--root", str(layout.root))
        assert rc == 0, err
    model = read_model(layout.flame_model_dir)
    supplied = speech_rig / "recording" / "takes" / f"{SUBJECT}_SA1" / "tracking.npz"
    seq = read_tracking_npz(supplied)
    assert read_supplied(supplied, seq.n_frames, model).n_frames == seq.n_frames
    with pytest.raises(SuppliedTrackingError, match=r"tracking\.npz: tracks frames .* the sequence has 999 frames"):
        read_supplied(supplied, 999, model)
    wide = tmp_path / "wide.npz"
    write_tracking_npz(wide, dataclasses.replace(seq, shape=np.zeros(model.assets.n_shape + 1)))
    with pytest.raises(SuppliedTrackingError, match=r"wide\.npz: .* shape coefficients; the root's head model has"):
        read_supplied(wide, seq.n_frames, model)
