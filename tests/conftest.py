"""Shared fixtures: a toy dataset root wired to the toy plug-in steps."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from slurm_fixture import slurm_cluster  # noqa: F401  (fixture, used by name)

from gsdata.dataset import init_root
from gsdata.layout import Layout
from gsdata.rig import AudioChannel, Rig, RigCamera, write_rig

TOY_PLUGIN = "toy_steps"


def make_toy_root(path: Path, subjects=("S1", "S2"), sequences=("SEQ1", "SEQ2"), cameras=("cam0", "cam1"),
                  value: int = 3) -> Layout:
    """A root as ingest would leave it: rig.json per subject and frame 0 of every camera."""
    layout = init_root(path)
    rig = Rig(name="toy", fps=30.0, exposure_ms=3.0,
              cameras=tuple(RigCamera(serial=c, width=8, height=8) for c in cameras),
              sample_rate=48000, channels=(AudioChannel(0, "speech"), AudioChannel(1, "sync")))
    for s in subjects:
        write_rig(layout.rig_file(s), rig)
        for q in sequences:
            for c in cameras:
                img = layout.image(s, q, c, 0)
                img.parent.mkdir(parents=True, exist_ok=True)
                img.write_text(str(value))
    return layout


@pytest.fixture
def toy_root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Layout:
    monkeypatch.setenv("GSDATA_PLUGINS", TOY_PLUGIN)
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).parent))
    return make_toy_root(tmp_path / "root")


def run_cli(*args: str) -> tuple[int, str, str]:
    """Run `gsdata ARGS` in a subprocess (its own lock, executors and signals)."""
    import os
    import subprocess

    exe = Path(sys.executable).with_name("gsdata")
    proc = subprocess.run([str(exe), *args], capture_output=True, text=True, env=os.environ.copy(), timeout=600)
    return proc.returncode, proc.stdout, proc.stderr


def read_outputs(layout: Layout) -> dict[str, bytes]:
    """Every file under derived/ (the toy steps' outputs), by relative path."""
    base = layout.root / "derived"
    return {str(p.relative_to(layout.root)): p.read_bytes() for p in sorted(base.rglob("*")) if p.is_file()}


@pytest.fixture(scope="session")
def ci_rig(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The CI rig of the canonical flow: 4 cameras, 3 sentences, every fault (made once per run)."""
    from synth.config import SynthRigConfig
    from synth.generate import synth_rig

    out = tmp_path_factory.mktemp("ci_rig")
    synth_rig(out, SynthRigConfig(cameras=4, sentences=3, seed=0, faults="all"), jobs=2)
    return out


@pytest.fixture(scope="session")
def ci_root(ci_rig: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The CI rig ingested into a dataset root."""
    root = tmp_path_factory.mktemp("ci_root") / "data"
    rc, out, err = run_cli("ingest", str(ci_rig / "recording"), "--root", str(root), "-j", "2")
    assert rc == 0, err
    return root


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`make demo`'s flow once per test run, small: 3 cameras (one fails), 1 sentence, every fault.
    The demo's report and its dataset root (OUT/data) are shared by the end-to-end tests."""
    import os

    from gsdata.demo import main

    saved = os.environ.pop("GSDATA_PLUGINS", None)
    try:
        out = tmp_path_factory.mktemp("demo") / "demo"
        # the avatar trains a few iterations here (its quality is measured by make demo and gsdata eval)
        main(["--out", str(out), "--cameras", "3", "--sentences", "1", "--faults", "all",
              "--set", f"avatar.avatar.iterations={DEMO_AVATAR_ITERATIONS}", "--set", "avatar.avatar.log_every=5",
              *DEMO_SPEECH_SETS])
    finally:
        if saved is not None:
            os.environ["GSDATA_PLUGINS"] = saved
    return out


DEMO_SUBJECT = "S4"
"""The subject the demo films (gsdata.demo.DEMO_SUBJECT, numbered as the paper numbers its subjects)."""
DEMO_AVATAR_ITERATIONS = 60
"""Avatar iterations of the demo fixture: enough to check the chain and that training lowers the loss."""
DEMO_SPEECH_SETS = ("--set", "speech.speech.schedule.encoder_iterations=3", "--set",
                    "speech.speech.schedule.vertex_iterations=3", "--set", "speech.speech.audio.train_encoder=false")
"""The demo fixture's speech model: a few iterations on frozen (random) audio features, to check the chain
(its quality is the speech rig's, measured by gsdata eval)."""
DEMO_TIMEOUT_S = 3600
"""Limit of a test that may build the demo fixture (the whole chain: about 20 min on 2 quiet cores; it passed 45
min of a loaded machine at track-subject, so the limit leaves room)."""
SHARED_FIXTURE_GROUPS = {"demo_run": "demo", "ci_root": "ci-rig", "ci_rig": "ci-rig", "slurm_cluster": "slurm"}
"""Session fixtures that are expensive to build: with `pytest -n N --dist loadgroup` (make test), every test
using one runs on the same worker, so each is built once per run, not once per worker."""


MACHINE_CORES = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
"""The cores this test process started with, before pytest_configure pins an xdist worker to its share."""


def pytest_configure(config: pytest.Config) -> None:
    """Each xdist worker (and every gsdata process it starts, which inherits the affinity) runs on its own share
    of the cores. Unpinned, each worker's gsdata sized its torch / OpenCV / numba thread pools for the whole
    machine while the other worker did the same: 2 workers x 2 threads on 2 cores, and spinning OpenMP threads
    then slowed tracking several times over (a demo fixture's track-subject took 35 min against 5.4 alone)."""
    worker, count = os.environ.get("PYTEST_XDIST_WORKER"), int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if worker and count > 1 and len(MACHINE_CORES) >= count:
        os.sched_setaffinity(0, MACHINE_CORES[int(worker.removeprefix("gw")) % count::count])


@pytest.fixture
def all_cores():
    """For a test about sharing the machine's cores: the worker's pin widened to every core for its duration."""
    if not MACHINE_CORES:
        pytest.skip("no CPU affinity on this platform")
    pinned = os.sched_getaffinity(0)
    os.sched_setaffinity(0, MACHINE_CORES)
    yield len(MACHINE_CORES)
    os.sched_setaffinity(0, pinned)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        groups = [g for f, g in SHARED_FIXTURE_GROUPS.items() if f in getattr(item, "fixturenames", ())]
        if groups:
            item.add_marker(pytest.mark.xdist_group(groups[0]))
        if "demo_run" in getattr(item, "fixturenames", ()):
            # whichever demo test runs first builds the session's demo inside its own time limit
            item.add_marker(pytest.mark.timeout(DEMO_TIMEOUT_S))
