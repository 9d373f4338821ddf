"""Pictures of a calibration, drawn with OpenCV into PNG: residual histograms and camera frustums."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from capture.calibration.calibrate import Calibration
from gsdata.media.image import write_png

_PANEL = (220, 320)
_BINS = 30
_WHITE, _BLACK, _BLUE, _RED, _GREY = (255, 255, 255), (0, 0, 0), (200, 90, 30), (40, 40, 220), (160, 160, 160)


def histogram_panel(norms: np.ndarray, title: str, max_px: float) -> np.ndarray:
    """One histogram of error norms (N,) over [0, max_px] as a (220, 320, 3) uint8 BGR image."""
    height, width = _PANEL
    panel = np.full((height, width, 3), 255, np.uint8)
    counts, _ = np.histogram(np.clip(norms, 0.0, max_px), bins=_BINS, range=(0.0, max_px))
    left, bottom, top = 30, height - 30, 30
    bar = (width - left - 10) / _BINS
    peak = max(1, counts.max())
    for i, count in enumerate(counts):
        x0 = int(left + i * bar)
        y0 = int(bottom - (bottom - top) * count / peak)
        cv2.rectangle(panel, (x0, y0), (int(x0 + bar) - 1, bottom), _BLUE, -1)
    cv2.line(panel, (left, bottom), (width - 10, bottom), _BLACK, 1)
    cv2.putText(panel, title, (5, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, _BLACK, 1, cv2.LINE_AA)
    cv2.putText(panel, "0", (left - 4, bottom + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.4, _BLACK, 1, cv2.LINE_AA)
    cv2.putText(panel, f"{max_px:.2f} px", (width - 70, bottom + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.4, _BLACK, 1,
                cv2.LINE_AA)
    return panel


def residual_histograms(calibration: Calibration) -> np.ndarray:
    """A grid of per-camera reprojection error histograms, (rows*220, 4*320, 3) uint8 BGR."""
    norms = {s: np.linalg.norm(c.residuals_px, axis=1) for s, c in calibration.corners.items()}
    max_px = max(0.1, float(np.percentile(np.concatenate(list(norms.values())), 99.5)))
    panels = []
    for report in calibration.report.cameras:
        title = f"{report.serial}  RMS {report.rms_px:.3f} px  n={report.corners_used}"
        panels.append(histogram_panel(norms[report.serial], title, max_px))
    columns = min(4, len(panels))
    while len(panels) % columns:
        panels.append(np.full_like(panels[0], 255))
    rows = [np.hstack(panels[i:i + columns]) for i in range(0, len(panels), columns)]
    return np.vstack(rows)


def _frustum_world(calibration: Calibration, serial: str, depth_m: float) -> np.ndarray:
    """Camera centre and the four image corners at ``depth_m``, (5,3) world points."""
    camera = calibration.cameras[serial]
    corners_px = np.array([[0, 0], [camera.width - 1, 0], [camera.width - 1, camera.height - 1],
                           [0, camera.height - 1]], dtype=np.float64)
    rays = np.column_stack([corners_px, np.ones(4)]) @ np.linalg.inv(camera.K).T
    cam_points = np.vstack([np.zeros(3), rays * depth_m])
    return camera.world_2_cam.inverse().apply(cam_points)


def frustum_views(calibration: Calibration, size_px: int = 420) -> np.ndarray:
    """Top (x-z), front (x-y) and side (z-y) orthographic views of the camera frustums, the board
    corners of every fitted frame and the world origin (the head on the synthetic rig), (size, 3*size, 3) BGR."""
    corners = calibration.board.corners()
    boards = np.vstack([corners @ m[:3, :3].T + m[:3, 3] for m in calibration.world_from_board.values()])
    centres = np.array([c.centre for c in calibration.cameras.values()])
    depth = 0.25 * float(np.median(np.linalg.norm(centres, axis=1)))
    frustums = {s: _frustum_world(calibration, s, depth) for s in calibration.cameras}
    everything = np.vstack([boards, *frustums.values(), np.zeros((1, 3))])
    views = []
    for name, (a, b), flip in (("top x-z", (0, 2), (1, -1)), ("front x-y", (0, 1), (1, -1)),
                               ("side z-y", (2, 1), (1, -1))):
        panel = np.full((size_px, size_px, 3), 255, np.uint8)
        coords = everything[:, [a, b]] * flip
        low, high = coords.min(axis=0), coords.max(axis=0)
        scale = 0.85 * size_px / max(float(np.max(high - low)), 1e-6)
        middle = (low + high) / 2

        def to_px(points: np.ndarray) -> np.ndarray:
            return np.round((points[:, [a, b]] * flip - middle) * scale + size_px / 2).astype(int)

        for point in to_px(boards):
            cv2.circle(panel, tuple(point), 1, _GREY, -1)
        for frustum in frustums.values():
            px = to_px(frustum)
            for i in range(1, 5):
                cv2.line(panel, tuple(px[0]), tuple(px[i]), _BLUE, 1, cv2.LINE_AA)
                cv2.line(panel, tuple(px[i]), tuple(px[1 + i % 4]), _BLUE, 1, cv2.LINE_AA)
        cv2.drawMarker(panel, tuple(to_px(np.zeros((1, 3)))[0]), _RED, cv2.MARKER_CROSS, 12, 2)
        cv2.putText(panel, name, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, _BLACK, 1, cv2.LINE_AA)
        cv2.rectangle(panel, (0, 0), (size_px - 1, size_px - 1), _GREY, 1)
        views.append(panel)
    return np.hstack(views)


def write_pictures(calibration: Calibration, folder: Path) -> list[Path]:
    """residual_histograms.png and camera_frustums.png in ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, image in (("residual_histograms.png", residual_histograms(calibration)),
                        ("camera_frustums.png", frustum_views(calibration))):
        path = folder / name
        write_png(path, image[..., ::-1])
        written.append(path)
    return written
