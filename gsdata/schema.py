"""Versioned JSON Schemas for every metadata file; validation on write and on read.

Every metadata document names its schema in a top-level ``"schema"`` field, ``"gsdata/<kind>@<n>"``,
so that a file found on disk can be checked without knowing where it came from. The schema files
live in the ``schemas`` package (``schemas/<kind>.v<n>.json``).
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from gsdata import atomic
from gsdata.errors import SchemaError

KINDS = (
    "dataset",
    "rig",
    "recording-manifest",
    "ingest-source",
    "ingest-manifest",
    "cameras",
    "calibration-report",
    "color-calibration",
    "sequence-meta",
    "alignment",
    "tracking-manifest",
    "splits",
    "stage-report",
    "eval-report",
    "release-manifest",
    "consent",
    "run",
)

CURRENT = {kind: 1 for kind in KINDS}


@dataclass(frozen=True)
class SchemaRef:
    """A schema kind and version, as written in a document's "schema" field."""

    kind: str
    version: int

    def __str__(self) -> str:
        return f"gsdata/{self.kind}@{self.version}"

    @classmethod
    def parse(cls, text: Any, path: str) -> SchemaRef:
        if not isinstance(text, str) or not text.startswith("gsdata/") or "@" not in text:
            raise SchemaError(path, [("schema", f"expected 'gsdata/<kind>@<version>', got {text!r}")])
        kind, _, version = text[len("gsdata/"):].partition("@")
        if kind not in CURRENT or not version.isdigit():
            raise SchemaError(path, [("schema", f"unknown schema {text!r}; known kinds: {', '.join(KINDS)}")])
        return cls(kind, int(version))


def current(kind: str) -> SchemaRef:
    """The version new files of `kind` are written with."""
    return SchemaRef(kind, CURRENT[kind])


@functools.cache
def _schema(ref: SchemaRef) -> dict[str, Any]:
    """The schema file (checked against the metaschema by the tests, not at each start: importing jsonschema
    costs a process a third of a second, so it is imported only to word a refusal)."""
    name = f"{ref.kind}.v{ref.version}.json"
    try:
        text = resources.files("schemas").joinpath(name).read_text()
    except FileNotFoundError as exc:
        raise SchemaError(name, [("", f"gsdata ships no schema {ref}")]) from exc
    return json.loads(text)


@functools.cache
def _validator(ref: SchemaRef) -> Any:
    """The reference validator (jsonschema): it words the violations of a document that fails."""
    from jsonschema import Draft202012Validator

    return Draft202012Validator(_schema(ref))


@functools.cache
def _fast(ref: SchemaRef) -> Any:
    """The same schema compiled by jsonschema-rs, which only answers valid or not (hundreds of times faster on
    a release manifest of thousands of members). Formats are annotations, as in the reference validator."""
    import jsonschema_rs

    return jsonschema_rs.Draft202012Validator(_schema(ref), validate_formats=False)


def _fast_valid(ref: SchemaRef, doc: dict) -> bool:
    """Whether the compiled validator accepts the document; False where it cannot take it (keys that are not
    strings, sets, NaN): then the reference validator decides."""
    try:
        return bool(_fast(ref).is_valid(doc))
    except (ValueError, TypeError, OverflowError):
        return False


def _field(error: Any) -> str:
    parts = [str(p) for p in error.absolute_path]
    if error.validator == "required":
        missing = error.message.split("'")[1] if "'" in error.message else ""
        parts.append(missing)
    elif error.validator == "additionalProperties" and "'" in error.message:
        parts.append(error.message.split("'")[1])
    return ".".join(parts)


def violations(doc: Any, path: str, expect: str | None = None) -> list[tuple[str, str]]:
    """Every violation of a document against the schema it names, as (field, message) pairs."""
    if not isinstance(doc, dict):
        return [("", "expected a JSON object at the top level")]
    try:
        ref = SchemaRef.parse(doc.get("schema"), path)
    except SchemaError as exc:
        return exc.violations
    if expect is not None and ref.kind != expect:
        return [("schema", f"expected a {expect} document, found {ref}")]
    if ref.version > CURRENT[ref.kind]:
        return [("schema", f"{ref} is newer than this gsdata understands (up to @{CURRENT[ref.kind]})")]
    if _fast_valid(ref, doc):
        return []
    errors = sorted(_validator(ref).iter_errors(doc), key=lambda e: list(map(str, e.absolute_path)))
    if not errors:  # where the two disagree, the reference validator decides
        return []
    return [(_field(e), e.message) for e in errors]


def validate(doc: Any, path: str | Path, expect: str | None = None) -> None:
    """Raise SchemaError listing every violation, naming the file and the field."""
    found = violations(doc, str(path), expect)
    if found:
        raise SchemaError(str(path), found)


def read(path: Path, kind: str) -> dict[str, Any]:
    """Load a metadata file and validate it against its schema, which must be of `kind`."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise SchemaError(str(path), [("", f"missing {kind} file")]) from exc
    except UnicodeDecodeError as exc:
        problem = f"not UTF-8 text: byte {exc.object[exc.start]:#04x} at offset {exc.start}"
        raise SchemaError(str(path), [("", problem)]) from exc
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        problem = f"not valid JSON (line {exc.lineno}, column {exc.colno}): {exc.msg}"
        raise SchemaError(str(path), [("", problem)]) from exc
    validate(doc, path, expect=kind)
    return doc


def write(path: Path, kind: str, body: dict[str, Any], fsync: bool = True) -> dict[str, Any]:
    """Validate and atomically write a metadata file of `kind` (the schema field is set here)."""
    doc = {"schema": str(current(kind)), **{k: v for k, v in body.items() if k != "schema"}}
    validate(doc, path, expect=kind)
    atomic.write_text(Path(path), json.dumps(doc, indent=2, sort_keys=False) + "\n", fsync=fsync)
    return doc
