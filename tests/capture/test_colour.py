from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from capture.colour import (
    ColourCalibrationError,
    ColourCorrection,
    calibrate_colours,
    delta_e,
    detect_chart,
    fit_correction,
    fit_weights,
    grid_symmetries,
    orient_patches,
)
from capture.colour_chart import macbeth_linear
from capture.demosaic import demosaic
from synth.boards import background_plate, render_colour_charts
from synth.cameras import rig_cameras
from synth.sensor import SensorModel, mosaic_rggb

REFERENCE = macbeth_linear()
CENTRE_TOLERANCE_PX = 1.5


@pytest.fixture(scope="module")
def cameras():
    rig = rig_cameras(16, seed=0)
    # Frontal, a top and a bottom camera, and the far side of the arc.
    return [rig[i] for i in (8, 0, 5, 15)]


@pytest.fixture(scope="module")
def views(cameras):
    return render_colour_charts(cameras, seed=3)


@pytest.fixture(scope="module")
def raw_images(views):
    """The chart views as the rig delivers them: 12-bit noisy RGGB, demosaicked, white-balanced."""
    sensor = SensorModel()
    rng = np.random.default_rng(11)
    response = np.asarray(sensor.channel_response, dtype=np.float32)
    return {v.serial: demosaic(mosaic_rggb(v.image, rng, sensor=sensor), "RGGB", sensor.black_level,
                               sensor.white_level) / response for v in views}


def _observed_truth(view) -> np.ndarray:
    return REFERENCE @ view.response.combined.T


def _centre_errors(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(found - truth, axis=1)


def test_detection_finds_every_patch_in_macbeth_order(views):
    for view in views:
        detection = detect_chart(view.image, name=view.serial)
        assert detection.patches.shape == (24, 3) and detection.centres_px.shape == (24, 2)
        assert _centre_errors(detection.centres_px, view.patch_centres_px).max() < CENTRE_TOLERANCE_PX
        nearest = np.linalg.norm(detection.centres_px[:, None] - view.patch_centres_px[None], axis=2).argmin(axis=1)
        assert nearest.tolist() == list(range(24))
        # The sampling window stays inside each patch: the means are the patch colours exactly.
        assert np.allclose(detection.patches, _observed_truth(view), atol=2e-3)
        assert detection.confidence > 0.9
        assert detection.patch_half_px > 0.3 * np.linalg.norm(view.patch_centres_px[1] - view.patch_centres_px[0])


def test_detection_reads_a_chart_turned_upside_down_or_rotated_in_plane(views):
    view = views[0]
    height, width = view.image.shape[:2]
    upside_down = np.ascontiguousarray(view.image[::-1, ::-1])
    turned = detect_chart(upside_down, name="upside down")
    truth = np.array([width - 1.0, height - 1.0]) - view.patch_centres_px
    assert _centre_errors(turned.centres_px, truth).max() < CENTRE_TOLERANCE_PX
    assert np.allclose(turned.patches, _observed_truth(view), atol=2e-3)

    rotation = cv2.getRotationMatrix2D(((width - 1) / 2, (height - 1) / 2), 9.0, 1.0)
    rotated_image = cv2.warpAffine(view.image, rotation, (width, height), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REPLICATE)
    rotated = detect_chart(rotated_image, name="rotated")
    truth = view.patch_centres_px @ rotation[:, :2].T + rotation[:, 2]
    assert _centre_errors(rotated.centres_px, truth).max() < CENTRE_TOLERANCE_PX
    assert np.allclose(rotated.patches, _observed_truth(view), atol=3e-3)


def test_orientation_is_resolved_from_the_patch_colours(views):
    patches = detect_chart(views[1].image, name=views[1].serial).patches
    symmetries = grid_symmetries()
    assert len({tuple(s) for s in symmetries}) == 4
    for symmetry in symmetries:
        # Each symmetry is its own inverse: reading a chart seen that way in that order restores it.
        assert np.array_equal(symmetry[symmetry], np.arange(24))
        permutation, residual, confidence = orient_patches(patches[symmetry], REFERENCE)
        assert np.array_equal(permutation, symmetry)
        assert residual < 0.5 and confidence > 0.9


def test_linear_fit_recovers_the_inverse_of_each_camera_response(views):
    for view in views:
        patches = detect_chart(view.image, name=view.serial).patches
        linear = fit_correction(patches, REFERENCE, model="linear3x3")
        assert linear.model == "linear3x3" and np.array_equal(linear.offset, np.zeros(3))
        assert np.abs(linear.matrix @ view.response.combined - np.eye(3)).max() < 0.02
        affine = fit_correction(patches, REFERENCE)
        assert affine.model == "affine3x3" and np.abs(affine.offset).max() < 2e-3
        assert np.abs(affine.matrix @ view.response.combined - np.eye(3)).max() < 0.02
        assert affine.rms <= linear.rms + 1e-12 and linear.rms < 2e-3


def test_correction_brings_cameras_to_the_reference_and_to_each_other(views):
    calibration = calibrate_colours({v.serial: v.image for v in views}, model="linear3x3")
    assert not calibration.failures and len(calibration.cameras) == len(views)
    before = np.mean([c.delta_e_before.mean() for c in calibration.cameras])
    after = np.mean([c.delta_e_after.mean() for c in calibration.cameras])
    assert before > 2.0 and after < 0.1 * before and after < 0.3
    assert calibration.delta_e_between_before > 2.0
    assert calibration.delta_e_between_after < 0.1 * calibration.delta_e_between_before
    for entry in calibration.cameras:
        assert entry.delta_e_after.mean() < entry.delta_e_before.mean()


def test_raw_mosaic_noise_and_demosaic_still_calibrate(views, raw_images):
    calibration = calibrate_colours(raw_images, model="linear3x3")
    assert not calibration.failures
    for view in views:
        entry = calibration.camera(view.serial)
        assert _centre_errors(entry.detection.centres_px, view.patch_centres_px).max() < CENTRE_TOLERANCE_PX
        assert np.abs(entry.correction.matrix @ view.response.combined - np.eye(3)).max() < 0.02
        assert entry.delta_e_after.mean() < 0.25 * entry.delta_e_before.mean()
        assert entry.delta_e_after.mean() < 1.0
    assert calibration.delta_e_between_after < 0.25 * calibration.delta_e_between_before
    corrected = calibration.camera(views[0].serial).correction.apply(raw_images[views[0].serial])
    assert corrected.shape == raw_images[views[0].serial].shape and corrected.dtype == np.float32


def test_a_frame_without_a_chart_raises_a_clear_error(cameras):
    with pytest.raises(ColourCalibrationError, match="camera 222200008: no 24-patch colour chart"):
        detect_chart(background_plate(cameras[0], seed=3), name="camera 222200008")
    noise = np.random.default_rng(0).uniform(0.0, 1.0, (440, 640, 3)).astype(np.float32)
    with pytest.raises(ColourCalibrationError, match="noise.png"):
        detect_chart(noise, name="noise.png")
    with pytest.raises(ColourCalibrationError, match=r"\(H, W, 3\)"):
        detect_chart(np.zeros((10, 10)), name="grey.png")


def test_a_chart_whose_colours_are_not_the_reference_is_rejected(views):
    scrambled = REFERENCE[np.random.default_rng(5).permutation(24)]
    with pytest.raises(ColourCalibrationError, match="does not match the reference colours"):
        detect_chart(views[0].image, name="scrambled", reference=scrambled)


def test_calibrate_colours_carries_on_past_a_failing_camera(cameras, views):
    images = {v.serial: v.image for v in views[:3]}
    images["222299999"] = background_plate(cameras[3], seed=3)
    calibration = calibrate_colours(images)
    assert [c.serial for c in calibration.cameras] == [v.serial for v in views[:3]]
    assert [f.serial for f in calibration.failures] == ["222299999"]
    assert "camera 222299999" in calibration.failures[0].reason
    report = json.loads(json.dumps(calibration.to_json()))
    assert report["model"] == "affine3x3" and set(report["cameras"]) == {v.serial for v in views[:3]}
    assert report["failures"] == {"222299999": calibration.failures[0].reason}
    entry = report["cameras"][views[0].serial]
    assert np.array(entry["matrix"]).shape == (3, 3) and len(entry["offset"]) == 3
    assert entry["delta_e_after_mean"] < entry["delta_e_before_mean"]
    assert report["delta_e_between_cameras"]["after"] < report["delta_e_between_cameras"]["before"]
    with pytest.raises(ColourCalibrationError, match="linear3x3"):
        calibration.to_nersemble_json()
    with pytest.raises(ColourCalibrationError, match="no camera '222299999'"):
        calibration.camera("222299999")


def test_nersemble_export_is_serial_to_3x3_applied_to_linear_rgb(views):
    calibration = calibrate_colours({v.serial: v.image for v in views[:2]}, model="linear3x3")
    exported = json.loads(json.dumps(calibration.to_nersemble_json()))
    assert set(exported) == {v.serial for v in views[:2]}
    for view in views[:2]:
        ccm = np.array(exported[view.serial])
        assert ccm.shape == (3, 3)
        # NeRSemble applies the matrix to column vectors of linear RGB.
        restored = (ccm @ _observed_truth(view).T).T
        assert np.abs(restored - REFERENCE).max() < 5e-3
    single = calibrate_colours({views[0].serial: views[0].image})
    assert single.delta_e_between_before is None and single.delta_e_between_after is None


def test_fit_ignores_clipped_patches_and_needs_enough_of_them():
    mixing = np.array([[1.1, 0.05, -0.03], [0.02, 0.95, 0.04], [-0.04, 0.06, 1.2]])
    observed = REFERENCE @ mixing.T + 0.01
    clipped = np.minimum(observed, 1.0)
    clipped[18] = 1.0
    weights = fit_weights(clipped)
    assert weights[18] == 0.0 and weights.sum() < 24
    correction = fit_correction(clipped, REFERENCE, model="affine3x3")
    assert np.allclose(correction.matrix @ mixing, np.eye(3), atol=1e-9)
    assert np.allclose(correction.offset, -correction.matrix @ np.full(3, 0.01), atol=1e-9)
    assert correction.rms < 1e-9
    with pytest.raises(ColourCalibrationError, match="usable patches"):
        fit_correction(np.full((24, 3), 1.0), REFERENCE)
    with pytest.raises(ColourCalibrationError, match="unknown model"):
        fit_correction(observed, REFERENCE, model="poly")
    with pytest.raises(ColourCalibrationError, match=r"\(N,3\)"):
        fit_correction(observed[:, :2], REFERENCE)


def test_correction_apply_and_delta_e():
    correction = ColourCorrection(matrix=2.0 * np.eye(3), offset=np.array([0.0, 0.1, -0.1]), rms=0.0,
                                  model="affine3x3")
    out = correction.apply(np.array([[0.2, 0.3, 0.6], [0.01, 0.02, 0.03]]))
    assert np.allclose(out, [[0.4, 0.7, 1.0], [0.02, 0.14, 0.0]])
    with pytest.raises(ColourCalibrationError, match="linear RGB"):
        correction.apply(np.zeros((4, 2)))
    assert np.allclose(delta_e(REFERENCE, REFERENCE), 0.0)
    shifted = delta_e(REFERENCE, REFERENCE * 1.1)
    assert shifted.shape == (24,) and np.all(shifted > 0.5) and np.all(shifted < 10.0)
    with pytest.raises(ColourCalibrationError, match="one shape"):
        delta_e(REFERENCE, REFERENCE[:3])
