"""The speech evaluator's LSE-D / LSE-C: null with the precise reason when SyncNet cannot run."""

from __future__ import annotations

import numpy as np
import torch

from gsdata.config import resolve
from synth.eval.config import EvalConfig, SpeechEvalConfig
from synth.eval.speech import _lip_sync
from training.speech.syncnet import SyncNet


def test_without_weights_the_scores_are_null_and_say_where_to_configure_them(monkeypatch):
    monkeypatch.delenv("GSDATA_SYNCNET_WEIGHTS", raising=False)
    out = _lip_sync(None, [], np.arange(3), EvalConfig())
    assert out["lse_d"] is None and out["lse_c"] is None and out["lse_offset_frames"] is None
    assert "GSDATA_SYNCNET_WEIGHTS" in out["lse_reason"] and "syncnet_weights" in out["lse_reason"]


def test_a_foreign_weight_file_is_named_in_the_reason(tmp_path, monkeypatch):
    monkeypatch.delenv("GSDATA_SYNCNET_WEIGHTS", raising=False)
    state = SyncNet().state_dict()
    del state["netcnnlip.0.weight"]
    path = tmp_path / "syncnet_v2.model"
    torch.save(state, path)
    out = _lip_sync(None, [], np.arange(3), EvalConfig(SpeechEvalConfig(str(path))))
    assert out["lse_d"] is None
    assert str(path) in out["lse_reason"] and "'netcnnlip.0.weight' is missing" in out["lse_reason"]
    monkeypatch.setenv("GSDATA_SYNCNET_WEIGHTS", str(tmp_path / "absent.model"))
    out = _lip_sync(None, [], np.arange(3), EvalConfig())
    assert "absent.model" in out["lse_reason"]


def test_the_weights_are_an_eval_setting_of_gsdata_toml():
    config = resolve(EvalConfig, [("gsdata.toml", {"eval": {"speech": {"syncnet_weights": "/w/syncnet_v2.model"}}})],
                     "eval", {})
    assert config.speech.syncnet_weights == "/w/syncnet_v2.model"
