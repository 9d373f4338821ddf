"""The synthetic rig numbers subjects as the paper does; the speech rig's tracking is its performance."""

from __future__ import annotations

import numpy as np

from synth.config import SynthRigConfig
from synth.speech_rig import performance_sequence
from synth.takes import plan_session
from synth.truth import TruthLayout


def test_subjects_are_numbered_from_first_subject():
    assert plan_session(SynthRigConfig(subjects=2, first_subject=4), ["a", "b"]).subjects == ("S4", "S5")
    assert plan_session(SynthRigConfig(), ["a"]).subjects == ("S1",)


def test_performance_becomes_a_tracked_sequence(tmp_path):
    truth = TruthLayout(tmp_path)
    truth.take_dir("S4_SA1").mkdir(parents=True)
    rng = np.random.default_rng(0)
    arrays = {k: rng.normal(size=(12, w)).astype(np.float32) for k, w in
              (("expr", 10), ("rotation", 3), ("neck_pose", 3), ("jaw_pose", 3), ("eyes_pose", 6), ("translation", 3))}
    np.savez(truth.flame("S4_SA1"), shape=np.ones(20, np.float32), **arrays)
    seq = performance_sequence(truth, "S4_SA1", 10)
    assert seq.n_frames == 10 and seq.flame_version == "synthetic"
    assert np.array_equal(seq.jaw_pose, arrays["jaw_pose"][:10]) and list(seq.frames) == list(range(10))
