from __future__ import annotations

import json
from importlib import resources

import pytest
from conftest import run_cli

from gsdata import schema
from gsdata.errors import SchemaError
from gsdata.rig import read_rig
from gsdata.validate import validate_root


def test_every_kind_ships_a_valid_schema():
    from jsonschema import Draft202012Validator

    names = {p.name for p in resources.files("schemas").iterdir() if p.name.endswith(".json")}
    for kind in schema.KINDS:
        name = f"{kind}.v{schema.CURRENT[kind]}.json"
        assert name in names
        Draft202012Validator.check_schema(json.loads(resources.files("schemas").joinpath(name).read_text()))


def _mutations(doc: dict):
    """The document, then copies with one thing broken: each top-level field dropped, retyped or nulled, and an
    unknown field added."""
    yield doc
    for key, value in doc.items():
        if key == "schema":
            continue
        yield {k: v for k, v in doc.items() if k != key}
        yield {**doc, key: 5 if isinstance(value, str) else "five"}
        yield {**doc, key: None}
        if isinstance(value, list) and value and isinstance(value[0], dict):
            first = dict(value[0])
            first.pop(next(iter(first)))
            yield {**doc, key: [first, *value[1:]]}
    yield {**doc, "unexpected_field": 1}


def check_validators_agree(root) -> set[str]:
    """Both validators' verdicts on every document under `root` and on broken copies of each; the kinds seen."""
    docs = [json.loads(p.read_text()) for p in sorted(root.rglob("*.json"))]
    docs = [d for d in docs if isinstance(d, dict) and isinstance(d.get("schema"), str)]
    kinds = {schema.SchemaRef.parse(d["schema"], "").kind for d in docs}
    checked = refused = 0
    for doc in docs:
        ref = schema.SchemaRef.parse(doc["schema"], "")
        for variant in _mutations(doc):
            reference = schema._validator(ref).is_valid(variant)
            assert schema._fast_valid(ref, variant) == reference, (ref, variant)
            checked, refused = checked + 1, refused + (not reference)
    assert refused > checked // 3  # the mutations do break documents
    return kinds


@pytest.mark.slow
def test_the_compiled_validator_agrees_with_the_reference_on_every_document_of_the_demo(demo_run):
    """schema.violations asks jsonschema-rs first and jsonschema only for a refused document's wording: on every
    document of the demo's root (each kind but the release's) and on broken copies of them, the same verdict."""
    kinds = check_validators_agree(demo_run / "data")
    assert len(kinds) >= len(schema.KINDS) - 4, set(schema.KINDS) - kinds


def test_write_refuses_an_invalid_document(tmp_path):
    with pytest.raises(SchemaError) as exc:
        schema.write(tmp_path / "splits.json", "splits", {"subject": "S1", "seed": "zero"})
    text = str(exc.value)
    assert "splits.json" in text and "seed" in text and "avatar" in text
    assert not (tmp_path / "splits.json").exists()


def test_read_names_file_and_field_of_a_corrupt_file(toy_root):
    path = toy_root.rig_file("S1")
    doc = json.loads(path.read_text())
    doc["cameras"][1]["width"] = -5
    path.write_text(json.dumps(doc))
    with pytest.raises(SchemaError) as exc:
        read_rig(path)
    assert exc.value.path == str(path)
    assert ("cameras.1.width", "-5 is less than the minimum of 1") in exc.value.violations


def test_read_reports_broken_json_and_wrong_kind(tmp_path):
    p = tmp_path / "x.json"
    p.write_text('{"schema": "gsdata/rig@1", ')
    with pytest.raises(SchemaError, match="not valid JSON"):
        schema.read(p, "rig")
    schema.write(p, "dataset", {"format_version": 1, "created": "2026-01-01T00:00:00+00:00", "gsdata_version": "0"})
    with pytest.raises(SchemaError, match="expected a rig document"):
        schema.read(p, "rig")


def test_validate_lists_every_violation_with_file_and_field(toy_root):
    rig = toy_root.rig_file("S2")
    doc = json.loads(rig.read_text())
    doc["fps"] = "thirty"
    del doc["audio"]
    rig.write_text(json.dumps(doc))
    meta = toy_root.sequence_meta("S1", "SEQ1")
    meta.write_text("{not json")
    found, checked = validate_root(toy_root.root)
    assert checked >= 3
    fields = {(f, fld) for f, fld, _ in found}
    assert ("subjects/S2/rig.json", "fps") in fields
    assert ("subjects/S2/rig.json", "audio") in fields
    assert ("subjects/S1/sequences/SEQ1/meta.json", "") in fields
    rc, out, err = run_cli("validate", str(toy_root.root), "--json")
    assert rc == 1
    listed = json.loads(out)["violations"]
    assert {"file": "subjects/S2/rig.json", "field": "fps", "message": "'thirty' is not of type 'number'"} in listed


def test_validate_passes_a_clean_root(toy_root):
    rc, out, err = run_cli("validate", str(toy_root.root))
    assert rc == 0, err
    assert "0 violation(s)" in err


def _colour_doc() -> dict:
    return {"model": "affine3x3", "convention": "corrected = clip(rgb_linear @ matrix.T + offset, 0, 1)",
            "reference_linear_rgb": [[0.2, 0.1, 0.05]] * 24,
            "cameras": {"cam0": {"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "offset": [0, 0, 0],
                                 "model": "affine3x3", "rms": 0.01, "confidence": 0.9,
                                 "delta_e_before_mean": 5.0, "delta_e_after_mean": 1.0,
                                 "delta_e_before": [5.0] * 24, "delta_e_after": [1.0] * 24}},
            "failures": {"cam1": "chart not found"},
            "delta_e_between_cameras": {"before": 4.0, "after": 1.0}}


def test_colour_calibration_has_a_schema_that_validate_checks(toy_root, tmp_path):
    from capture.ingest.steps import load_corrections

    path = toy_root.colour_calibration_file("S1")
    path.parent.mkdir(parents=True, exist_ok=True)
    schema.write(path, "color-calibration", _colour_doc())
    assert load_corrections(path).cameras["cam0"][0].shape == (3, 3)
    assert schema.write(tmp_path / "none.json", "color-calibration", {"model": "none", "cameras": {}})
    bad = _colour_doc()
    bad["cameras"]["cam0"]["matrix"] = [[1, 0], [0, 1]]
    path.write_text(json.dumps({"schema": "gsdata/color-calibration@1", **bad}))
    found, _ = validate_root(toy_root.root)
    assert any(f == "subjects/S1/calibration/color_calibration.json" and "matrix" in fld for f, fld, _ in found)
    with pytest.raises(SchemaError, match="color_calibration.json"):
        load_corrections(path)


def test_validate_compares_manifest_sizes_and_frame_counts_with_the_disk(toy_root):
    layout = toy_root
    image = layout.image("S1", "SEQ1", "cam0", 0)
    entry = {"sha256": "0" * 64, "source": "takes/t/cam0/0.dng"}
    files = [{"path": layout.relative(image), "size": image.stat().st_size, **entry},
             {"path": layout.relative(layout.image("S1", "SEQ1", "cam1", 0)), "size": 999, **entry},
             {"path": layout.relative(layout.image("S1", "SEQ1", "cam0", 7)), "size": 1, **entry}]
    schema.write(layout.sequence_manifest("S1", "SEQ1"), "ingest-manifest",
                 {"subject": "S1", "sequence": "SEQ1", "recording": "/rec", "files": files})
    schema.write(layout.sequence_meta("S1", "SEQ1"), "sequence-meta",
                 {"subject": "S1", "sequence": "SEQ1", "fps": 30.0, "n_frames": 2, "cameras": ["cam0", "cam1"],
                  "frames": {"cam0": {"valid": [True, True]}, "cam1": {"valid": [True, False]}}})
    found, _ = validate_root(layout.root)
    messages = {(f, m) for f, _, m in found}
    manifest, meta = "subjects/S1/sequences/SEQ1/manifest.json", "subjects/S1/sequences/SEQ1/meta.json"
    assert any(f == manifest and "cam1/00000.jpg" in m and "999" in m for f, m in messages)
    assert any(f == manifest and "cam0/00007.jpg" in m and "missing" in m for f, m in messages)
    assert any(f == meta and "cam0" in m and "2 valid frame(s)" in m and "1 image" in m for f, m in messages)
    assert not any("cam0/00000.jpg" in m for f, m in messages)
    assert not any(f == meta and "cam1" in m for f, m in messages)
