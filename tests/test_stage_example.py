"""docs/steps.md's worked example runs as written: its two files, as a plug-in, on a toy root."""

from __future__ import annotations

import json
import re
from pathlib import Path

from conftest import make_toy_root, run_cli

from gsdata import schema

DOC = Path(__file__).resolve().parent.parent / "docs" / "steps.md"


def _example_files() -> dict[str, str]:
    """{'framecount/config.py': source, ...}: each python block of the doc under the file name above it."""
    return dict(re.findall(r"`(framecount/\w+\.py)`:\n\n```python\n(.*?)```", DOC.read_text(), re.S))


def test_the_documented_stage_runs_as_a_plug_in(tmp_path: Path, monkeypatch) -> None:
    files = _example_files()
    assert set(files) == {"framecount/config.py", "framecount/steps.py"}
    for name, source in files.items():
        (tmp_path / "lib" / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "lib" / name).write_text(source)
    (tmp_path / "lib" / "framecount" / "__init__.py").write_text("")
    layout = make_toy_root(tmp_path / "root", subjects=("S1",), sequences=("SEQ1",), cameras=("cam0", "cam1"))
    schema.write(layout.sequence_meta("S1", "SEQ1"), "sequence-meta", {
        "subject": "S1", "sequence": "SEQ1", "fps": 30.0, "n_frames": 3, "cameras": ["cam0", "cam1"],
        "frames": {"cam0": {"valid": [True, True, True]}, "cam1": {"valid": [True, False, False]}}})
    monkeypatch.setenv("GSDATA_PLUGINS", "framecount.steps")
    monkeypatch.setenv("PYTHONPATH", str(tmp_path / "lib"))
    rc, out, err = run_cli("run", "frame-count", "--root", str(layout.root), "--set", "frame-count.min_valid=2")
    assert rc == 0, err
    doc = json.loads(layout.derived("frame-count", "frame_count.json", "S1", "SEQ1").read_text())
    assert doc == {"frames": {"cam0": 3, "cam1": 1}, "short": ["cam1"]}
