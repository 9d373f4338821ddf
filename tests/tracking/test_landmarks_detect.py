"""dlib detection on a real photograph, per-point confidence, per-camera records and failures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from skimage import data

from tracking.landmarks.config import DetectionConfig
from tracking.landmarks.detect import BoxRelation, FaceBox, detect_face, fit_landmarks, to_gray
from tracking.landmarks.models import LandmarkModelError, face_models, models_folder
from tracking.landmarks.records import DETECTED, INVALID, MISSED, TRACKED, CameraLandmarks, LandmarkFileError
from tracking.landmarks.track2d import FrameUnavailable, camera_landmarks

# Located by hand on scikit-image's astronaut (512 x 512), zoomed 10-20x: pixel (x, y), OpenCV convention.
HAND = {
    36: (192, 102),  # subject's right eye, outer corner
    39: (214, 104),  # right eye, inner corner
    42: (236, 104),  # left eye, inner corner
    45: (257, 104),  # left eye, outer corner
    30: (223, 127),  # nose tip
    48: (203, 140),  # right mouth corner
    54: (244, 141),  # left mouth corner
}


@pytest.fixture(scope="module")
def astronaut() -> np.ndarray:
    return np.ascontiguousarray(data.astronaut())


def test_astronaut_points_match_hand_located(astronaut: np.ndarray) -> None:
    models = face_models()
    gray = to_gray(astronaut)
    box = detect_face(gray, models, (0, 1))
    assert box is not None and 150 < box.centre[0] < 260 and box.score > 0.5
    points, confidence = fit_landmarks(gray, box, models)
    for k, (x, y) in HAND.items():
        assert np.hypot(points[k, 0] - x, points[k, 1] - y) < 4.0, (k, points[k])
    assert ((confidence > 0) & (confidence <= 1)).all()
    # eye corners are pinned down by the image better than the jaw line
    assert confidence[[36, 39, 42, 45]].mean() > confidence[:17].mean()


def test_models_folder_names_the_missing_file(tmp_path: Path) -> None:
    with pytest.raises(LandmarkModelError, match="shape_predictor_68_face_landmarks.dat"):
        models_folder(tmp_path)
    assert (models_folder() / "shape_predictor_68_face_landmarks.dat").is_file()


def test_box_relation_round_trip() -> None:
    rng = np.random.default_rng(0)
    points = rng.normal(size=(5, 68, 2)) * 20 + 200
    relation = BoxRelation(offset=(0.1, -0.2), side=2.5)
    boxes = np.stack([relation.box_from_points(p).as_array() for p in points])
    fitted = BoxRelation.fit(points, boxes)
    assert fitted is not None
    assert np.allclose(fitted.offset, relation.offset, atol=1e-4) and abs(fitted.side - relation.side) < 1e-4
    assert BoxRelation.fit(points[:0], boxes[:0]) is None


def test_camera_records_failures_never_minus_one(astronaut: np.ndarray, tmp_path: Path) -> None:
    blank = np.full_like(astronaut, 128)
    frames = {0: astronaut, 1: blank, 2: astronaut, 4: blank}

    def load(k: int) -> np.ndarray:
        if k not in frames:
            raise FrameUnavailable(f"frame {k}: missing")
        return frames[k]

    valid = [True, True, True, False, True, True]
    config = DetectionConfig(max_track_gap=1)
    record = camera_landmarks("cam0", 6, load, valid, face_models(), config)
    assert record.status.tolist() == [DETECTED, TRACKED, DETECTED, INVALID, MISSED, INVALID]
    assert "meta.json" in record.reason[3] and "missing" in record.reason[5]
    assert "no face" in record.reason[4] and "within 1 frames" in record.reason[4]
    assert np.isnan(record.points[[3, 4, 5]]).all() and (record.confidence[[3, 4, 5]] == 0).all()
    assert not (record.points == -1).any()
    assert record.detection_rate() == pytest.approx(2 / 4)
    path = tmp_path / "cam0.npz"
    record.save(path)
    back = CameraLandmarks.load(path)
    assert back.status.tolist() == record.status.tolist() and np.array_equal(back.points, record.points, equal_nan=True)
    assert [f[0] for f in back.failures()] == [1, 3, 4, 5]


def test_bad_landmark_file_is_named(tmp_path: Path) -> None:
    path = tmp_path / "bad.npz"
    np.savez(path, points=np.zeros((3, 5, 2)))
    with pytest.raises(LandmarkFileError, match="bad.npz"):
        CameraLandmarks.load(path)


def test_face_box_nudge_keeps_centre() -> None:
    box = FaceBox(10, 20, 110, 120)
    assert box.nudged(0, 0, 1.5).centre == box.centre
    assert box.nudged(0.1, 0, 1).centre == (70.0, 70.0)
