"""The same toy pipeline through every executor gives the same outputs."""

from __future__ import annotations

import pytest

from conftest import read_outputs, run_cli


def _run(layout, *args: str) -> dict[str, bytes]:
    rc, out, err = run_cli("run", "toy-sum", "--root", str(layout.root), *args)
    assert rc == 0, err
    return read_outputs(layout)


@pytest.fixture
def inline_outputs(tmp_path, monkeypatch):
    from conftest import make_toy_root

    ref = make_toy_root(tmp_path / "inline")
    return _run(ref, "-j", "1")


def test_local_pool_matches_inline(toy_root, inline_outputs):
    assert _run(toy_root, "-j", "2") == inline_outputs


def _cores_by_item(layout) -> dict[str, int]:
    import json

    return {path.stem: json.loads(path.read_text())["metrics"]["cores"]
            for path in (layout.root / "reports" / "toy-frames").glob("*.json")}


def test_items_share_the_cores_of_the_machine(toy_root):
    import os

    available = len(os.sched_getaffinity(0))
    rc, _, err = run_cli("run", "toy-frames", "--root", str(toy_root.root), "-j", "2")
    assert rc == 0, err
    shares = _cores_by_item(toy_root)
    assert len(shares) == 8 and set(shares.values()) == {max(1, available // 2)}
    # A lone item (here: the only one left to run) gets every core.
    rc, _, err = run_cli("run", "toy-frames", "--root", str(toy_root.root), "-j", "2", "--force",
                         "--subject", "S1", "--sequence", "SEQ1", "--camera", "cam0")
    assert rc == 0, err
    assert sorted(_cores_by_item(toy_root).values()) == sorted([available] + [max(1, available // 2)] * 7)


def test_submitit_local_executor(toy_root, inline_outputs):
    assert _run(toy_root, "--executor", "submitit-local", "-j", "2") == inline_outputs
    logs = list((toy_root.state_dir / "logs").rglob("*_log.out"))
    assert logs, "submitit wrote no job logs under the root"


@pytest.mark.slurm
def test_slurm_executor_on_a_real_cluster(toy_root, inline_outputs, slurm_cluster, monkeypatch):
    for key, value in slurm_cluster.env.items():
        monkeypatch.setenv(key, value)
    assert _run(toy_root, "--executor", "slurm", "-j", "4") == inline_outputs
    logs = list((toy_root.state_dir / "logs").rglob("*_log.out"))
    assert logs, "Slurm jobs wrote no logs under the root"
    # a second run submits nothing
    rc, out, err = run_cli("run", "toy-sum", "--root", str(toy_root.root), "--executor", "slurm")
    assert rc == 0 and "0 ran, 10 fresh" in err
