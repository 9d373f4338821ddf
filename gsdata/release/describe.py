"""The release's side files: DATASHEET.md and croissant.json (validated before the release is published)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from gsdata import atomic, console
from gsdata.layout import Layout
from gsdata.release.config import ReleaseConfig
from gsdata.release.croissant import croissant, validate_croissant
from gsdata.release.datasheet import datasheet


def write_descriptions(layout: Layout, config: ReleaseConfig, version: str, body: dict[str, Any],
                       staging: Path) -> list[Path]:
    """Write both into the staging folder of `version`; returns their paths."""
    sheet = staging / layout.release_datasheet(version).name
    atomic.write_text(sheet, datasheet(layout, config, body))
    jsonld = staging / layout.release_croissant(version).name
    atomic.write_text(jsonld, json.dumps(croissant(config, body), indent=1, default=str) + "\n")
    for warning in validate_croissant(jsonld):
        console.say(f"croissant.json: warning: {warning}")
    return [sheet, jsonld]
