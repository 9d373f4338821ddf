"""The calibration's cameras.json (schema ``cameras``): every camera's K, lens and OpenCV world_2_cam."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from gsdata import schema
from gsdata.geometry.camera import CalibratedCamera, opencv_pose
from gsdata.geometry.lens import DistortionModel
from gsdata.layout import Layout


class CamerasFileError(ValueError):
    """A cameras.json that cannot be read back into cameras, or lacks a camera that is needed; the message
    names the file and the camera."""


def write_cameras_json(path: Path, cameras: Mapping[str, CalibratedCamera],
                       rms_px: Mapping[str, float] | None = None) -> None:
    """Our cameras.json (schemas/cameras.v1.json): K, distortion, OpenCV world_2_cam in metres."""
    body = {"units": "m", "convention": "opencv", "direction": "world_2_cam", "cameras": {}}
    for serial, camera in cameras.items():
        entry = {"width": camera.width, "height": camera.height, "K": camera.K.tolist(),
                 "distortion": {"model": camera.model.value, "coeffs": camera.written_coeffs()},
                 "world_2_cam": camera.world_2_cam.matrix.tolist()}
        if rms_px is not None and serial in rms_px and math.isfinite(rms_px[serial]):
            entry["rms_px"] = float(rms_px[serial])
        body["cameras"][serial] = entry
    schema.write(Path(path), "cameras", body)


def read_cameras_json(path: Path) -> dict[str, CalibratedCamera]:
    """Read and validate a cameras.json back into CalibratedCameras."""
    doc = schema.read(Path(path), "cameras")
    cameras = {}
    for serial, entry in doc["cameras"].items():
        try:
            model = DistortionModel(entry["distortion"]["model"])
        except ValueError as error:
            raise CamerasFileError(f"{path}: camera {serial}: distortion model {entry['distortion']['model']!r} "
                              f"is not one calibration reads") from error
        coeffs = entry["distortion"]["coeffs"]
        if len(coeffs) != len(model.written()):
            raise CamerasFileError(f"{path}: camera {serial}: {model.value} needs {len(model.written())} coefficients, "
                              f"got {len(coeffs)}")
        dist = np.zeros(model.n_coeffs)
        dist[list(model.written())] = coeffs
        cameras[serial] = CalibratedCamera(width=entry["width"], height=entry["height"], K=np.array(entry["K"]),
                                           dist=dist, world_2_cam=opencv_pose(np.array(entry["world_2_cam"])),
                                           model=model)
    return cameras


def cameras_in_order(cameras: Mapping[str, CalibratedCamera], serials: Sequence[str],
                     where: str) -> list[CalibratedCamera]:
    """The calibrated cameras of `serials`, in that order, or a clear error naming those missing."""
    missing = [s for s in serials if s not in cameras]
    if missing:
        raise CamerasFileError(f"{where}: no calibration for camera(s) {', '.join(missing)}")
    return [cameras[s] for s in serials]


def subject_cameras_in_order(layout: Layout, subject: str, serials: Sequence[str]) -> list[CalibratedCamera]:
    """The subject's calibrated cameras of `serials` (its cameras.json), in that order."""
    path = layout.cameras_file(subject)
    return cameras_in_order(read_cameras_json(path), serials, str(path))
