"""`gsdata validate ROOT`: every metadata file of a root against its schema, every violation listed."""

from __future__ import annotations

import json
import os
from pathlib import Path

from gsdata import console
from gsdata.schema import violations

def expected_kind(rel: str) -> str | None:
    """The schema kind the layout puts at a root-relative path, or None if it names none."""
    parts = rel.split("/")
    name = parts[-1]
    if parts[0] == "reports":
        return "stage-report"
    if rel == "dataset.json":
        return "dataset"
    if parts[0] == "release" and name == "manifest.json" and len(parts) == 3:
        return "release-manifest"
    if parts[0] == ".gsdata" and name == "run.json":
        return "run"
    if parts[0] != "subjects" or "export" in parts:
        return None
    if len(parts) == 3:
        return {"rig.json": "rig", "manifest.json": "ingest-manifest", "splits.json": "splits",
                "source.json": "ingest-source"}.get(name)
    if parts[2:] == ["calibration", "cameras.json"]:
        return "cameras"
    if parts[2:] == ["calibration", "color_calibration.json"]:
        return "color-calibration"
    if len(parts) == 5 and parts[2] == "sequences":
        return {"meta.json": "sequence-meta", "alignment.json": "alignment",
                "manifest.json": "ingest-manifest"}.get(name)
    if len(parts) == 6 and parts[2] == "sequences" and parts[4] == "tracking" and name == "manifest.json":
        return "tracking-manifest"
    return None


def validate_root(root: Path) -> tuple[list[tuple[str, str, str]], int]:
    """(file, field, message) for every violation under `root`, and how many files were checked.

    Files at the layout's metadata paths must match their kind; any other JSON that names a
    gsdata schema is checked against it; the rest (exports for other tools) is left alone.
    """
    root = Path(root)
    found: list[tuple[str, str, str]] = []
    checked = 0
    if not (root / "dataset.json").exists():
        found.append(("dataset.json", "", "missing: not a gsdata root"))
    for dirpath, dirnames, filenames in os.walk(root):
        rel_dir = os.path.relpath(dirpath, root).replace(os.sep, "/")
        dirnames[:] = sorted(d for d in dirnames if f"{rel_dir}/{d}" not in (".gsdata/staging", ".gsdata/trash"))
        for name in sorted(filenames):
            if not name.endswith(".json"):
                continue
            path = Path(dirpath) / name
            rel = os.path.relpath(path, root).replace(os.sep, "/")
            expect = expected_kind(rel)
            try:
                doc = json.loads(path.read_text(encoding="utf-8"))
            except json.JSONDecodeError as exc:
                if expect is not None:
                    checked += 1
                    found.append((rel, "", f"not valid JSON (line {exc.lineno}, column {exc.colno}): {exc.msg}"))
                continue
            except UnicodeDecodeError as exc:
                checked += 1
                found.append((rel, "", f"not UTF-8 text: byte {exc.object[exc.start]:#04x} at offset {exc.start}"))
                continue
            except OSError as exc:
                found.append((rel, "", f"unreadable: {exc.strerror}"))
                continue
            if expect is None and not (isinstance(doc, dict) and "schema" in doc):
                continue
            checked += 1
            for field, message in violations(doc, rel, expect):
                found.append((rel, field, message))
    return found, checked


def print_violations(found: list[tuple[str, str, str]], checked: int, as_json: bool) -> None:
    if as_json:
        print(json.dumps({"checked": checked, "violations": [
            {"file": f, "field": fld, "message": m} for f, fld, m in found]}, indent=2))
    else:
        for f, fld, m in found:
            console.stderr().print(f"{f}: {fld or '<document>'}: {m}", markup=False)
    console.summary(f"gsdata validate: {checked} file(s) checked, {len(found)} violation(s)")
