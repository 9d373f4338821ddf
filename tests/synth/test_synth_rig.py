"""The synthetic rig end to end: what it writes, that it is deterministic, and that its truth
agrees with its pictures (integration tests on the CI rig)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from capture.recording import RecordingLayout, read_frames_csv
from gsdata import schema
from gsdata.errors import GsdataError
from synth.config import SynthRigConfig
from synth.generate import synth_rig
from synth.truth import TruthLayout


def tree_hashes(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def sequence_takes(rig: Path) -> list[str]:
    manifest = schema.read(rig / "recording" / "manifest.json", "recording-manifest")
    return [t["take"] for t in manifest["takes"] if t["kind"] == "sequence"]


def frontal_serial(rig: Path) -> str:
    """The recording camera looking most nearly along -z (into the face)."""
    cams = schema.read(rig / "ground_truth" / "cameras.json", "cameras")["cameras"]
    recorded = set(schema.read(rig / "recording" / "manifest.json", "recording-manifest")["takes"][-1]["cameras"])
    def facing(serial: str) -> float:
        R = np.asarray(cams[serial]["world_2_cam"])[:3, :3]
        return float(R[2] @ np.array([0.0, 0.0, -1.0]))  # camera z axis in world coordinates
    return max(recorded, key=facing)


def test_recording_is_what_rig_software_writes(ci_rig):
    rec = RecordingLayout(ci_rig / "recording")
    rig = schema.read(rec.rig_file, "rig")
    manifest = schema.read(rec.manifest, "recording-manifest")
    assert len(rig["cameras"]) == 4 and rig["fps"] == 30.0
    listed = {f["path"]: f["size"] for f in manifest["files"]}
    on_disk = {str(p.relative_to(rec.root)): p.stat().st_size for p in rec.root.rglob("*")
               if p.is_file() and p.name != "manifest.json"}
    assert listed == on_disk
    kinds = sorted({t["kind"] for t in manifest["takes"]})
    assert kinds == ["background", "charuco", "colorchart", "sequence"]
    assert len(sequence_takes(ci_rig)) == 3


def test_every_injected_fault_is_listed(ci_rig):
    faults = json.loads((ci_rig / "ground_truth" / "faults.json").read_text())["faults"]
    kinds = {f["fault"] for f in faults}
    assert kinds == {"dropped-frame", "av-sync", "truncated-file", "mismatched-take", "missing-camera"}
    missing = next(f["camera"] for f in faults if f["fault"] == "missing-camera")
    assert not any((ci_rig / "recording" / "takes").glob(f"*/{missing}"))
    drop = next(f for f in faults if f["fault"] == "dropped-frame")
    rows = read_frames_csv(RecordingLayout(ci_rig / "recording").frames_csv(drop["take"], drop["camera"]))
    counters = [r.counter for r in rows]
    assert np.diff(counters).max() == 2  # one trigger without a frame
    mismatch = next(f for f in faults if f["fault"] == "mismatched-take")
    timings = json.loads(TruthLayout(ci_rig / "ground_truth").timings(mismatch["take"]).read_text())
    assert timings["spoken_id"] != timings["prompt_id"]


def test_same_seed_gives_the_same_bytes_whatever_the_jobs(tmp_path):
    config = SynthRigConfig(cameras=2, sentences=1, width=192, height=132, board_poses=2, background_frames=1,
                            faults="all", seed=3)
    synth_rig(tmp_path / "a", config, jobs=1)
    synth_rig(tmp_path / "b", config, jobs=2)
    for part in ("recording", "ground_truth"):
        a, b = tree_hashes(tmp_path / "a" / part), tree_hashes(tmp_path / "b" / part)
        assert a == b, f"{part} differs: {sorted(k for k in a if a.get(k) != b.get(k))[:5]}"
    with pytest.raises(GsdataError, match="not empty; pass --force"):
        synth_rig(tmp_path / "a", config)


def test_ground_truth_landmarks_land_on_the_rendered_face(ci_rig):
    truth = TruthLayout(ci_rig / "ground_truth")
    for take in sequence_takes(ci_rig):
        lmk = np.load(truth.landmarks(take))
        for c, serial in enumerate(lmk["serials"]):
            hits, total = 0, 0
            for frame in range(0, lmk["landmarks_2d"].shape[1], 15):
                alpha = cv2.imread(str(truth.matte(take, str(serial), frame)), cv2.IMREAD_UNCHANGED) / 65535.0
                pts = lmk["landmarks_2d"][c, frame][lmk["visible"][c, frame]]
                cols, rows = np.round(pts[:, 0]).astype(int), np.round(pts[:, 1]).astype(int)
                hits += int((alpha[rows, cols] > 0.5).sum())
                total += len(pts)
            assert total > 0
            assert hits / total > 0.98, f"{take} {serial}: {hits}/{total} visible landmarks on the matte"


def _mouth_darkness(image_bgr: np.ndarray, inner_lips: np.ndarray) -> float:
    """Mean darkness inside the inner-lip polygon (grown a little), 0 white .. 1 black."""
    mask = np.zeros(image_bgr.shape[:2], np.uint8)
    centre = inner_lips.mean(axis=0)
    grown = centre + (inner_lips - centre) * 1.3
    cv2.fillPoly(mask, [np.round(grown).astype(np.int32)], 1)
    grey = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY).astype(np.float32) / 255.0
    return float(1.0 - grey[mask > 0].mean()) if mask.any() else 0.0


def test_the_rendered_mouth_opens_when_the_timings_say_it_speaks(ci_rig):
    from synth.motion import mouth_opening_from
    from synth.preview import develop

    truth = TruthLayout(ci_rig / "ground_truth")
    rec = RecordingLayout(ci_rig / "recording")
    serial = frontal_serial(ci_rig)
    take = sequence_takes(ci_rig)[1]
    flame = np.load(truth.flame(take))
    opening = mouth_opening_from(flame["jaw_pose"], flame["expr"])
    lmk = np.load(truth.landmarks(take))
    c = list(lmk["serials"]).index(serial)
    rows = read_frames_csv(rec.frames_csv(take, serial))
    darkness = np.array([_mouth_darkness(develop(rec.camera_dir(take, serial) / rows[k].file),
                                         lmk["landmarks_2d"][c, k, 60:68]) for k in range(len(rows))])
    r = np.corrcoef(darkness, opening[:len(rows)])[0, 1]
    assert r > 0.6, f"rendered mouth darkness vs motion opening: r = {r:.2f}"
    timings = json.loads(truth.timings(take).read_text())
    times = flame["frame_times_s"][:len(rows)]
    speaking = (times >= timings["words"][0]["start_s"]) & (times <= timings["words"][-1]["end_s"])
    assert darkness[speaking].mean() > darkness[~speaking].mean() + 0.05


def test_dlib_finds_the_face_in_the_frontal_camera(ci_rig, record_property):
    import dlib

    from synth.preview import develop

    rec = RecordingLayout(ci_rig / "recording")
    detector = dlib.get_frontal_face_detector()
    rates = {}
    take = sequence_takes(ci_rig)[0]
    manifest = schema.read(rec.manifest, "recording-manifest")
    serials = next(t for t in manifest["takes"] if t["take"] == take)["cameras"]
    for serial in serials:
        rows = read_frames_csv(rec.frames_csv(take, serial))
        found = 0
        sample = rows[::10]
        for row in sample:
            try:
                image = develop(rec.camera_dir(take, serial) / row.file)
            except ValueError:
                continue  # the truncated frame
            found += len(detector(cv2.cvtColor(image, cv2.COLOR_BGR2RGB), 1)) == 1
        rates[serial] = found / len(sample)
    record_property("dlib_detection_rate", json.dumps(rates))
    assert rates[frontal_serial(ci_rig)] >= 0.9, rates


def test_audio_has_speech_and_one_trigger_per_frame(ci_rig):
    from capture.sync import detect_trigger_edges
    from gsdata.media.wav import read_wav

    rec = RecordingLayout(ci_rig / "recording")
    truth = TruthLayout(ci_rig / "ground_truth")
    take = sequence_takes(ci_rig)[0]
    audio = read_wav(rec.audio(take))
    assert audio.sample_rate == 48000 and audio.channels.shape[0] == 2
    edges = detect_trigger_edges(audio.channels[1], audio.sample_rate)
    sync = json.loads(truth.sync(take).read_text())
    assert len(edges) == len(sync["trigger_samples"])
    np.testing.assert_allclose(edges * audio.sample_rate, sync["trigger_samples"], atol=0.5)
    speech = audio.channels[0]
    assert np.sqrt(np.mean(speech ** 2)) > 0.01
