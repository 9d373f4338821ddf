"""ChArUco multi-camera calibration: detection, intrinsics, pose graph, bundle adjustment, exports.

Entry point: :func:`capture.calibration.calibrate.calibrate` (images per camera serial and board
frame -> :class:`Calibration`); the submodule shares the function's name, so import it from there.
Names are imported on first use: the DAG imports this package to plan, and planning must not
pay for scipy and OpenCV.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "Board": "board", "BoardLike": "board",
    "Calibration": "calibrate",
    "CalibrationConfig": "config",
    "BoardConfigError": "errors", "CalibrationError": "errors", "DisconnectedCameraError": "errors",
    "TooFewDetectionsError": "errors",
    "write_colmap": "exports", "write_nersemble": "exports",
    "write_transforms": "exports",
    "write_pictures": "pictures",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'capture.calibration' has no attribute {name!r}")
    return getattr(importlib.import_module(f"capture.calibration.{_WHERE[name]}"), name)
