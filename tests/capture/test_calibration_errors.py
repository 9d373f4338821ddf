"""Bad input to calibration: each a clear error that names the camera or the config field."""

from __future__ import annotations

import numpy as np
import pytest

from capture.calibration import (
    Board,
    BoardConfigError,
    CalibrationConfig,
    CalibrationError,
    DisconnectedCameraError,
    TooFewDetectionsError,
)
from capture.calibration.calibrate import calibrate
from synth.boards import BoardSpec, render_board_views
from synth.cameras import rig_cameras

SPEC = BoardSpec()
N_POSES = 12
LENIENT = CalibrationConfig(min_views_per_camera=3, held_out_fraction=0.0)


@pytest.fixture(scope="module")
def images() -> dict[str, list[np.ndarray | None]]:
    cameras = rig_cameras(4, seed=0)
    capture = render_board_views(SPEC, cameras, n_poses=N_POSES, seed=3)
    out = {c.serial: [None] * N_POSES for c in cameras}
    for view in capture.views:
        out[view.serial][view.pose_index] = view.image
    return out


def test_a_camera_with_too_few_views_is_named(images):
    starved = dict(images)
    serial = list(images)[2]
    starved[serial] = [image if frame < 2 else None for frame, image in enumerate(images[serial])]
    with pytest.raises(TooFewDetectionsError, match=f"camera {serial}: .* need at least 3"):
        calibrate(starved, SPEC, LENIENT)


def test_a_camera_never_seen_with_the_others_is_named(images):
    serials = list(images)
    split = {s: [image if (frame >= N_POSES // 2) == (s == serials[1]) else None
                 for frame, image in enumerate(frames)] for s, frames in images.items()}
    with pytest.raises(DisconnectedCameraError, match=f"camera\\(s\\) {serials[1]}: never see a board pose"):
        calibrate(split, SPEC, LENIENT)


def test_a_wrong_dictionary_names_every_camera_and_the_field(images):
    with pytest.raises(BoardConfigError, match=f"camera\\(s\\) {', '.join(images)}: no ArUco marker of DICT_6X6_250"):
        calibrate(images, Board(dictionary="DICT_6X6_250"), LENIENT)


def test_a_wrong_board_layout_is_a_board_config_error(images):
    with pytest.raises(BoardConfigError, match="camera"):
        calibrate(images, Board(squares=(9, 7), dictionary="DICT_5X5_100"), LENIENT)


def test_bad_configs_name_the_field():
    with pytest.raises(BoardConfigError, match="dictionary 'DICT_NOPE'"):
        Board(dictionary="DICT_NOPE")
    with pytest.raises(BoardConfigError, match="marker_length_m"):
        Board(marker_length_m=0.05)
    with pytest.raises(BoardConfigError, match="holds 50"):
        Board(squares=(12, 12), dictionary="DICT_4X4_50")
    with pytest.raises(CalibrationError, match="robust_loss"):
        CalibrationConfig(robust_loss="l0")
    with pytest.raises(CalibrationError, match="fixed_coeffs"):
        CalibrationConfig(fixed_coeffs=("k9",))
    with pytest.raises(CalibrationError, match="distortion 'fisheye4'"):
        CalibrationConfig(distortion="fisheye4")


def test_images_of_changing_size_are_refused(images):
    serial = next(iter(images))
    mixed = dict(images)
    frames = list(images[serial])
    first = next(i for i, f in enumerate(frames) if f is not None)
    later = next(i for i, f in enumerate(frames) if f is not None and i > first)
    frames[later] = frames[later][:-2]
    mixed[serial] = frames
    with pytest.raises(CalibrationError, match=f"camera {serial}, board frame {later}: image is 640x438"):
        calibrate(mixed, SPEC, LENIENT)
