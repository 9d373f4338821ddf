"""End to end: the canonical flow as `make demo` runs it (synth-rig, ingest, run all, eval)."""

from __future__ import annotations

import json

import pytest
from conftest import DEMO_SUBJECT

from synth.eval import EVALUATORS


@pytest.mark.timeout(2700)  # the session's demo fixture may be set up here: the whole chain, ~10-15 min on 2 cores
def test_demo_runs_the_whole_chain_and_reports(demo_run):
    out = demo_run
    report = json.loads((out / "report.json").read_text())
    status = {c["name"]: c["status"] for c in report["commands"]}
    assert status == {"synth-rig": "ok", "ingest": "ok", "run": "ok", "eval": "ok"}
    # the fixture's one sentence is excluded from the splits (its take is the mismatched-take fault), so no
    # speech model trains (the step says so) and the speech evaluator has nothing to judge
    assert set(EVALUATORS) - {"speech"} <= set(report["eval"]), report["eval"]
    ingest = report["eval"]["ingest"]["metrics"]
    assert ingest["drops_found"] == ingest["drops_injected"]
    markdown = (out / "report.md").read_text()
    assert markdown.startswith("# gsdata demo report")
    track = report["eval"]["track"]["metrics"]
    # the demo rig (2 working cameras, 1 sentence) tracks to 1.06 mm with the defaults (2.01 mm with 3 colour
    # rounds and 20 steps per frame, measured on the merged tree): 2 mm catches a fit that has gone wrong
    assert track["synthetic_model"] is True and track["vertex_err_mm_mean"] < 2.0, track
    assert "reports/track/" in markdown
    assert "preview/cameras.png" in markdown and any(p.startswith("preview/mouth_") for p in report["pictures"])
    assert (out / "preview" / "cameras.png").exists()
    # no speech model (see above), so no animation: the report says why
    assert "train split is empty" in report["animation"]["reason"] and "## Speech animation" in markdown


def test_the_demo_trains_an_avatar_that_learns(demo_run):
    """The fixture trains a few iterations (conftest.DEMO_AVATAR_ITERATIONS): the chain reaches the avatar,
    writes GaussianAvatars' files and the training lowers the loss."""
    folder = demo_run / "data" / "training" / DEMO_SUBJECT / "avatar"
    for name in ("point_cloud.ply", "flame_param.npz", "report.json", "heldout.png"):
        assert (folder / name).is_file(), name
    report = json.loads((folder / "report.json").read_text())
    loss = report["curves"]["loss"]
    assert report["metrics"]["n_gaussians"] > 0 and len(loss) >= 6
    assert sum(loss[-3:]) < sum(loss[:3]), loss  # views differ: compare a few logged losses at each end
