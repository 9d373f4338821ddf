"""`gsdata release` end to end on the CI rig's ingested root (a copy: the session fixture is shared)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from conftest import run_cli
from release_roots import consent

from gsdata.layout import Layout
from gsdata.release.croissant import validate_croissant

pytestmark = pytest.mark.slow


def test_release_verify_reproduce_corrupt_and_extract_on_the_ci_rig(ci_root: Path, tmp_path: Path) -> None:
    root = tmp_path / "data"
    shutil.copytree(ci_root, root, symlinks=True)
    layout = Layout(root)
    subject = layout.subjects()[0]
    consent(layout, subject)
    layout.subject_dir("NOCONSENT").mkdir()
    shutil.copy(layout.rig_file(subject), layout.rig_file("NOCONSENT"))  # a subject with no consent record

    rc, out, err = run_cli("release", "--root", str(root), "--version", "v1", "-q")
    assert rc == 0, err
    doc = json.loads(layout.release_manifest("v1").read_text())
    assert doc["subjects"] == [subject] and [e["subject"] for e in doc["excluded"]] == ["NOCONSENT"]
    assert not any(a["subject"] == "NOCONSENT" for a in doc["archives"])
    parts = {a["part"] for a in doc["archives"]}
    assert {"meta", "images", "images_ds2", "images_ds4", "audio", "captures", "calibration"} <= parts
    images = next(a for a in doc["archives"] if a["part"] == "images_ds2")
    assert images["compression"] == "none" and images["members"][0]["step"] == "ingest-sequence"
    assert any(a["compression"] == "zstd" for a in doc["archives"] if a["part"] == "audio")
    assert doc["dropped_frames"]  # the CI rig's injected faults are declared
    assert validate_croissant(layout.release_croissant("v1")) == []
    assert "NOCONSENT" in layout.release_datasheet("v1").read_text()

    rc, out, err = run_cli("release", "verify", str(layout.release_dir("v1")))
    assert rc == 0, out + err

    rc, _, err = run_cli("release", "--root", str(root), "--version", "v1b", "--no-pack.reuse", "-q")
    assert rc == 0, err
    again = json.loads(layout.release_manifest("v1b").read_text())
    assert [(a["path"], a["sha256"]) for a in again["archives"]] == [(a["path"], a["sha256"]) for a in doc["archives"]]
    assert not any(a["reused_from"] for a in again["archives"])

    victim = layout.release_dir("v1b") / images["path"]
    data = bytearray(victim.read_bytes())
    data[len(data) // 3] ^= 0x40
    victim.write_bytes(bytes(data))
    rc, out, _ = run_cli("release", "verify", str(layout.release_dir("v1b")))
    assert rc == 1 and f"corrupt: {images['path']}" in out

    target = tmp_path / "users"
    rc, out, err = run_cli("release", "extract", str(layout.release_dir("v1")), "--to", str(target),
                           "--parts", "meta,images_ds2,audio")
    assert rc == 0, out + err
    for a in doc["archives"]:
        for m in a["members"][:3]:
            there = target / m["path"]
            assert there.is_file() == (a["part"] in ("meta", "images_ds2", "audio"))
            if there.is_file():
                assert there.read_bytes() == (root / m["path"]).read_bytes()
