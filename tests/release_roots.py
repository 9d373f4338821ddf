"""Tiny hand-made roots for the release tests (a toy root with audio, S1 consenting)."""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
from pathlib import Path

from conftest import make_toy_root

from gsdata import schema
from gsdata.layout import Layout
from gsdata.release.config import PackConfig, ReleaseConfig
from gsdata.release.pack import Released, build_release

TODAY = dt.date(2026, 12, 17)


def consent(layout: Layout, subject: str, status: str = "granted", parts=("all",), until: str | None = None) -> None:
    schema.write(layout.consent_file(subject), "consent", {"subject": subject, "status": status, "parts": list(parts),
                                                             "licence": "CC-BY-NC-4.0", "until": until,
                                                             "recorded": "2026-01-02"})


def root(tmp_path: Path) -> Layout:
    layout = make_toy_root(tmp_path / "root")
    for s in ("S1", "S2"):
        for q in ("SEQ1", "SEQ2"):
            wav = layout.audio_speech(s, q)
            wav.parent.mkdir(parents=True, exist_ok=True)
            wav.write_bytes(b"RIFF" + bytes(range(256)) * 40)
    consent(layout, "S1")
    return layout


def release(layout: Layout, version: str, **changes) -> Released:
    pack = dataclasses.replace(PackConfig(), **changes.pop("pack", {}))
    return build_release(layout, ReleaseConfig(pack=pack, **changes), version, today=TODAY)


def manifest(layout: Layout, version: str) -> dict:
    return json.loads(layout.release_manifest(version).read_text())
