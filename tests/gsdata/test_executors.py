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


def _item_metrics(layout, step: str) -> dict[str, dict]:
    import json

    return {path.stem: json.loads(path.read_text())["metrics"]
            for path in layout.report(step, "x").parent.glob("*.json")}


def _cores_by_item(layout) -> dict[str, int]:
    return {label: m["cores"] for label, m in _item_metrics(layout, "toy-frames").items()}


def test_items_share_the_cores_of_the_machine(toy_root, all_cores):
    import os

    available = len(os.sched_getaffinity(0))
    rc, _, err = run_cli("run", "toy-frames", "--root", str(toy_root.root), "-j", "2")
    assert rc == 0, err
    items = _item_metrics(toy_root, "toy-frames")
    assert len(items) == 8
    # two workers: an item started beside another gets half the cores, one started alone (the last, or one
    # whose partner had already finished) all of them; never more than the machine has at once
    assert {m["cores"] for m in items.values()} <= {max(1, available // 2), available}, items
    _assert_never_oversubscribed(list(items.values()), available, jobs=2)
    # A lone item (here: the only one left to run) gets every core.
    rc, _, err = run_cli("run", "toy-frames", "--root", str(toy_root.root), "-j", "2", "--force",
                         "--subject", "S1", "--sequence", "SEQ1", "--camera", "cam0")
    assert rc == 0, err
    after = _cores_by_item(toy_root)
    assert after.pop("S1__SEQ1__cam0") == available
    assert after == {label: m["cores"] for label, m in items.items() if label != "S1__SEQ1__cam0"}


def test_items_of_different_steps_running_together_share_the_cores(toy_root, monkeypatch, all_cores):
    """toy-census and toy-frames do not depend on each other, so their items run side by side: at no moment
    may the items running ask for more cores than the machine has (or than --jobs, where that is more)."""
    import os

    available = len(os.sched_getaffinity(0))
    if available < 2:
        pytest.skip("one core: every share is 1 whatever the executor does")
    monkeypatch.setenv("GSDATA_PLUGINS", "toy_steps,toy_cores")
    # one subject: toy-census has a single item, which a share by step would give every core
    rc, _, err = run_cli("run", "toy-gather", "--root", str(toy_root.root), "-j", "2", "--subject", "S1",
                         "--set", "toy-frames.sleep_s=0.2")
    assert rc == 0, err
    items = [*_item_metrics(toy_root, "toy-census").values(), *_item_metrics(toy_root, "toy-frames").values()]
    assert len(items) == 1 + 4
    _assert_never_oversubscribed(items, available, jobs=2)


def _assert_never_oversubscribed(items: list[dict], available: int, jobs: int) -> None:
    """At no item's start do the items running ask for more cores than the machine has (or than --jobs,
    where that is more: every item gets at least one)."""
    for item in items:
        t = item["started"]
        asked = sum(other["cores"] for other in items if other["started"] <= t < other["ended"])
        assert asked <= max(available, jobs), f"{asked} cores asked at once on {available}: {items}"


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
