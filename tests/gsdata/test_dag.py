"""Caching behaviour of `gsdata run` over the toy plug-in pipeline."""

from __future__ import annotations

import json
import os

from conftest import read_outputs, run_cli

from gsdata.cli import main


def run(layout, *args):
    return main(["run", "toy-sum", "--root", str(layout.root), "-j", "1", "-q", *args])


def dry(layout, capsys, *args) -> dict:
    capsys.readouterr()
    assert main(["run", "toy-sum", "--root", str(layout.root), "--dry-run", "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_first_run_builds_everything_and_second_skips(toy_root, capsys):
    assert run(toy_root) == 0
    outs = read_outputs(toy_root)
    assert outs["derived/toy-sum/S1/sum.txt"] == b"24"  # 4 items x 3 x gain 2
    assert outs["derived/toy-frames/S2/SEQ2/cam1/parts/b.txt"] == b"6b"
    mtimes = {p: os.stat(toy_root.root / p).st_mtime_ns for p in outs}
    plan = dry(toy_root, capsys)
    assert plan == {"toy-frames": [], "toy-sum": []}
    assert run(toy_root) == 0
    assert {p: os.stat(toy_root.root / p).st_mtime_ns for p in outs} == mtimes


def test_changed_input_reruns_exactly_its_downstream(toy_root, capsys):
    assert run(toy_root) == 0
    toy_root.image("S1", "SEQ2", "cam1", 0).write_text("10")
    plan = dry(toy_root, capsys)
    assert [(p["item"], p["reasons"]) for p in plan["toy-frames"]] == [
        ("S1/SEQ2/cam1", ["input changed subjects/S1/sequences/SEQ2/images/cam1/00000.jpg"])]
    assert [p["item"] for p in plan["toy-sum"]] == ["S1"]
    assert "upstream toy-frames S1/SEQ2/cam1 will rewrite" in plan["toy-sum"][0]["reasons"][0]
    before = read_outputs(toy_root)
    assert run(toy_root) == 0
    after = read_outputs(toy_root)
    changed = {p for p in after if after[p] != before[p]}
    assert changed == {"derived/toy-frames/S1/SEQ2/cam1/value.txt", "derived/toy-frames/S1/SEQ2/cam1/parts/a.txt",
                       "derived/toy-frames/S1/SEQ2/cam1/parts/b.txt", "derived/toy-sum/S1/sum.txt"}
    assert after["derived/toy-sum/S1/sum.txt"] == b"38"


def test_changed_param_reruns_that_step_and_says_which(toy_root, capsys):
    assert run(toy_root) == 0
    plan = dry(toy_root, capsys, "--set", "toy-sum.offset=5")
    assert plan["toy-frames"] == []
    assert {p["item"]: p["reasons"] for p in plan["toy-sum"]} == {
        "S1": ["param offset: 0 -> 5"], "S2": ["param offset: 0 -> 5"]}
    plan = dry(toy_root, capsys, "--set", "toy-frames.gain=3")
    assert len(plan["toy-frames"]) == 8 and plan["toy-frames"][0]["reasons"] == ["param gain: 2 -> 3"]
    assert len(plan["toy-sum"]) == 2
    # a runtime-only field does not invalidate anything
    assert dry(toy_root, capsys, "--set", "toy-frames.sleep_s=0.001") == {"toy-frames": [], "toy-sum": []}


def test_a_step_narrowing_its_key_params_ignores_the_other_fields(toy_root, capsys, monkeypatch):
    import toy_steps

    monkeypatch.setattr(toy_steps.ToySum, "key_params",
                        lambda self, params: {k: v for k, v in params.items() if k != "offset"}, raising=False)
    assert run(toy_root) == 0
    assert dry(toy_root, capsys, "--set", "toy-sum.offset=5")["toy-sum"] == []
    # the state keeps every field; the reasons compare only those of the key (none reported as unset)
    monkeypatch.setattr(toy_steps.ToySum, "version", "2")
    assert dry(toy_root, capsys)["toy-sum"][0]["reasons"] == ["code version 1 -> 2"]
    monkeypatch.setattr(toy_steps.ToySum, "version", "1")
    monkeypatch.setattr(toy_steps.ToySum, "key_params", lambda self, params: params)
    assert len(dry(toy_root, capsys, "--set", "toy-sum.offset=5")["toy-sum"]) == 2


def test_params_from_the_root_config_file_are_used_and_saved(toy_root, capsys):
    (toy_root.root / "gsdata.toml").write_text("[toy-sum]\noffset = 100\n")
    assert run(toy_root) == 0
    assert read_outputs(toy_root)["derived/toy-sum/S2/sum.txt"] == b"124"
    (run_dir,) = (toy_root.state_dir / "runs").iterdir()
    assert "offset = 100" in (run_dir / "config.toml").read_text()
    assert json.loads((run_dir / "run.json").read_text())["target"] == "toy-sum"


def test_code_version_change_is_a_reason(toy_root, capsys, monkeypatch):
    assert run(toy_root) == 0
    import toy_steps

    monkeypatch.setattr(toy_steps.ToySum, "version", "2")
    plan = dry(toy_root, capsys)
    assert plan["toy-sum"][0]["reasons"] == ["code version 1 -> 2"]


def test_modified_output_reruns_but_touched_output_does_not(toy_root, capsys):
    assert run(toy_root) == 0
    out = toy_root.derived("toy-sum", "sum.txt", "S1")
    os.utime(out, ns=(1, 1))
    assert dry(toy_root, capsys)["toy-sum"] == []
    out.write_text("999")
    assert dry(toy_root, capsys)["toy-sum"][0]["reasons"] == ["output modified derived/toy-sum/S1/sum.txt"]
    (toy_root.derived("toy-frames", "parts", "S2", "SEQ1", "cam0") / "a.txt").unlink()
    reasons = {p["item"]: p["reasons"] for p in dry(toy_root, capsys)["toy-frames"]}
    assert reasons == {"S2/SEQ1/cam0": ["output modified derived/toy-frames/S2/SEQ1/cam0/parts"]}
    assert run(toy_root) == 0
    assert out.read_text() == "24"


def test_filters_select_items(toy_root, capsys):
    assert main(["run", "toy-frames", "--root", str(toy_root.root), "-j", "1", "-q", "--subject", "S2",
                 "--camera", "cam1"]) == 0
    outs = read_outputs(toy_root)
    assert sorted(p.rsplit("/", 1)[0] for p in outs if p.endswith("value.txt")) == [
        "derived/toy-frames/S2/SEQ1/cam1", "derived/toy-frames/S2/SEQ2/cam1"]


def test_status_counts_per_step_and_subject(toy_root):
    rc, out, _ = run_cli("status", "toy-sum", "--root", str(toy_root.root), "--json")
    assert rc == 0
    assert json.loads(out)["counts"]["toy-frames"]["S1"] == {"fresh": 0, "stale": 0, "missing": 4, "failed": 0}
    assert run_cli("run", "toy-sum", "--root", str(toy_root.root), "-j", "2")[0] == 0
    toy_root.image("S2", "SEQ1", "cam0", 0).write_text("4")
    rc, out, _ = run_cli("status", "toy-sum", "--root", str(toy_root.root), "--json")
    counts = json.loads(out)["counts"]
    assert counts["toy-frames"]["S2"] == {"fresh": 3, "stale": 1, "missing": 0, "failed": 0}
    assert counts["toy-sum"]["S2"] == {"fresh": 0, "stale": 1, "missing": 0, "failed": 0}
    assert counts["toy-sum"]["S1"] == {"fresh": 1, "stale": 0, "missing": 0, "failed": 0}


def test_clean_removes_outputs_and_records(toy_root, capsys):
    assert run(toy_root) == 0
    assert main(["clean", "toy-sum", "--root", str(toy_root.root), "-q"]) == 0
    assert not toy_root.derived("toy-sum", "sum.txt", "S1").exists()
    assert {p["item"]: p["reasons"] for p in dry(toy_root, capsys)["toy-sum"]} == {
        "S1": ["never run"], "S2": ["never run"]}
