"""ChArUco corner detection (OpenCV >= 4.7 CharucoDetector) in linear or 8-bit images.

The detector finds the markers and the corners; :mod:`capture.calibration.refine` then moves each corner to
where a model of its two edges puts it (``refine=True``, the default of CalibrationConfig).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from capture.calibration.board import Board
from capture.calibration.errors import CalibrationError
from capture.calibration.refine import linear_gray, refine_corners

Image = np.ndarray


@dataclass(frozen=True)
class Detection:
    """The board corners one camera found in one board pose frame."""

    serial: str
    frame: int
    """Index of the board pose (the position of the image in the camera's list)."""
    ids: np.ndarray
    """(K,) int32 corner ids, ascending."""
    corners_px: np.ndarray
    """(K,2) float64 distorted pixel positions, OpenCV convention (integer = pixel centre)."""


@dataclass(frozen=True)
class CameraDetections:
    """Everything found in one camera's board images."""

    serial: str
    width: int
    height: int
    detections: tuple[Detection, ...]
    """Views with at least the minimum corner count, in frame order."""
    images: int
    """Images given (not None)."""
    markers_seen: int
    """ArUco markers found over all images; markers without corners point at a wrong board config."""
    corners_found: int = 0
    """Corners of the kept views."""
    corners_refined: int = 0
    """Of those, the corners whose edge-model fit was kept (the others keep the detector's position)."""


def to_gray8(image: Image, where: str) -> np.ndarray:
    """A detector input (H,W) uint8 from linear float RGB / grey in [0, 1] or 8-bit sRGB RGB / grey.

    Linear images are sRGB-encoded first: the detector's thresholds are tuned for display-referred images.
    """
    array = np.asarray(image)
    if array.ndim not in (2, 3) or (array.ndim == 3 and array.shape[2] not in (1, 3)):
        raise CalibrationError(f"{where}: expected an (H, W) or (H, W, 3) image, got shape {array.shape}")
    if array.dtype == np.uint8:
        encoded = array
    elif np.issubdtype(array.dtype, np.floating):
        x = np.clip(np.nan_to_num(array.astype(np.float32)), 0.0, 1.0)
        srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
        encoded = np.round(srgb * 255.0).astype(np.uint8)
    else:
        raise CalibrationError(f"{where}: expected uint8 (sRGB) or float (linear) pixels, got {array.dtype}")
    if encoded.ndim == 3 and encoded.shape[2] == 3:
        return cv2.cvtColor(np.ascontiguousarray(encoded), cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(encoded.reshape(encoded.shape[:2]))


def detect_view(gray: np.ndarray, detector: cv2.aruco.CharucoDetector) -> tuple[np.ndarray, np.ndarray, int]:
    """Corner ids (K,) int32 ascending, corners (K,2) float64 and the marker count of one (H,W) uint8 image."""
    corners, ids, _, marker_ids = detector.detectBoard(gray)
    markers = 0 if marker_ids is None else len(marker_ids)
    if ids is None or len(ids) == 0:
        return np.zeros(0, np.int32), np.zeros((0, 2)), markers
    ids = ids.reshape(-1).astype(np.int32)
    order = np.argsort(ids)
    return ids[order], corners.reshape(-1, 2).astype(np.float64)[order], markers


def detect_camera(serial: str, images: Sequence[Image | None], board: Board, min_corners: int,
                  refine: bool = True) -> CameraDetections:
    """Detect the board in every given image of one camera (None marks a frame the camera did not record)."""
    detector = cv2.aruco.CharucoDetector(board.cv_board())
    size: tuple[int, int] | None = None
    found, given, markers, n_refined = [], 0, 0, 0
    for frame, image in enumerate(images):
        if image is None:
            continue
        where = f"camera {serial}, board frame {frame}"
        gray = to_gray8(image, where)
        if size is None:
            size = gray.shape[1], gray.shape[0]
        elif (gray.shape[1], gray.shape[0]) != size:
            raise CalibrationError(f"{where}: image is {gray.shape[1]}x{gray.shape[0]}, the camera's earlier "
                                   f"images are {size[0]}x{size[1]}")
        given += 1
        ids, corners, n_markers = detect_view(gray, detector)
        markers += n_markers
        if len(ids) >= min_corners:
            if refine:
                refined = refine_corners(linear_gray(image), board, ids, corners)
                corners, n_refined = refined.corners_px, n_refined + int(refined.refined.sum())
            found.append(Detection(serial=serial, frame=frame, ids=ids, corners_px=corners))
    if size is None:
        raise CalibrationError(f"camera {serial}: no board images given")
    return CameraDetections(serial=serial, width=size[0], height=size[1], detections=tuple(found),
                            images=given, markers_seen=markers, corners_found=sum(len(d.ids) for d in found),
                            corners_refined=n_refined)


def detect_all(images: Mapping[str, Sequence[Image | None]], board: Board,
               min_corners: int, refine: bool = True) -> dict[str, CameraDetections]:
    """Detect the board in every camera's images: serial -> CameraDetections, in the mapping's order."""
    return {serial: detect_camera(serial, frames, board, min_corners, refine) for serial, frames in images.items()}
