"""make demo's plumbing, fast: progress streamed and logged, a recording with the same settings reused."""

from __future__ import annotations

import json
from pathlib import Path

from gsdata.demo import recording_matches, run_command


def test_a_command_streams_its_progress_and_keeps_it_in_the_log(toy_root, tmp_path: Path, capfd):
    result, stdout = run_command("run", ["run", "toy-sum", "--root", str(toy_root.root)], tmp_path)
    assert result.status == "ok", result.tail
    echoed = capfd.readouterr().err
    log = (tmp_path / "run.log").read_text()
    for text in (echoed, log):
        assert "item(s) to run" in text and "done in" in text and "gsdata run toy-sum:" in text, text


def test_the_recording_is_reused_only_with_the_same_settings(tmp_path: Path):
    (tmp_path / "recording").mkdir()
    (tmp_path / "synth-rig.json").write_text(json.dumps(
        {"config": {"cameras": 3, "sentences": 1, "seed": 0, "faults": "all"}}))
    assert recording_matches(tmp_path, 3, 1, 0, "all")
    assert not recording_matches(tmp_path, 4, 1, 0, "all")
    assert not recording_matches(tmp_path, 3, 1, 1, "all")
    (tmp_path / "synth-rig.json").write_text("{")
    assert not recording_matches(tmp_path, 3, 1, 0, "all")
