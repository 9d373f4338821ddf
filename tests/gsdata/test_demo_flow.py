"""make demo's plumbing, fast: progress streamed and logged, a recording with the same settings reused."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import pytest

from gsdata import demo, schema
from gsdata.demo import recording_matches, run_command
from gsdata.layout import Layout

REPO = Path(__file__).resolve().parents[2]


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
        {"config": {"cameras": 3, "sentences": 1, "seed": 0, "faults": "all", "first_subject": 4}}))
    assert recording_matches(tmp_path, 3, 1, 0, "all")
    assert not recording_matches(tmp_path, 4, 1, 0, "all")
    assert not recording_matches(tmp_path, 3, 1, 1, "all")
    assert not recording_matches(tmp_path, 3, 1, 0, "all", subject=1)  # a recording of S1 is not the demo's S4
    (tmp_path / "synth-rig.json").write_text("{")
    assert not recording_matches(tmp_path, 3, 1, 0, "all")


def test_a_stopped_demo_takes_its_command_and_the_command_children_with_it(tmp_path: Path, monkeypatch):
    """A demo killed by a test timeout or Ctrl-C must not leave `gsdata run` and its pool workers running."""
    import signal

    fake = tmp_path / "gsdata"
    fake.write_text("#!/bin/sh\nsleep 300 &\necho $! > \"$1\"\nwait\n")
    fake.chmod(0o755)
    monkeypatch.setattr(demo, "_gsdata", lambda: str(fake))
    pid_file = tmp_path / "child.pid"

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGALRM, interrupt)
    signal.alarm(2)
    try:
        with pytest.raises(KeyboardInterrupt):
            demo.run_command("fake", [str(pid_file)], tmp_path, echo=False)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    child = int(pid_file.read_text())
    for _ in range(50):
        if not _alive(child):
            break
        time.sleep(0.1)
    else:
        raise AssertionError(f"the command's child {child} still runs")


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for its reaper counts as gone)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


def test_the_demo_films_subject_4_which_make_train_subject_4_trains(tmp_path: Path):
    synth = demo.flow_commands(tmp_path, 4, 3, 0, "all")[0][1]
    assert synth[synth.index("--first-subject") + 1] == "4"
    made = subprocess.run(["make", "-n", "train", "SUBJECT=4"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert made.returncode == 0 and "--subject S4" in made.stdout, made.stdout + made.stderr


def test_the_animated_sentence_is_held_out_when_one_is():
    splits = {"train": ["SA1", "SA2"], "val": ["SX9"], "test": ["SX3"], "excluded": []}
    assert demo.held_out_sentence(splits) == ("SX3", "test split")
    assert demo.held_out_sentence({**splits, "test": []}) == ("SX9", "val split")
    excluded = {"train": ["SA1"], "val": [], "test": [], "excluded": [{"sequence": "SX4", "reason": "mismatch"}]}
    assert demo.held_out_sentence(excluded) == ("SX4", "in no split: mismatch")
    assert demo.held_out_sentence({"train": ["SA1"], "val": [], "test": [], "excluded": []}) == (
        "SA1", "train split: every sentence trained the model, none is held out")
    assert demo.held_out_sentence({"train": [], "val": [], "test": [], "excluded": []}) is None


def _speech_report(layout: Layout, metrics: dict, warnings: list[str]) -> None:
    schema.write(layout.report("speech", "S4"), "stage-report", {
        "step": "speech", "item": {"subject": "S4", "sequence": None, "camera": None}, "code_version": "1",
        "status": "warning" if warnings else "ok", "started": "2026-01-01T00:00:00+00:00", "duration_s": 1.0,
        "metrics": metrics, "warnings": warnings, "pictures": []})


def test_the_demo_report_says_why_there_is_no_animation(tmp_path: Path):
    layout = Layout(tmp_path / "data")
    logs = tmp_path / "logs"
    assert "did not run or failed" in demo.animate_held_out(tmp_path, layout.root, "S4", logs)["reason"]
    _speech_report(layout, {"trained": False}, ["splits.json: the train split is empty"])
    why = demo.animate_held_out(tmp_path, layout.root, "S4", logs)
    assert why == {"reason": "splits.json: the train split is empty"}
    assert "No animation: splits.json: the train split is empty." in demo._animation_lines(why)


def test_the_demo_animates_the_held_out_sentence_and_links_its_video_and_strip(tmp_path: Path, monkeypatch):
    layout = Layout(tmp_path / "data")
    _speech_report(layout, {"lve_train_mm": 3.0}, [])
    layout.splits_file("S4").parent.mkdir(parents=True, exist_ok=True)
    schema.write(layout.splits_file("S4"), "splits", {"subject": "S4", "seed": 0, "avatar": [], "train": ["SA1"],
                                                      "val": [], "test": ["SX3"], "excluded": []})
    calls = []

    def animate(name, argv, logs, echo=True):
        calls.append(argv)
        return demo.CommandResult(name, ["gsdata", *argv], "ok"), ""

    monkeypatch.setattr(demo, "run_command", animate)
    animation = demo.animate_held_out(tmp_path, layout.root, "S4", tmp_path / "logs")
    argv = calls[0]
    assert argv[argv.index("--audio") + 1] == str(layout.audio_speech("S4", "SX3"))
    assert animation["video"] == "animation/S4_SX3.mp4" and animation["strip"] == "animation/S4_SX3_strip.png"
    lines = "\n".join(demo._animation_lines(animation))
    assert "![S4 SX3 frame strip](animation/S4_SX3_strip.png)" in lines and "(animation/S4_SX3.mp4)" in lines


def test_a_second_demo_with_no_step_run_keeps_the_last_eval_and_animation(tmp_path: Path, monkeypatch):
    out = tmp_path / "demo"
    (out / "recording").mkdir(parents=True)
    (out / "data").mkdir()
    (out / "ground_truth").mkdir()
    (out / "synth-rig.json").write_text(json.dumps({"config": {
        "cameras": 4, "sentences": 3, "seed": 0, "faults": "all", "first_subject": 4}}))
    ran: list[str] = []
    steps_run = {"n": 5}

    def command(name, argv, logs, echo=True):
        ran.append(name)
        tail = [f"gsdata run {argv[1] if name == 'run' else 'ingest'}: {steps_run['n']} ran, 3 fresh, 0 failed in 1 s"]
        stdout = json.dumps({"track": {"metrics": {"vertex_err_mm_mean": 0.7}}}) if name == "eval" else ""
        return demo.CommandResult(name, ["gsdata", *argv], "ok", tail=tail if name in ("ingest", "run") else []), stdout

    monkeypatch.setattr(demo, "run_command", command)
    monkeypatch.setattr(demo, "animate_held_out", lambda *a: {"reason": "no speech model"})
    first = demo.demo(out, 4, 3, 0, "all")
    assert ran == ["ingest", "run", "eval", "report"] and first["eval"]["track"]["metrics"]["vertex_err_mm_mean"] == 0.7
    # the head model is named in the root's config, so that status, report and make train see what run ran with
    assert (out / "data" / "gsdata.toml").read_text() == f'[track.model]\nflame_dir = "{out / "flame"}"\n'
    assert not any("flame_dir" in a for c in first["commands"] for a in c["argv"])
    ran.clear()
    steps_run["n"] = 0
    second = demo.demo(out, 4, 3, 0, "all")
    assert ran == ["ingest", "run", "report"], ran  # eval kept: nothing ran and the code is the same
    assert second["eval"] == first["eval"] and "kept the last eval" in second["commands"][3]["tail"][0]
    ran.clear()
    monkeypatch.setattr(demo, "code_fingerprint", lambda: "another checkout")
    demo.demo(out, 4, 3, 0, "all")
    assert ran == ["ingest", "run", "eval", "report"], ran
    ran.clear()
    steps_run["n"] = 1
    demo.demo(out, 4, 3, 0, "all")
    assert "eval" in ran  # a step ran: evaluated again


def test_the_code_fingerprint_follows_the_sources_and_not_their_caches(tmp_path: Path):
    for package in demo.CODE_PACKAGES:
        (tmp_path / package).mkdir()
    evaluator = tmp_path / "synth" / "eval.py"
    evaluator.write_text("A = 1\n")
    first = demo.code_fingerprint(tmp_path)
    (tmp_path / "synth" / "__pycache__").mkdir()
    (tmp_path / "synth" / "__pycache__" / "eval.cpython-311.pyc").write_bytes(b"cache")
    (tmp_path / "training" / "notes.txt").write_text("not code")
    assert demo.code_fingerprint(tmp_path) == first
    evaluator.write_text("A = 2\n")
    assert demo.code_fingerprint(tmp_path) != first
    assert demo.code_fingerprint() != first  # this checkout's own sources
