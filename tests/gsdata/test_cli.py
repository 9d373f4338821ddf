from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import run_cli

from gsdata.config import config_fields
from gsdata.executors import ExecutorConfig
from gsdata.registry import STAGES, built_stages

COMMANDS = [e.name for e in STAGES] + ["run", "status", "validate", "clean", "eval"]


def test_top_level_help_lists_every_command():
    rc, out, err = run_cli("--help")
    assert rc == 0
    for name in COMMANDS:
        assert name in out


@pytest.mark.parametrize("name", COMMANDS)
def test_every_command_has_help(name):
    rc, out, err = run_cli(name, "--help")
    assert rc == 0, err
    assert f"gsdata {name}" in out


def test_every_config_field_is_documented():
    configs = [ExecutorConfig] + [s.config for s in built_stages()]
    for cls in configs:
        for f in config_fields(cls):
            assert f.doc, f"{cls.__name__}.{f.name} has no docstring"


def test_run_all_on_an_empty_root_runs_what_needs_no_recording(tmp_path, monkeypatch):
    """On a root without subjects only the subject-free step (the head model tracking fits) has work; with no
    FLAME folder configured it fails saying where to configure one."""
    monkeypatch.delenv("GSDATA_PLUGINS", raising=False)
    monkeypatch.delenv("GSDATA_FLAME_DIR", raising=False)
    from gsdata.dataset import init_root

    init_root(tmp_path / "root")
    rc, out, err = run_cli("run", "all", "--root", str(tmp_path / "root"))
    assert rc == 1, err
    assert "flame-model: 1 item(s) to run" in err
    assert "no FLAME folder configured" in err and "GSDATA_FLAME_DIR" in err
    assert not (tmp_path / "root" / "models" / "flame" / "model.json").exists()


def test_eval_prints_json_of_the_stages_it_could_evaluate(tmp_path, monkeypatch):
    from gsdata.dataset import init_root

    init_root(tmp_path / "root")
    (tmp_path / "gt").mkdir()
    rc, out, err = run_cli("eval", "--root", str(tmp_path / "root"), "--gt", str(tmp_path / "gt"),
                           "--stage", "all", "--json")
    assert rc == 0, err
    doc = json.loads(out)
    assert "ingest" not in doc and all(set(body) == {"metrics"} for body in doc.values())
    assert "could not evaluate ingest" in err and "faults.json" in err
    rc, out, err = run_cli("eval", "--root", str(tmp_path / "root"), "--gt", str(tmp_path / "missing"))
    assert rc == 1 and "no such ground-truth folder" in err


def test_bad_set_and_bad_jobs_are_config_errors(toy_root):
    rc, out, err = run_cli("run", "--root", str(toy_root.root), "--set", "toy-sum=3")
    assert rc == 2 and "expected STEP.KEY=VALUE" in err
    rc, out, err = run_cli("run", "--root", str(toy_root.root), "--set", "toy-sum.nope=3")
    assert rc == 2 and "unknown key 'nope'" in err
    rc, out, err = run_cli("run", "--root", str(toy_root.root), "--set", "toy-sum.offset=x")
    assert rc == 2 and "expected an integer" in err
    rc, out, err = run_cli("run", "--root", str(toy_root.root), "-j", "0")
    assert rc == 2 and "--jobs must be at least 1" in err


def test_the_set_example_of_run_help_names_a_real_field(tmp_path, monkeypatch):
    """`gsdata run --help` shows a --set example; it must plan (a field that does not exist is refused, as
    the example once was)."""
    from gsdata.cli import SET_EXAMPLE
    from gsdata.dataset import init_root

    monkeypatch.delenv("GSDATA_PLUGINS", raising=False)
    root = init_root(tmp_path / "root").root
    rc, out, err = run_cli("run", "--help")
    assert rc == 0 and SET_EXAMPLE in " ".join(out.split()), out
    step = SET_EXAMPLE.split(".")[0]
    rc, out, err = run_cli("run", step, "--root", str(root), "--dry-run", "--set", SET_EXAMPLE)
    assert rc == 0, err
    rc, out, err = run_cli("run", step, "--root", str(root), "--dry-run", "--set", f"{step}.steps=200")
    assert rc == 2 and "steps" in err, err


def test_set_with_a_stage_name_reaches_every_step_of_the_stage(tmp_path, capsys):
    from gsdata.cli import main
    from gsdata.dataset import init_root

    root = init_root(tmp_path / "root").root
    missing = tmp_path / "no-flame-here"
    assert main(["run", "flame-model", "--root", str(root), "--dry-run", "--json",
                 "--set", f"track.model.flame_dir={missing}"]) == 0
    plan = json.loads(capsys.readouterr().out)
    (item,) = plan["flame-model"]
    assert any("missing input" in r and "no-flame-here" in r for r in item["reasons"])


def test_set_with_a_stage_name_refuses_a_key_no_step_of_it_has(tmp_path, capsys):
    from gsdata.cli import main
    from gsdata.dataset import init_root

    root = init_root(tmp_path / "root").root
    assert main(["run", "flame-model", "--root", str(root), "--dry-run", "--set", "ingest.bogus=1"]) != 0
    assert "no step of stage 'ingest' has bogus" in capsys.readouterr().err
    assert main(["run", "flame-model", "--root", str(root), "--dry-run", "--set", "ingest.jpeg_quality=80"]) == 0


def test_help_and_planning_do_not_import_heavy_libraries() -> None:
    """`gsdata --help` builds every stage's parser and `gsdata run` plans every step: both import only
    config and steps modules, so neither may pull in torch, open3d or numba (seconds of start-up each;
    OpenCV, a fifth of a second, checks the calibration board's dictionary when its config is built)."""
    probe = ("import sys\n"
             "from gsdata.cli import build_parser\n"
             "from gsdata.registry import step_graph\n"
             "build_parser()\n"
             "step_graph()\n"
             "print(' '.join(m for m in ('torch', 'open3d', 'numba', 'transformers') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
