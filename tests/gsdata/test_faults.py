"""Kills, failures, bad metadata and concurrent runners."""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import make_toy_root, read_outputs, run_cli

from gsdata.cli import main

GSDATA = str(Path(sys.executable).with_name("gsdata"))


def reference_outputs(tmp_path: Path, **kw) -> dict[str, bytes]:
    ref = make_toy_root(tmp_path / "reference", **kw)
    assert main(["run", "toy-sum", "--root", str(ref.root), "-j", "1", "-q"]) == 0
    return read_outputs(ref)


def start(root: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([GSDATA, "run", "toy-sum", "--root", str(root), "-q", *args], env=os.environ.copy(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def wait_for(path: Path, proc: subprocess.Popen, timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.02)


def no_leftovers_in_tree(root: Path) -> None:
    stray = [p for p in root.rglob("*") if ".gsdata" not in p.parts and p.name.endswith(".tmp")]
    assert stray == []


@pytest.mark.parametrize("jobs, kill_group", [("1", False), ("2", True)])
def test_sigkill_mid_step_then_rerun_matches_uninterrupted(toy_root, tmp_path, jobs, kill_group):
    expected = reference_outputs(tmp_path)
    (toy_root.root / "gsdata.toml").write_text("[toy-frames]\nsleep_s = 30\n")
    proc = start(toy_root.root, "-j", jobs)
    wait_for(toy_root.root / "started.marker", proc)
    os.killpg(proc.pid, signal.SIGKILL) if kill_group else os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    (toy_root.root / "started.marker").unlink()
    (toy_root.root / "gsdata.toml").write_text("[toy-frames]\nsleep_s = 0\n")
    rc, out, err = run_cli("status", "toy-sum", "--root", str(toy_root.root), "--json")
    counts = json.loads(out)["counts"]
    assert sum(c["fresh"] for c in counts["toy-frames"].values()) < 8
    rc, out, err = run_cli("run", "toy-sum", "--root", str(toy_root.root), "-j", jobs)
    assert rc == 0, err
    assert read_outputs(toy_root) == expected
    no_leftovers_in_tree(toy_root.root)
    assert not any((toy_root.staging_dir).iterdir()) if toy_root.staging_dir.exists() else True


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="workers die with the run through prctl (Linux)")
def test_killing_the_runner_alone_takes_its_pool_workers_with_it(toy_root):
    """SIGKILL to `gsdata run` only (not its process group, as a timeout or an OOM kill does): the worker
    busy with an item must not go on computing for nobody."""
    (toy_root.root / "gsdata.toml").write_text("[toy-frames]\nsleep_s = 60\n")
    proc = start(toy_root.root, "-j", "2")
    marker = toy_root.root / "started.marker"
    wait_for(marker, proc)
    worker = int(marker.read_text())
    assert worker != proc.pid and _alive(worker)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 10
    while _alive(worker) and time.monotonic() < deadline:
        time.sleep(0.05)
    try:
        assert not _alive(worker), "the pool worker outlived the killed run"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)


def test_sigkill_at_random_moments_never_leaves_a_false_fresh(tmp_path, monkeypatch):
    monkeypatch.setenv("GSDATA_PLUGINS", "toy_steps")
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).parent.parent))
    shape = dict(subjects=("S1", "S2", "S3"), sequences=("A", "B", "C"), cameras=("c0", "c1", "c2", "c3"))
    expected = reference_outputs(tmp_path, **shape)
    rng = random.Random(7)
    for trial in range(5):
        layout = make_toy_root(tmp_path / f"trial{trial}", **shape)
        for _ in range(3):
            proc = start(layout.root, "-j", "1")
            time.sleep(rng.uniform(0.3, 1.5))
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        # Whatever the state now claims fresh must be intact and equal to the reference.
        rc, out, err = run_cli("run", "toy-sum", "--root", str(layout.root), "--dry-run", "--json")
        assert rc == 0, err
        rc, out, err = run_cli("run", "toy-sum", "--root", str(layout.root), "-j", "2")
        assert rc == 0, err
        assert read_outputs(layout) == expected, f"trial {trial}"
        no_leftovers_in_tree(layout.root)


def test_second_concurrent_runner_is_refused(toy_root, tmp_path):
    expected = reference_outputs(tmp_path)
    (toy_root.root / "gsdata.toml").write_text("[toy-frames]\nsleep_s = 2\n")
    first = start(toy_root.root, "-j", "1")
    wait_for(toy_root.root / "started.marker", first)
    rc, out, err = run_cli("run", "toy-sum", "--root", str(toy_root.root))
    assert rc == 3
    assert "in use by another gsdata runner" in err and f"pid {first.pid}" in err
    rc, out, err = run_cli("clean", "--root", str(toy_root.root))
    assert rc == 3
    assert first.wait(timeout=120) == 0
    assert read_outputs(toy_root) == expected


def test_failure_is_recorded_and_stops_without_keep_going(toy_root, capsys):
    assert main(["run", "toy-sum", "--root", str(toy_root.root), "-j", "1", "-q",
                 "--set", "toy-frames.fail_camera=cam1"]) == 1
    outs = read_outputs(toy_root)
    assert not any(p.startswith("derived/toy-sum") for p in outs)
    rc, out, err = run_cli("status", "toy-sum", "--root", str(toy_root.root), "--json", "--failed")
    doc = json.loads(out)
    assert doc["failed"][0]["step"] == "toy-frames"
    assert "injected failure on camera cam1" in doc["failed"][0]["error"]


def test_keep_going_runs_independent_items_and_skips_dependents(toy_root, capsys):
    assert main(["run", "toy-sum", "--root", str(toy_root.root), "-j", "2", "-q", "--keep-going",
                 "--set", "toy-frames.fail_camera=cam1"]) == 1
    outs = read_outputs(toy_root)
    done = sorted(p for p in outs if p.endswith("value.txt"))
    assert len(done) == 4 and all("/cam0/" in p for p in done)
    assert not any(p.startswith("derived/toy-sum") for p in outs)
    rc, out, err = run_cli("status", "toy-sum", "--root", str(toy_root.root), "--json")
    counts = json.loads(out)["counts"]
    assert counts["toy-frames"]["S1"] == {"fresh": 2, "stale": 0, "missing": 0, "failed": 2}
    # once the cause is gone, the next run completes only what is left
    capsys.readouterr()
    assert main(["run", "toy-sum", "--root", str(toy_root.root), "-j", "1", "--dry-run", "--json"]) == 0
    plan = json.loads(capsys.readouterr().out)
    assert len(plan["toy-frames"]) == 4
    assert all(p["reasons"][0].startswith("failed last time: ValueError: injected failure") for p in plan["toy-frames"])
    assert main(["run", "toy-sum", "--root", str(toy_root.root), "-j", "1", "-q"]) == 0
    assert read_outputs(toy_root)["derived/toy-sum/S1/sum.txt"] == b"24"


def test_a_crashed_pool_worker_fails_its_items_and_the_run_goes_on(toy_root, capsys):
    assert main(["run", "toy-sum", "--root", str(toy_root.root), "-j", "2", "-q", "--keep-going",
                 "--set", "toy-frames.crash_camera=cam1"]) == 1
    rc, out, err = run_cli("status", "toy-sum", "--root", str(toy_root.root), "--json", "--failed")
    failed = json.loads(out)["failed"]
    assert failed and all(f["step"] == "toy-frames" and "worker process died" in f["error"] for f in failed)
    # the chunks that ran beside a crash are rerun alone on a rebuilt pool: only the crashing ones fail
    assert sorted(f["item"] for f in failed) == [f"{s}/{q}/cam1" for s in ("S1", "S2") for q in ("SEQ1", "SEQ2")]
    done = sorted(p for p in read_outputs(toy_root) if p.endswith("value.txt"))
    assert len(done) == 4 and all("/cam0/" in p for p in done)
    assert main(["run", "toy-sum", "--root", str(toy_root.root), "-j", "2", "-q"]) == 0
    assert read_outputs(toy_root)["derived/toy-sum/S1/sum.txt"] == b"24"


def test_missing_input_fails_that_item_only(toy_root, capsys):
    toy_root.image("S2", "SEQ2", "cam0", 0).unlink()
    assert main(["run", "toy-sum", "--root", str(toy_root.root), "-j", "1", "-q", "--keep-going"]) == 1
    outs = read_outputs(toy_root)
    assert outs["derived/toy-sum/S1/sum.txt"] == b"24"
    assert "derived/toy-sum/S2/sum.txt" not in outs
    rc, out, err = run_cli("status", "toy-sum", "--root", str(toy_root.root), "--json", "--failed")
    failed = {(f["step"], f["item"]): f["error"] for f in json.loads(out)["failed"]}
    assert set(failed) == {("toy-frames", "S2/SEQ2/cam0"), ("toy-sum", "S2")}
    assert "missing input subjects/S2/sequences/SEQ2/images/cam0/00000.jpg" in failed["toy-frames", "S2/SEQ2/cam0"]
    assert "missing input derived/toy-frames/S2/SEQ2/cam0/value.txt" in failed["toy-sum", "S2"]


def test_corrupt_metadata_stops_the_run_naming_file_and_field(toy_root):
    rig = toy_root.rig_file("S1")
    doc = json.loads(rig.read_text())
    del doc["cameras"][0]["serial"]
    rig.write_text(json.dumps(doc))
    rc, out, err = run_cli("run", "toy-sum", "--root", str(toy_root.root))
    assert rc == 1
    assert f"{rig}: cameras.0.serial: 'serial' is a required property" in " ".join(err.split())
    assert not (toy_root.root / "derived").exists()


def test_not_a_root_is_a_clear_error(tmp_path):
    rc, out, err = run_cli("run", "toy-sum", "--root", str(tmp_path))
    assert rc == 1
    assert "is not a gsdata dataset root (no dataset.json)" in " ".join(err.split())


def test_moving_a_root_keeps_items_with_inputs_outside_it_fresh(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("GSDATA_PLUGINS", "toy_steps")
    layout = make_toy_root(tmp_path / "here" / "root")
    outside = tmp_path / "recording.txt"
    outside.write_text("raw")
    (layout.root / "gsdata.toml").write_text(f'[toy-frames]\noutside_input = "{outside}"\n')
    assert main(["run", "toy-sum", "--root", str(layout.root), "-j", "1", "-q"]) == 0
    moved = tmp_path / "elsewhere" / "deeper" / "root"
    moved.parent.mkdir(parents=True)
    os.rename(layout.root, moved)
    capsys.readouterr()
    assert main(["run", "toy-sum", "--root", str(moved), "-j", "1", "--dry-run", "--json"]) == 0
    plan = json.loads(capsys.readouterr().out)
    assert all(not items for items in plan.values()), plan
