"""File names and JSON bytes that are not UTF-8 somewhere in a root."""

from __future__ import annotations

import json
import os

from gsdata.cli import main

BAD_NAME = os.fsdecode(b"frame\xff\xfe.txt")


def test_a_non_utf8_file_name_does_not_break_run_or_status(toy_root, capsys) -> None:
    (toy_root.image("S1", "SEQ1", "cam0", 0).parent / BAD_NAME).write_text("x")
    (toy_root.root / BAD_NAME).write_text("x")
    assert main(["run", "toy-sum", "--root", str(toy_root.root), "-j", "1", "-q"]) == 0
    parts = toy_root.derived("toy-frames", "parts", "S1", "SEQ1", "cam0")
    (parts / BAD_NAME).write_text("x")
    assert main(["run", "toy-sum", "--root", str(toy_root.root), "-j", "1", "-q"]) == 0
    bad_sequence = toy_root.sequences_dir("S1") / BAD_NAME / "images" / "cam0" / "00000.jpg"
    bad_sequence.parent.mkdir(parents=True)
    bad_sequence.write_text("4")
    assert main(["status", "toy-sum", "--root", str(toy_root.root), "--json"]) == 0
    counts = json.loads(capsys.readouterr().out)["counts"]
    assert all(c.get("stale", 0) == 0 for step in counts.values() for c in step.values())
    assert main(["run", "toy-sum", "--root", str(toy_root.root), "-j", "1", "-q"]) == 0


def test_validate_reports_a_json_file_with_a_non_utf8_byte(toy_root, capsys) -> None:
    rig = toy_root.rig_file("S1")
    rig.write_bytes(rig.read_bytes().replace(b'"toy"', b'"t\xffy"'))
    (toy_root.root / "subjects" / BAD_NAME).write_text("{}")
    assert main(["validate", str(toy_root.root), "--json"]) != 0
    found = json.loads(capsys.readouterr().out)["violations"]
    assert any(v["file"] == "subjects/S1/rig.json" and "UTF-8" in v["message"] for v in found)


def test_reading_a_non_utf8_metadata_file_is_a_schema_error(toy_root) -> None:
    import pytest

    from gsdata import schema
    from gsdata.errors import SchemaError

    rig = toy_root.rig_file("S1")
    rig.write_bytes(rig.read_bytes().replace(b'"toy"', b'"t\xffy"'))
    with pytest.raises(SchemaError, match=r"rig\.json.*not UTF-8"):
        schema.read(rig, "rig")
