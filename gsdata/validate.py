"""`gsdata validate ROOT`: every metadata file of a root against its schema, every violation listed."""

from __future__ import annotations

import json
import os
from pathlib import Path

from gsdata import console
from gsdata.layout import Layout
from gsdata.schema import violations


def expected_kind(rel: str) -> str | None:
    """The schema kind the layout puts at a root-relative path, or None if it names none."""
    parts = rel.split("/")
    name = parts[-1]
    if parts[0] == "reports" and len(parts) == 3 and parts[1] == "eval":
        return "eval-report"
    if parts[0] == "reports":
        return "calibration-report" if name.endswith(".calibration.json") else "stage-report"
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
                "source.json": "ingest-source", "consent.json": "consent"}.get(name)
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
            problems = violations(doc, rel, expect)
            if not problems and expect is not None:
                problems = disk_violations(root, rel, expect, doc)
            found += [(rel, field, message) for field, message in problems]
    return found, checked


def disk_violations(root: Path, rel: str, kind: str, doc: dict) -> list[tuple[str, str]]:
    """What a valid manifest or sequence meta.json says about the files beside it that the disk
    contradicts: a listed file missing or of another size, valid frames without their image."""
    if kind == "ingest-manifest":
        return _manifest_on_disk(root, doc)
    if kind == "sequence-meta":
        return _frames_on_disk(Layout(root), doc)
    return []


def _manifest_on_disk(root: Path, doc: dict) -> list[tuple[str, str]]:
    found = []
    for i, entry in enumerate(doc["files"]):
        try:
            size = (root / entry["path"]).stat().st_size
        except OSError:
            found.append((f"files.{i}", f"{entry['path']} is listed but missing"))
            continue
        if size != entry["size"]:
            found.append((f"files.{i}", f"{entry['path']} has {size} bytes on disk, the manifest says {entry['size']}"))
    return found


def _frames_on_disk(layout: Layout, doc: dict) -> list[tuple[str, str]]:
    found = []
    for serial, frames in doc.get("frames", {}).items():
        valid = frames["valid"]
        if len(valid) != doc["n_frames"]:
            found.append((f"frames.{serial}.valid", f"{len(valid)} entries for n_frames {doc['n_frames']}"))
        folder = layout.images_dir(doc["subject"], doc["sequence"], serial)
        names = os.listdir(folder) if folder.is_dir() else []
        present = {int(n.split(".")[0]) for n in names if n.split(".")[0].isdigit()}
        claimed = {k for k, ok in enumerate(valid) if ok}
        if present != claimed:
            found.append((f"frames.{serial}.valid", f"camera {serial}: {len(claimed)} valid frame(s) but "
                          f"{len(present & claimed)} image(s) of them in images/{serial}"
                          + (f", and {len(present - claimed)} image(s) of frames marked invalid"
                             if present - claimed else "")))
    return found


def print_violations(found: list[tuple[str, str, str]], checked: int, as_json: bool) -> None:
    if as_json:
        print(json.dumps({"checked": checked, "violations": [
            {"file": f, "field": fld, "message": m} for f, fld, m in found]}, indent=2))
    else:
        for f, fld, m in found:
            console.stderr().print(f"{f}: {fld or '<document>'}: {m}", markup=False)
    console.summary(f"gsdata validate: {checked} file(s) checked, {len(found)} violation(s)")
