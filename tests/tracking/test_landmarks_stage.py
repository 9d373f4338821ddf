"""The matte, landmarks and landmarks-3d steps end to end on a tiny hand-made root: three
cameras looking at the astronaut photo as a plane in the world, against a plain backdrop."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from skimage import data

from gsdata import schema
from gsdata.dataset import init_root
from gsdata.geometry.camera import CalibratedCamera, opencv_pose
from gsdata.layout import Layout
from gsdata.records.cameras import write_cameras_json
from gsdata.rig import AudioChannel, Rig, RigCamera, write_rig
from gsdata.scheduler import RunOptions, run_target
from tracking.landmarks.detect import detect_face, fit_landmarks, to_gray
from tracking.landmarks.models import face_models
from tracking.landmarks.records import CameraLandmarks, SequenceLandmarks
from tracking.landmarks.steps import STEPS as LANDMARK_STEPS
from tracking.landmarks.steps import sheet_path
from tracking.matting.steps import STEPS as MATTE_STEPS

W, H, FRAMES = 640, 440, 3
PHOTO_M_PER_PX = 0.3 / 512
SERIALS = ("cam0", "cam1", "cam2")


def camera(angle: float) -> CalibratedCamera:
    c, s = np.cos(angle), np.sin(angle)
    m = np.eye(4)
    m[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    m[:3, 3] = [0, 0, 1.0]
    K = np.array([[1100.0, 0, W / 2], [0, 1100.0, H / 2], [0, 0, 1]])
    return CalibratedCamera(W, H, K, np.zeros(5), opencv_pose(m))


def photo_to_world(uv: np.ndarray) -> np.ndarray:
    """(N, 2) photo pixels -> (N, 3) world points on the plane z = 0."""
    xy = (uv - 256.0) * PHOTO_M_PER_PX
    return np.concatenate([xy, np.zeros((len(uv), 1))], axis=1)


def homography(cam: CalibratedCamera) -> np.ndarray:
    rt = cam.world_2_cam.matrix[:3]
    plane = np.stack([rt[:, 0] * PHOTO_M_PER_PX, rt[:, 1] * PHOTO_M_PER_PX,
                      rt[:, 3] - 256 * PHOTO_M_PER_PX * (rt[:, 0] + rt[:, 1])], axis=1)
    return cam.K @ plane


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> tuple[Layout, np.ndarray]:
    rng = np.random.default_rng(0)
    layout = init_root(tmp_path_factory.mktemp("lmk") / "data")
    photo = np.ascontiguousarray(data.astronaut())
    cams = {s: camera(a) for s, a in zip(SERIALS, (-0.3, 0.0, 0.3))}
    write_rig(layout.rig_file("S1"), Rig("toy", 30.0, 3.0, tuple(RigCamera(s, W, H) for s in SERIALS), 48000,
                                         (AudioChannel(0, "speech"), AudioChannel(1, "sync"))))
    write_cameras_json(layout.cameras_file("S1"), cams)
    backdrop = np.full((H, W, 3), (90, 100, 120), np.float64)
    for serial, cam in cams.items():
        Hm = homography(cam)
        warped = cv2.warpPerspective(photo, Hm, (W, H), flags=cv2.INTER_LINEAR).astype(np.float64)
        alpha = cv2.warpPerspective(np.ones((512, 512), np.float32), Hm, (W, H))[..., None]
        for i in range(2):
            plate = np.clip(backdrop + rng.normal(0, 1.5, backdrop.shape), 0, 255).astype(np.uint8)
            path = layout.capture_image("S1", "background", serial, i)
            path.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(path), plate[..., ::-1])
        for k in range(FRAMES):
            frame = alpha * warped + (1 - alpha) * backdrop + rng.normal(0, 1.5, backdrop.shape)
            path = layout.image("S1", "SEQ", serial, k)
            path.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(path), np.clip(frame, 0, 255).astype(np.uint8)[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    valid = [True, True, False]
    schema.write(layout.sequence_meta("S1", "SEQ"), "sequence-meta", {
        "subject": "S1", "sequence": "SEQ", "fps": 30.0, "n_frames": FRAMES, "cameras": list(SERIALS),
        "frames": {s: {"valid": valid if s == "cam2" else [True] * FRAMES} for s in SERIALS}})
    models = face_models()
    gray = to_gray(photo)
    truth = photo_to_world(fit_landmarks(gray, detect_face(gray, models), models)[0])
    summary = run_target(layout, [*MATTE_STEPS, *LANDMARK_STEPS], RunOptions(target="landmarks", jobs=1))
    assert summary.failed == 0, summary.failures
    return layout, truth


def test_mattes_cover_the_photo(root: tuple[Layout, np.ndarray]) -> None:
    layout, _ = root
    alpha = cv2.imread(str(layout.matte("S1", "SEQ", "cam1", 0)), cv2.IMREAD_UNCHANGED) / 255.0
    assert alpha[H // 2, W // 2] > 0.99 and alpha[5, 5] < 0.01
    assert not layout.matte("S1", "SEQ", "cam2", 2).exists()
    report = schema.read(layout.report("matte", "S1", "SEQ", "cam2"), "stage-report")
    assert report["metrics"]["frames"] == 2 and any("frame 2" in w for w in report["warnings"])


def test_landmarks_2d_records_and_reports(root: tuple[Layout, np.ndarray]) -> None:
    layout, _ = root
    record = CameraLandmarks.load(layout.landmarks_2d("S1", "SEQ", "cam2"))
    assert record.status.tolist() == ["detected", "detected", "invalid"]
    report = schema.read(layout.report("landmarks", "S1", "SEQ", "cam2"), "stage-report")
    assert report["metrics"]["detection_rate"] == 1.0
    assert report["details"]["failures"] == [{"frame": 2, "status": "invalid",
                                              "reason": "frame invalid in meta.json (dropped or corrupt)"}]


def test_landmarks_3d_and_contact_sheet(root: tuple[Layout, np.ndarray]) -> None:
    layout, truth = root
    seq = SequenceLandmarks.load(layout.landmarks_3d("S1", "SEQ"))
    assert seq.serials == SERIALS and seq.points.shape == (FRAMES, 68, 3)
    inner = slice(17, 68)  # the jaw line of a flat photo seen from the side is not where dlib puts it
    err_mm = np.linalg.norm(seq.points_raw[:, inner] - truth[inner], axis=-1) * 1000
    assert np.median(err_mm) < 3.0
    assert seq.view_status[2, 2] == "reprojected" and np.isfinite(seq.views[2, 2, inner]).all()
    report = schema.read(layout.report("landmarks-3d", "S1", "SEQ"), "stage-report")
    assert report["pictures"] == [layout.relative(sheet_path(layout, "S1", "SEQ"))]
    assert report["metrics"]["reprojection_px_median"] < 3.0
    assert json.loads(json.dumps(report["metrics"]))["detection_rate_cam0"] == 1.0
    sheet = cv2.imread(str(sheet_path(layout, "S1", "SEQ")))
    assert sheet is not None and sheet.shape[1] == 4 * 320


def test_per_camera_detection_is_not_redone_for_a_multiview_param() -> None:
    from gsdata.config import override, to_mapping
    from tracking.landmarks.config import LandmarksConfig
    from tracking.landmarks.steps import Landmarks2D, Landmarks3D

    base = LandmarksConfig()
    for step, field, value, changes in ((Landmarks2D(), "oblique_power", 8.0, False),
                                        (Landmarks2D(), "ransac_threshold_px", 9.0, False),
                                        (Landmarks2D(), "detection.spread_scale", 0.05, True),
                                        (Landmarks3D(), "oblique_power", 8.0, True),
                                        (Landmarks3D(), "detection.spread_scale", 0.05, True)):  # refits run dlib
        before = step.key_params(to_mapping(base, cached_only=True))
        after = step.key_params(to_mapping(override(base, {field: value}, "test"), cached_only=True))
        assert (before != after) == changes, (step.name, field)


def test_each_tracking_step_is_keyed_by_the_config_groups_it_reads() -> None:
    from gsdata.config import override, to_mapping
    from tracking.fitting.config import TrackConfig
    from tracking.fitting.steps import STEPS

    base = TrackConfig()
    changed = {"model.teeth": False, "sequence.frame_steps": 5, "export.val_camera": "cam1", "photo_rounds": 2}
    expect = {"flame-model": {"model.teeth"}, "track-subject": {"photo_rounds"},
              "track-canonical": {"model.teeth"}, "track-supplied": {"model.teeth"},
              "track": {"photo_rounds", "sequence.frame_steps"}, "track-export": {"export.val_camera"}}
    for step in STEPS:
        keyed = {f for f, v in changed.items() if step.key_params(to_mapping(base, cached_only=True))
                 != step.key_params(to_mapping(override(base, {f: v}, "test"), cached_only=True))}
        assert keyed == expect[step.name], step.name


def test_photo_consistent_depth_puts_the_points_on_the_photo(root: tuple[Layout, np.ndarray]) -> None:
    """The photo is the plane z = 0: dlib's disagreement between views moves the triangulated points off
    it, the photo-consistent depth brings them back (whatever dlib's error along the plane)."""
    layout, _ = root
    seq = SequenceLandmarks.load(layout.landmarks_3d("S1", "SEQ"))
    moved = seq.depth_refined
    assert moved[:, 17:].mean() > 0.95
    off_mm = np.abs(seq.points_raw[..., 2])[moved] * 1000
    before_mm = np.abs(seq.points_triangulated[..., 2])[moved] * 1000
    assert np.median(off_mm) < 0.2 and np.median(off_mm) < 0.5 * np.median(before_mm) and off_mm.max() < 1.0
    metrics = schema.read(layout.report("landmarks-3d", "S1", "SEQ"), "stage-report")["metrics"]
    assert metrics["depth_refined_fraction"] > 0.95 and 0 < metrics["depth_moved_mm_median"] < 2.0
