"""gsdata ingest on the CI rig (every fault injected): the Done-when numbers, checksums,
idempotence, untouched raw files, bad input and a kill mid-ingest."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from conftest import run_cli

from gsdata import schema
from gsdata.layout import Layout


def test_eval_meets_the_issue_goals(ci_rig, ci_root):
    rc, out, err = run_cli("eval", "--root", str(ci_root), "--gt", str(ci_rig / "ground_truth"), "--stage",
                           "ingest", "--json")
    assert rc == 0, err
    m = json.loads(out)["ingest"]["metrics"]
    assert m["drops_injected"] >= 1 and m["drops_found"] == m["drops_injected"] and m["drops_false"] == 0
    assert m["audio_offset_err_samples"] <= 1.0
    assert m["drift_err_ppm"] <= 1.0
    assert m["truncated_reported"] is True and m["missing_camera_reported"] is True
    assert m["colour_delta_e_after"] < m["colour_delta_e_before"]


def test_the_root_validates_and_every_file_is_checksummed(ci_root):
    rc, out, err = run_cli("validate", str(ci_root))
    assert rc == 0, err
    layout = Layout(ci_root)
    manifest = schema.read(layout.ingest_manifest("S1"), "ingest-manifest")
    listed = {f["path"]: f for f in manifest["files"]}
    images = sorted(p for p in (layout.sequences_dir("S1")).rglob("*.jpg"))
    assert images and all(layout.relative(p) in listed for p in images)
    for p in images[::97]:
        entry = listed[layout.relative(p)]
        assert hashlib.sha256(p.read_bytes()).hexdigest() == entry["sha256"]
        assert entry["source"].startswith("takes/") and len(entry["source_sha256"]) == 64


def test_sequence_meta_marks_the_bad_frames(ci_rig, ci_root):
    faults = json.loads((ci_rig / "ground_truth" / "faults.json").read_text())["faults"]
    layout = Layout(ci_root)
    truncated = next(f for f in faults if f["fault"] == "truncated-file")
    sequence = truncated["take"].split("_", 1)[1]
    meta = schema.read(layout.sequence_meta("S1", sequence), "sequence-meta")
    frames = meta["frames"][truncated["camera"]]
    assert frames["valid"][truncated["frame"]] is False
    issue = next(i for i in frames["issues"] if i["frame"] == truncated["frame"])
    assert issue["kind"] == "corrupt" and ".dng" in issue["detail"]
    assert not layout.image("S1", sequence, truncated["camera"], truncated["frame"]).exists()
    assert layout.image("S1", sequence, truncated["camera"], truncated["frame"] + 1).exists()
    assert "corrupt-frames" in meta["flags"]
    missing = next(f["camera"] for f in faults if f["fault"] == "missing-camera")
    assert missing not in meta["cameras"] and f"missing-camera:{missing}" in meta["flags"]
    assert meta["audio"]["sample_rate"] == 48000
    for ds in (2, 4):
        assert layout.image("S1", sequence, meta["cameras"][0], 0, downscale=ds).exists()


def test_reingest_is_idempotent(ci_rig, ci_root):
    rc, out, err = run_cli("ingest", str(ci_rig / "recording"), "--root", str(ci_root))
    assert rc == 0, err
    assert " 0 ran," in err


def _hash_tree(folder: Path) -> dict[str, tuple[str, int]]:
    return {str(p.relative_to(folder)): (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_raw_files_are_never_modified_and_a_killed_ingest_resumes(ci_rig, ci_root, tmp_path):
    before = _hash_tree(ci_rig / "recording")
    root = tmp_path / "data"
    exe = str(Path(sys.executable).with_name("gsdata"))
    proc = subprocess.Popen([exe, "ingest", str(ci_rig / "recording"), "--root", str(root), "-j", "1", "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.monotonic() + 120
    while not list((root / "reports").glob("ingest-sequence/*.json")) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    rc, out, err = run_cli("ingest", str(ci_rig / "recording"), "--root", str(root), "-j", "2")
    assert rc == 0, err
    assert "fresh" in err and not err.count(" 0 fresh")
    assert _hash_tree(ci_rig / "recording") == before

    def files(r: Path) -> dict[str, str]:
        manifest = schema.read(Layout(r).ingest_manifest("S1"), "ingest-manifest")
        return {f["path"]: f["sha256"] for f in manifest["files"]}

    assert files(root) == files(ci_root)


def test_bad_recordings_get_clear_errors(ci_rig, tmp_path):
    bad = tmp_path / "recording"
    shutil.copytree(ci_rig / "recording", bad, ignore=shutil.ignore_patterns("*.dng"))
    doc = json.loads((bad / "manifest.json").read_text())
    del doc["takes"][0]["kind"]
    (bad / "manifest.json").write_text(json.dumps(doc))
    rc, out, err = run_cli("ingest", str(bad), "--root", str(tmp_path / "data"))
    assert rc != 0 and "manifest.json: takes.0.kind: 'kind' is a required property" in " ".join(err.split())
    rc, out, err = run_cli("ingest", str(tmp_path / "nothing"), "--root", str(tmp_path / "data"))
    assert rc != 0 and "no such recording folder" in err
    rc, out, err = run_cli("ingest", str(ci_rig / "recording"), "--root", str(tmp_path / "data2"), "--subject", "S9")
    assert rc != 0 and "no subject S9" in err
