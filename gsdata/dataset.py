"""Creating and opening dataset roots."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

from gsdata import __version__, schema
from gsdata.errors import GsdataError
from gsdata.layout import FORMAT_VERSION, Layout


def now_iso() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def init_root(path: Path, description: str = "") -> Layout:
    """Make `path` a gsdata root (idempotent: an existing root is opened, not rewritten)."""
    layout = Layout(Path(path))
    if layout.dataset_file.exists():
        return open_root(path)
    body = {"format_version": FORMAT_VERSION, "created": now_iso(), "gsdata_version": __version__}
    if description:
        body["description"] = description
    schema.write(layout.dataset_file, "dataset", body)
    return layout


def open_root(path: Path | str | None) -> Layout:
    """Open an existing root; the error says how to make one."""
    if path is None:
        raise GsdataError("no dataset root given: pass --root DIR or set GSDATA_ROOT")
    layout = Layout(Path(path))
    if not layout.dataset_file.exists():
        raise GsdataError(
            f"{layout.root} is not a gsdata dataset root (no dataset.json); "
            f"`gsdata ingest RECORDING --root {path}` creates one"
        )
    doc = schema.read(layout.dataset_file, "dataset")
    if doc["format_version"] > FORMAT_VERSION:
        raise GsdataError(
            f"{layout.dataset_file}: format_version {doc['format_version']} is newer than this gsdata "
            f"({__version__}) understands ({FORMAT_VERSION}); upgrade gsdata"
        )
    return layout
