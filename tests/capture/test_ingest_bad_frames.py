"""Frame files a hostile or unlucky recording points at: paths leading out of the camera
folder, symlinks, FIFOs and devices, frames of the wrong size. Tiny hand-made takes."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from capture.ingest.source import IngestSource, SourceTake
from capture.ingest.steps import _frames
from capture.recording import FrameRecord, RecordingLayout, write_frames_csv
from gsdata.fingerprint import Fingerprinter
from gsdata.rig import AudioChannel, Rig, RigCamera, write_rig

SERIAL = "cam0"
TAKE = "S1_SA1"


def _png(path: Path, width: int = 16, height: int = 12, value: int = 128) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((height, width, 3), value, np.uint8))
    return path


def _take(recording: Path, names: list[str]) -> IngestSource:
    rec = RecordingLayout(recording)
    rows = [FrameRecord(i, i, i * 33_000_000, 3000, name) for i, name in enumerate(names)]
    rec.root.mkdir(parents=True, exist_ok=True)
    write_rig(rec.rig_file, Rig(name="tiny", fps=30.0, exposure_ms=3.0, cameras=(RigCamera(SERIAL, 16, 12),),
                                sample_rate=48000, channels=(AudioChannel(0, "speech"), AudioChannel(1, "sync"))))
    rec.camera_dir(TAKE, SERIAL).mkdir(parents=True, exist_ok=True)
    write_frames_csv(rec.frames_csv(TAKE, SERIAL), rows)
    return IngestSource("S1", recording, "0" * 64, (SourceTake(TAKE, "charuco", None, None, (SERIAL,)),), ())


def _read(source: IngestSource) -> tuple[list, list[str]]:
    warnings: list[str] = []
    frames = [(index, frame is not None) for _, index, frame, _ in _frames(source, TAKE, [SERIAL], warnings)]
    return frames, warnings


def test_frame_paths_leading_out_of_the_camera_folder_are_refused(tmp_path: Path) -> None:
    recording = tmp_path / "recording"
    outside = _png(tmp_path / "elsewhere" / "valid.png")
    source = _take(recording, ["00000000.png", "../../../../../../etc/passwd", str(outside), "../cam1/x.png"])
    camera = source.layout.camera_dir(TAKE, SERIAL)
    _png(camera / "00000000.png")
    _png(source.layout.camera_dir(TAKE, "cam1") / "x.png")
    frames, warnings = _read(source)
    assert frames == [(0, True), (1, False), (2, False), (3, False)]
    refused = [w for w in warnings if "outside the camera folder" in w]
    assert len(refused) == 3
    assert all(str(source.layout.frames_csv(TAKE, SERIAL)) in w for w in refused)
    assert any("etc/passwd" in w for w in refused) and any(str(outside) in w for w in refused)


def test_a_frame_symlink_leading_out_is_followed_warned_and_fingerprinted(tmp_path: Path) -> None:
    recording = tmp_path / "recording"
    target = _png(tmp_path / "elsewhere" / "frame.png")
    source = _take(recording, ["00000000.png"])
    camera = source.layout.camera_dir(TAKE, SERIAL)
    (camera / "00000000.png").symlink_to(target)
    frames, warnings = _read(source)
    assert frames == [(0, True)]
    assert any("symlink" in w and str(target) in w for w in warnings)
    before = Fingerprinter().path(str(camera))
    _png(target, value=7)
    assert Fingerprinter().path(str(camera)) != before


def test_a_symlinked_folder_leading_out_is_refused(tmp_path: Path) -> None:
    recording = tmp_path / "recording"
    _png(tmp_path / "elsewhere" / "frame.png")
    source = _take(recording, ["sub/frame.png"])
    (source.layout.camera_dir(TAKE, SERIAL) / "sub").symlink_to(tmp_path / "elsewhere")
    frames, warnings = _read(source)
    assert frames == [(0, False)]
    assert any("outside the camera folder" in w and "sub/frame.png" in w for w in warnings)


def test_a_fifo_frame_is_refused_without_hanging(tmp_path: Path) -> None:
    import threading

    source = _take(tmp_path / "recording", ["00000000.png"])
    fifo = source.layout.camera_dir(TAKE, SERIAL) / "00000000.png"
    os.mkfifo(fifo)
    result: list = []
    reader = threading.Thread(target=lambda: result.append(_read(source)), daemon=True)
    reader.start()
    reader.join(timeout=20)
    if reader.is_alive():  # unblock the reader before failing
        with open(fifo, "wb"):
            pass
        pytest.fail("reading a FIFO frame hangs")
    frames, warnings = result[0]
    assert frames == [(0, False)]
    assert any(str(fifo) in w and "not a regular file" in w for w in warnings)


def test_a_device_frame_and_an_oversized_frame_are_refused(tmp_path: Path, monkeypatch) -> None:
    import capture.drivers

    source = _take(tmp_path / "recording", ["00000000.png", "00000001.png"])
    camera = source.layout.camera_dir(TAKE, SERIAL)
    _png(camera / "00000000.png", width=160, height=120)
    monkeypatch.setattr(capture.drivers, "MAX_FRAME_BYTES", 64)
    if Path("/dev/zero").exists():
        (camera / "00000001.png").symlink_to("/dev/zero")
    frames, warnings = _read(source)
    assert frames[0] == (0, False)
    assert any("00000000.png" in w and "more than the 64 bytes" in w for w in warnings)
    if Path("/dev/zero").exists():
        assert frames[1] == (1, False)
        assert any("00000001.png" in w and "not a regular file" in w for w in warnings)


def test_a_frame_of_another_size_than_the_rig_says_is_refused(tmp_path: Path) -> None:
    source = _take(tmp_path / "recording", ["00000000.png", "00000001.png", "00000002.png"])
    camera = source.layout.camera_dir(TAKE, SERIAL)
    _png(camera / "00000000.png")
    _png(camera / "00000001.png", width=8, height=6)
    _png(camera / "00000002.png")
    frames, warnings = _read(source)
    assert frames == [(0, True), (1, False), (2, True)]
    assert any("00000001.png" in w and "8x6, expected 16x12" in w for w in warnings)


def _gsraw(path: Path, width: int = 16, height: int = 12, pattern: bytes = bytes([0, 1, 1, 2]),
           black: int = 64, white: int = 4095, depth: int = 12) -> Path:
    from capture.raw import GSRAW_HEADER, GSRAW_MAGIC

    header = GSRAW_HEADER.pack(GSRAW_MAGIC, width, height, depth, int.from_bytes(pattern, "little"), black, white)
    pixels = np.full((height, width), 1000, "<u2").tobytes()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(header + pixels)
    return path


@pytest.mark.parametrize("header, expected", [
    ({"black": 4095, "white": 4095}, "white level 4095 must be above the black level 4095"),
    ({"width": 0, "height": 0}, "0x0"),
    ({"pattern": bytes([0, 0, 0, 0])}, "RRRR"),
    ({"width": 1, "height": 12}, "1x12"),
    ({"depth": 0}, "bit depth 0"),
])
def test_bad_gsraw_header_values_are_frame_read_errors_naming_the_file(tmp_path: Path, header, expected) -> None:
    from capture.drivers import FrameReadError, load_frame

    path = _gsraw(tmp_path / "00000001.raw", **header)
    with pytest.raises(FrameReadError, match=str(path)) as info:
        load_frame(path)
    assert expected in str(info.value)


def test_one_bad_raw_frame_is_flagged_and_the_others_load(tmp_path: Path) -> None:
    source = _take(tmp_path / "recording", ["00000000.raw", "00000001.raw", "00000002.raw"])
    camera = source.layout.camera_dir(TAKE, SERIAL)
    _gsraw(camera / "00000000.raw")
    _gsraw(camera / "00000001.raw", black=4095, white=4095)
    _gsraw(camera / "00000002.raw")
    frames, warnings = _read(source)
    assert frames == [(0, True), (1, False), (2, True)]
    assert any("00000001.raw" in w for w in warnings)
