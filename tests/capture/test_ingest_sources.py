"""What `gsdata ingest` reads from a recording's rig.json and manifest.json before any step
runs: sequence ids, takes listed twice, cameras listed twice, and re-ingests that drop takes."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from capture.ingest.config import IngestConfig
from capture.ingest.source import sources_from_recording
from capture.ingest.steps import _prepare
from gsdata import schema
from gsdata.errors import GsdataError
from gsdata.layout import Layout
from gsdata.media.wav import write_wav
from gsdata.rig import AudioChannel, Rig, RigCamera, write_rig

SERIALS = ("cam0", "cam1")


def _take(name: str, prompt_id: str | None) -> dict:
    return {"take": name, "kind": "sequence", "subject": "S1", "prompt_id": prompt_id,
            "cameras": {s: {"format": "png", "frames": 3, "path": f"takes/{name}/{s}"} for s in SERIALS},
            "audio": f"takes/{name}/audio.wav"}


def _recording(path: Path, takes: list[dict], cameras=SERIALS, sync_channel: int = 1, wav_rate: int = 48000) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    write_rig(path / "rig.json", Rig(name="tiny", fps=30.0, exposure_ms=3.0,
                                     cameras=tuple(RigCamera(s, 16, 12) for s in cameras), sample_rate=48000,
                                     channels=(AudioChannel(0, "speech"), AudioChannel(sync_channel, "sync"))))
    for take in takes:
        audio = path / "takes" / take["take"] / "audio.wav"
        audio.parent.mkdir(parents=True, exist_ok=True)
        write_wav(audio, np.zeros((2, 480), np.float32), wav_rate)
    schema.write(path / "manifest.json", "recording-manifest",
                 {"recording": "tiny", "created": "2026-01-01T00:00:00+00:00", "rig": "rig.json", "takes": takes})
    return path


@pytest.mark.parametrize("prompt_id", ["../../escape", "a/b", "..", "-x"])
def test_a_prompt_id_that_is_no_sequence_id_is_refused_before_anything_is_written(tmp_path, prompt_id) -> None:
    recording = _recording(tmp_path / "rec", [_take("S1_t1", prompt_id)])
    with pytest.raises(GsdataError, match=r"manifest\.json: take S1_t1: prompt_id .* sequence id"):
        sources_from_recording(recording)
    root = tmp_path / "data"
    args = argparse.Namespace(root=root, recording=recording, subject=None)
    with pytest.raises(GsdataError):
        _prepare(args, IngestConfig())
    assert not root.exists()


def test_the_source_schema_refuses_a_bad_sequence_id() -> None:
    doc = {"schema": str(schema.current("ingest-source")), "subject": "S1", "recording": "/r", "rig_sha256": "0" * 64,
           "takes": [{"take": "S1_t1", "kind": "sequence", "sequence": "../x", "prompt_id": "../x", "cameras": []}],
           "missing_cameras": []}
    assert any("sequence" in field for field, _ in schema.violations(doc, "source.json", "ingest-source"))


def test_a_take_listed_twice_is_refused(tmp_path) -> None:
    recording = _recording(tmp_path / "rec", [_take("S1_t1", "SA1"), _take("S1_t1", "SA1")])
    with pytest.raises(GsdataError, match=r"manifest\.json: take S1_t1 is listed twice"):
        sources_from_recording(recording)


def test_two_takes_that_would_become_one_sequence_are_refused(tmp_path) -> None:
    recording = _recording(tmp_path / "rec", [_take("SA1", None), _take("S1_t2", "SA1")])
    with pytest.raises(GsdataError, match=r"manifest\.json: .*sequence SA1"):
        sources_from_recording(recording)


def test_duplicate_camera_serials_in_rig_json_are_refused(tmp_path) -> None:
    recording = _recording(tmp_path / "rec", [_take("S1_t1", "SA1")], cameras=("cam0", "cam1", "cam0"))
    with pytest.raises(GsdataError, match=r"rig\.json: .*cam0.*twice"):
        sources_from_recording(recording)


def test_reingest_removes_the_sequences_it_no_longer_produces(tmp_path, capsys) -> None:
    root = tmp_path / "data"
    recording = _recording(tmp_path / "rec", [_take("S1_t1", "SA1"), _take("S1_t2", "SA2")])
    _prepare(argparse.Namespace(root=root, recording=recording, subject=None), IngestConfig())(Layout(root))
    layout = Layout(root)
    for sequence in ("SA1", "SA2"):
        layout.sequence_meta("S1", sequence).parent.mkdir(parents=True)
        layout.sequence_meta("S1", sequence).write_text("{}")
    user_folder = layout.sequences_dir("S1") / "MINE"
    user_folder.mkdir()
    _recording(recording, [_take("S1_t1", "SA1")])
    _prepare(argparse.Namespace(root=root, recording=recording, subject=None), IngestConfig())(layout)
    assert layout.sequences("S1") == ["MINE", "SA1"]
    assert "SA2" in capsys.readouterr().err


@pytest.mark.parametrize("change, expected", [
    ({"sync_channel": 5}, r"audio\.wav: has 2 channel\(s\); .*rig\.json .*sync.* channel 5"),
    ({"wav_rate": 16000}, r"audio\.wav: sampled at 16000 Hz; .*rig\.json .*48000"),
])
def test_audio_that_disagrees_with_rig_json_is_refused_before_a_good_root_changes(tmp_path, change, expected) -> None:
    root = tmp_path / "data"
    recording = _recording(tmp_path / "rec", [_take("S1_t1", "SA1")])
    _prepare(argparse.Namespace(root=root, recording=recording, subject=None), IngestConfig())(Layout(root))
    layout = Layout(root)
    before = {p: p.read_bytes() for p in (layout.rig_file("S1"), layout.ingest_source("S1"))}
    _recording(recording, [_take("S1_t1", "SA1")], **change)
    with pytest.raises(GsdataError, match=expected):
        _prepare(argparse.Namespace(root=root, recording=recording, subject=None), IngestConfig())
    assert {p: p.read_bytes() for p in before} == before


def _tracked(name: str, prompt_id: str, recording: Path | None = None, path: str | None = None) -> dict:
    take = {**_take(name, prompt_id), "tracking": {"path": path or f"takes/{name}/tracking.npz",
                                                    "source": "synthetic-ground-truth"}}
    if recording is not None:
        (recording / take["tracking"]["path"]).parent.mkdir(parents=True, exist_ok=True)
        (recording / take["tracking"]["path"]).write_bytes(b"npz")
    return take


def test_supplied_tracking_reaches_source_json_and_keeps_the_fitting_steps_off_the_subject(tmp_path) -> None:
    from capture.ingest.source import fitted_only, read_source, tracking_supplied
    from gsdata.step import Item

    recording = tmp_path / "rec"
    takes = [_tracked("S1_a", "SA1", recording), _tracked("S1_b", "SA2", recording)]
    _, sources = sources_from_recording(_recording(recording, takes))
    assert [t.tracking.path for t in sources["S1"].takes] == ["takes/S1_a/tracking.npz", "takes/S1_b/tracking.npz"]
    layout = Layout(tmp_path / "data")
    _prepare(argparse.Namespace(root=layout.root, recording=recording, subject=None), IngestConfig())(layout)
    assert read_source(layout.ingest_source("S1")).takes[1].tracking.source == "synthetic-ground-truth"
    fitted = _recording(tmp_path / "rec2", [_take("S2_a", "SA1") | {"subject": "S2"}])
    _prepare(argparse.Namespace(root=layout.root, recording=fitted, subject=None), IngestConfig())(layout)
    assert tracking_supplied(layout, "S1") and not tracking_supplied(layout, "S2")
    assert not tracking_supplied(layout, "S3")  # no source.json: a root made without ingest keeps its fitting
    items = [Item("S1", "SA1"), Item("S2", "SA1"), Item("S3", "Q")]
    assert list(fitted_only(layout, items)) == items[1:]


def test_a_subject_with_supplied_tracking_for_some_takes_only_is_refused(tmp_path) -> None:
    recording = tmp_path / "rec"
    takes = [_tracked("S1_a", "SA1", recording), _take("S1_b", "SA2")]
    with pytest.raises(GsdataError, match=r"manifest\.json: subject S1: takes S1_b have no tracking .* for none"):
        sources_from_recording(_recording(recording, takes))


@pytest.mark.parametrize("path", ["../outside.npz", "takes/S1_a/absent.npz"])
def test_supplied_tracking_outside_the_recording_or_absent_is_refused(tmp_path, path) -> None:
    (tmp_path / "outside.npz").write_bytes(b"npz")
    recording = tmp_path / "rec"
    with pytest.raises(GsdataError, match=r"manifest\.json: take S1_a: tracking: .* not a file inside the recording"):
        sources_from_recording(_recording(recording, [_tracked("S1_a", "SA1", path=path)]))
