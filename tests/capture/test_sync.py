from __future__ import annotations

import json
from importlib import resources

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jsonschema import Draft202012Validator

from capture.recording import FrameRecord
from capture.sync import (
    SyncError,
    SyncTolerance,
    align_cameras,
    detect_trigger_edges,
    fit_clock,
    match_camera,
    sync_take,
)
from gsdata.media.wav import read_wav, write_wav
from synth.audio import EXPOSURE_LEVEL, TRIGGER_LEVEL, trigger_pulse_train, trigger_times

SR = 48000
FPS = 30.0
N_FRAMES = 150
PULSE_HEIGHT = TRIGGER_LEVEL + EXPOSURE_LEVEL
START_NS = 1_767_258_000_000_012_345


def _noisy(signal: np.ndarray, seed: int, db: float = -40.0, dc: float = 0.03) -> np.ndarray:
    """The pulse train with white noise ``db`` below the pulse height and a DC offset: (N,) float64."""
    rng = np.random.default_rng(seed)
    return signal + rng.normal(0.0, PULSE_HEIGHT * 10 ** (db / 20), len(signal)) + dc


def _rows(n_frames: int, first_counter: int = 18734, dropped: tuple[int, ...] = (), first_trigger: int = 0,
          seed: int = 0) -> list[FrameRecord]:
    """frames.csv rows of a camera that saw triggers first_trigger..n_frames-1 less ``dropped``,
    timestamps on the shared camera clock with 20 us jitter."""
    jitter = np.random.default_rng(seed).normal(0.0, 20_000.0, n_frames).astype(np.int64)
    rows = []
    for k in range(first_trigger, n_frames):
        if k in dropped:
            continue
        counter = first_counter + k - first_trigger
        rows.append(FrameRecord(frame=len(rows), counter=counter,
                                timestamp_ns=START_NS + round(k / FPS * 1e9) + int(jitter[k]),
                                exposure_us=3000, file=f"{counter:08d}.dng"))
    return rows


@pytest.mark.parametrize("offset_s", [0.05, 0.1717, 0.3])
@pytest.mark.parametrize("drift_ppm", [-60.0, -21.5, 0.0, 38.0, 60.0])
def test_clock_recovered_within_one_sample_and_one_ppm(offset_s, drift_ppm):
    signal = _noisy(trigger_pulse_train(N_FRAMES, FPS, SR, offset_s, drift_ppm), seed=int(offset_s * 1e4))
    edges = detect_trigger_edges(signal, SR)
    truth = trigger_times(N_FRAMES, FPS, offset_s, drift_ppm)
    assert edges.shape == (N_FRAMES,)
    assert np.abs(edges - truth).max() < 0.25 / SR
    clock = fit_clock(edges, FPS)
    assert abs(clock.offset_s - offset_s) < 1.0 / SR
    assert abs(clock.drift_ppm - drift_ppm) < 1.0
    assert clock.n_edges == N_FRAMES and clock.n_triggers == N_FRAMES
    assert clock.missing_pulses == () and clock.extra_edges == ()
    assert clock.residual_rms_s < 0.1 / SR


def test_recording_cut_mid_pulse_at_both_ends():
    offset_s = 0.1
    signal = _noisy(trigger_pulse_train(N_FRAMES, FPS, SR, offset_s, 20.0), seed=1)
    truth = trigger_times(N_FRAMES, FPS, offset_s, 20.0) * SR
    start = int(truth[0]) + 10
    end = int(truth[-1]) + 20
    edges = detect_trigger_edges(signal[start:end], SR) * SR + start
    # the first pulse is already high (its edge is before the cut); the last keeps 20 of 48 samples
    assert len(edges) == N_FRAMES - 1
    assert np.abs(edges - truth[1:]).max() < 0.25
    short = detect_trigger_edges(signal[start:int(truth[-1]) + 4], SR) * SR + start
    assert len(short) == N_FRAMES - 2
    assert np.abs(short - truth[1:-1]).max() < 0.25


def test_glitches_are_rejected():
    signal = _noisy(trigger_pulse_train(N_FRAMES, FPS, SR, 0.2, -30.0), seed=2)
    truth = trigger_times(N_FRAMES, FPS, 0.2, -30.0)
    for k in (10, 47, 90):
        mid = int((truth[k] + 0.5 / FPS) * SR)
        signal[mid:mid + 6] += PULSE_HEIGHT
    signal[int((truth[120] + 0.3 / FPS) * SR)] += 1.0
    edges = detect_trigger_edges(signal, SR)
    assert len(edges) == N_FRAMES
    assert np.abs(edges - truth).max() < 0.25 / SR


def test_missing_pulse_does_not_shift_later_triggers():
    signal = _noisy(trigger_pulse_train(N_FRAMES, FPS, SR, 0.12, 45.0), seed=3)
    truth = trigger_times(N_FRAMES, FPS, 0.12, 45.0)
    signal[int(truth[40] * SR) - 2:int((truth[40] + 0.004) * SR)] = 0.03
    clock = fit_clock(detect_trigger_edges(signal, SR), FPS)
    assert clock.missing_pulses == (40,)
    assert clock.n_edges == N_FRAMES - 1 and clock.n_triggers == N_FRAMES
    assert abs(clock.offset_s - 0.12) < 1.0 / SR and abs(clock.drift_ppm - 45.0) < 1.0
    report = sync_take(signal, SR, FPS, {"A": _rows(N_FRAMES)})
    assert report.frame_valid("A").all() and report.within_tolerance
    assert any("40" in note for note in report.notes)


def test_edge_off_the_trigger_grid_is_extra():
    signal = _noisy(trigger_pulse_train(N_FRAMES, FPS, SR, 0.08, 0.0), seed=4)
    spurious = 0.08 + 10.5 / FPS
    i = int(spurious * SR)
    signal[i:i + 48] += PULSE_HEIGHT
    clock = fit_clock(detect_trigger_edges(signal, SR), FPS)
    assert len(clock.extra_edges) == 1 and abs(clock.extra_edges[0] - i / SR) < 1.0 / SR
    assert clock.missing_pulses == () and clock.n_edges == N_FRAMES
    assert abs(clock.offset_s - 0.08) < 1.0 / SR


def test_drift_large_enough_to_slip_a_frame_is_tracked():
    # 2000 ppm over 3000 frames slips 6 frame periods: a fixed nominal grid would misnumber edges
    n = 3000
    signal = _noisy(trigger_pulse_train(n, FPS, SR, 0.05, 2000.0), seed=5)
    clock = fit_clock(detect_trigger_edges(signal, SR), FPS)
    assert clock.n_triggers == n and clock.missing_pulses == () and clock.extra_edges == ()
    assert abs(clock.drift_ppm - 2000.0) < 1.0 and abs(clock.offset_s - 0.05) < 1.0 / SR


def test_dropped_frame_found_on_one_camera_and_nothing_else():
    signal = _noisy(trigger_pulse_train(N_FRAMES, FPS, SR, 0.15, 12.0), seed=6)
    cameras = {"A": _rows(N_FRAMES, 1000, seed=1), "B": _rows(N_FRAMES, 52000, dropped=(57,), seed=2),
               "C": _rows(N_FRAMES, 7, seed=3)}
    report = sync_take(signal, SR, FPS, cameras)
    assert report.n_triggers == N_FRAMES and report.within_tolerance and report.problems == []
    b = report.cameras["B"]
    assert b.dropped == (57,) and b.duplicated == () and b.out_of_order == () and b.notes == ()
    assert [(i.frame, i.kind) for i in b.issues] == [(57, "dropped")]
    assert np.flatnonzero(~report.frame_valid("B")).tolist() == [57]
    assert b.trigger_of_row[57] == 58 and b.trigger_of_row[56] == 56
    for serial in ("A", "C"):
        cam = report.cameras[serial]
        assert cam.dropped == () and cam.issues == () and cam.notes == ()
        assert report.frame_valid(serial).all()
        assert np.array_equal(cam.trigger_of_row, np.arange(N_FRAMES))
        assert 0.0 < cam.timestamp_residual_ms < 0.2


def test_duplicated_and_out_of_order_rows():
    rows = _rows(20)
    rows = rows[:5] + [rows[4]] + rows[5:10] + [rows[11], rows[10]] + rows[12:]
    cam = match_camera("A", rows, 20, FPS)
    assert cam.duplicated == (5,)
    assert cam.out_of_order == (12,)
    assert cam.valid.all() and cam.dropped == ()
    assert cam.trigger_of_row[5] == -1 and cam.trigger_of_row[11] == 11 and cam.trigger_of_row[12] == 10
    assert sorted((i.frame, i.kind) for i in cam.issues) == [(4, "duplicated"), (10, "out-of-order")]
    assert cam.notes == ()


def test_camera_whose_first_frame_was_lost():
    signal = _noisy(trigger_pulse_train(N_FRAMES, FPS, SR, 0.2, -8.0), seed=7)
    cameras = {"A": _rows(N_FRAMES, 300, seed=1), "B": _rows(N_FRAMES, 4000, seed=2),
               "C": _rows(N_FRAMES, 9000, first_trigger=1, seed=3)}
    assert align_cameras(cameras, FPS) == {"A": 0, "B": 0, "C": 1}
    report = sync_take(signal, SR, FPS, cameras)
    c = report.cameras["C"]
    assert c.dropped == (0,) and c.trigger_of_row[0] == 1 and c.timestamp_residual_ms < 0.2
    assert np.flatnonzero(~report.frame_valid("C")).tolist() == [0]
    assert report.cameras["A"].dropped == () and report.cameras["B"].dropped == ()


def test_counter_gap_disagreeing_with_timestamps_is_noted():
    rows = _rows(30)
    rows = [r if i < 12 else FrameRecord(r.frame, r.counter + 1, r.timestamp_ns, r.exposure_us, r.file)
            for i, r in enumerate(rows)]
    cam = match_camera("A", rows, 31, FPS)
    assert cam.dropped == (12,)
    assert any("counter gap 2" in note for note in cam.notes)
    assert any(i.kind == "timestamp-mismatch" and i.frame == 13 for i in cam.issues)
    assert cam.timestamp_residual_ms > 30.0


def test_out_of_tolerance_drift_is_a_problem():
    signal = _noisy(trigger_pulse_train(N_FRAMES, FPS, SR, 0.1, 350.0), seed=8)
    cameras = {"A": _rows(N_FRAMES)}
    report = sync_take(signal, SR, FPS, cameras)
    assert abs(report.clock.drift_ppm - 350.0) < 1.0
    assert not report.within_tolerance
    assert len(report.problems) == 1 and "drift +35" in report.problems[0] and "200 ppm" in report.problems[0]
    assert report.to_json()["sync"]["within_tolerance"] is False
    assert sync_take(signal, SR, FPS, cameras, SyncTolerance(max_abs_drift_ppm=400.0)).within_tolerance


def test_too_many_dropped_frames_and_late_timestamps_are_problems():
    signal = _noisy(trigger_pulse_train(N_FRAMES, FPS, SR, 0.1, 0.0), seed=9)
    rows = _rows(N_FRAMES, dropped=tuple(range(20, 35)))
    rows[50] = FrameRecord(rows[50].frame, rows[50].counter, rows[50].timestamp_ns + 3_000_000, 3000, rows[50].file)
    report = sync_take(signal, SR, FPS, {"A": _rows(N_FRAMES), "B": rows})
    problems = report.problems
    assert len(problems) == 2 and all("camera B" in p for p in problems)
    assert "15 of 150" in problems[0] and "ms off" in problems[1]


def test_camera_with_no_rows_has_every_frame_dropped():
    signal = _noisy(trigger_pulse_train(N_FRAMES, FPS, SR, 0.1, 0.0), seed=14)
    report = sync_take(signal, SR, FPS, {"A": _rows(N_FRAMES), "B": []})
    assert report.cameras["B"].dropped == tuple(range(N_FRAMES)) and report.cameras["B"].notes == ("no frames",)
    assert not report.frame_valid("B").any() and report.frame_valid("A").all()
    assert report.problems == [f"camera B: {N_FRAMES} of {N_FRAMES} frames dropped (100.0%), more than 5.0%"]


def test_audio_ending_before_the_cameras_invalidates_the_uncovered_frames():
    signal = _noisy(trigger_pulse_train(N_FRAMES, FPS, SR, 0.1, 0.0), seed=10)
    end = int(trigger_times(N_FRAMES, FPS, 0.1)[120] * SR) - 100
    report = sync_take(signal[:end], SR, FPS, {"A": _rows(N_FRAMES)})
    assert report.clock.n_triggers == 120 and report.n_triggers == N_FRAMES
    assert report.cameras["A"].valid.all()
    assert np.flatnonzero(~report.frame_valid("A")).tolist() == list(range(120, N_FRAMES))
    assert any("120" in note and "150" in note for note in report.notes)


@pytest.mark.parametrize("bits", [24, 16])
def test_real_wav_file(tmp_path, bits):
    offset_s, drift_ppm = 0.2371, -47.0
    rng = np.random.default_rng(11)
    trigger = _noisy(trigger_pulse_train(N_FRAMES, FPS, SR, offset_s, drift_ppm), seed=11, dc=0.0)
    speech = 0.3 * np.sin(2 * np.pi * 180.0 * np.arange(len(trigger)) / SR) * rng.uniform(0, 1, len(trigger))
    path = tmp_path / "audio.wav"
    write_wav(path, np.stack([speech, trigger]).astype(np.float32), SR, bits=bits)
    audio = read_wav(path)
    report = sync_take(audio.channels[1], audio.sample_rate, FPS, {"A": _rows(N_FRAMES), "B": _rows(N_FRAMES, 5)},
                       source=str(path))
    assert abs(report.clock.offset_s - offset_s) < 1.0 / SR
    assert abs(report.clock.drift_ppm - drift_ppm) < 1.0
    assert report.within_tolerance and report.frame_valid("A").all()


def test_channel_without_edges_raises_naming_what_was_expected():
    silence = np.random.default_rng(12).normal(0.0, 0.01, SR)
    for channel in (silence, np.zeros(SR), np.full(SR, 0.5)):
        with pytest.raises(SyncError, match="take1/audio.wav.*rising edge per camera trigger.*30 fps"):
            sync_take(channel, SR, FPS, {"A": _rows(10)}, source="take1/audio.wav")
    assert issubclass(SyncError, ValueError)


def test_to_json_is_valid_sequence_meta():
    signal = _noisy(trigger_pulse_train(N_FRAMES, FPS, SR, 0.1, 5.0), seed=13)
    report = sync_take(signal, SR, FPS, {"A": _rows(N_FRAMES, dropped=(3,)), "B": _rows(N_FRAMES)})
    part = report.to_json()
    doc = {"schema": "gsdata/sequence-meta@1", "subject": "S1", "sequence": "SX3", "fps": FPS,
           "n_frames": N_FRAMES, "cameras": ["A", "B"], **json.loads(json.dumps(part))}
    schema = json.loads(resources.files("schemas").joinpath("sequence-meta.v1.json").read_text())
    assert list(Draft202012Validator(schema).iter_errors(doc)) == []
    assert part["frames"]["A"]["issues"] == [{"frame": 3, "kind": "dropped", "detail": "no frame for this trigger"}]
    assert len(part["frames"]["B"]["valid"]) == N_FRAMES and all(part["frames"]["B"]["valid"])
    assert part["sync"]["within_tolerance"] is True


@settings(max_examples=40, deadline=None)
@given(st.sets(st.integers(0, 59), max_size=12), st.integers(0, 10**9))
def test_dropped_triggers_are_exactly_the_missing_counters(dropped, first_counter):
    rows = _rows(60, first_counter, dropped=tuple(sorted(dropped - {0})))
    cam = match_camera("A", rows, 60, FPS)
    assert set(cam.dropped) == dropped - {0}
    assert cam.duplicated == () and cam.out_of_order == () and cam.notes == ()
    assert [i.kind for i in cam.issues] == ["dropped"] * len(cam.dropped)
