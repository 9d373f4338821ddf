"""The `calibrate` step of the DAG: a subject's ingested ChArUco captures -> cameras.json and its exports.

Per subject it reads calibration/captures/charuco/<serial>/<frame:05d>.png (8-bit sRGB, frame = board
pose) for every camera of the subject's rig.json and writes
- calibration/cameras.json (schemas/cameras.v1.json);
- export/colmap/sparse/0/{cameras,images,points3D}.bin and export/colmap/text/*.txt (one image per camera;
  points3D the board corners seen by two or more cameras, with their tracks);
- export/nersemble/camera_params.json (one shared pinhole K) and resample.json (the remap of each camera to it);
- export/transforms/transforms_train.json (every camera, timestep 0: the intrinsics and OpenGL
  camera_to_world that per-sequence exports repeat for each frame);
- reports/calibrate/<subject>.calibration.json (the CalibrationReport), .corners.npz (the corners the
  fit kept, with their residuals) and two pictures, .residual_histograms.png and .camera_frustums.png.
A camera with too few usable views, one never seen with the others, or a board config that does not
match the filmed board fails the item with an error naming the camera(s).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from capture.calibration.config import CalibrationConfig
from capture.calibration.errors import CalibrationError
from capture.ingest.source import tracking_supplied
from gsdata.layout import Layout
from gsdata.media.image import write_png
from gsdata.registry import Stage
from gsdata.rig import read_rig
from gsdata.step import Item, RunContext, Step

if TYPE_CHECKING:
    import numpy as np

    from capture.calibration.calibrate import UsedCorners

PICTURES = ("residual_histograms", "camera_frustums")


def report_file(layout: Layout, subject: str) -> Path:
    """The calibration report JSON of a subject."""
    return layout.report(Calibrate.name, subject, suffix=".calibration.json")


def corners_file(layout: Layout, subject: str) -> Path:
    """The corners the subject's calibration kept: serial, frame, corner_id, detected_px, residual_px."""
    return layout.report(Calibrate.name, subject, suffix=".corners.npz")


def picture_file(layout: Layout, subject: str, name: str) -> Path:
    return layout.report(Calibrate.name, subject, suffix=f".{name}.png")


def read_charuco_images(layout: Layout, subject: str, serials: list[str]) -> dict[str, list[np.ndarray | None]]:
    """serial -> RGB uint8 image per board pose frame (None where the camera has no image of that frame).

    Every camera's list has the same length: one more than the highest frame index any camera has.
    """
    import cv2
    root = layout.capture_dir(subject, "charuco")
    found: dict[str, dict[int, Path]] = {}
    for serial in serials:
        folder = root / serial
        frames: dict[int, Path] = {}
        for path in sorted(folder.glob("*.png")) if folder.is_dir() else []:
            if not path.stem.isdigit():
                raise CalibrationError(f"{path}: camera {serial}: expected ChArUco captures named <frame:05d>.png")
            frames[int(path.stem)] = path
        found[serial] = frames
    n_frames = 1 + max((f for frames in found.values() for f in frames), default=-1)
    images: dict[str, list[np.ndarray | None]] = {}
    for serial, frames in found.items():
        images[serial] = [None] * n_frames
        for frame, path in frames.items():
            bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if bgr is None:
                raise CalibrationError(f"{path}: camera {serial}, board frame {frame}: not a readable PNG")
            images[serial][frame] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    return images


def _write_corners(path: Path, corners: Mapping[str, UsedCorners]) -> None:
    import numpy as np
    serials = [np.full(len(c.ids), s) for s, c in corners.items()]
    with path.open("wb") as handle:
        np.savez_compressed(handle, serial=np.concatenate(serials).astype(str),
                            frame=np.concatenate([c.frames for c in corners.values()]).astype(np.int32),
                            corner_id=np.concatenate([c.ids for c in corners.values()]).astype(np.int32),
                            detected_px=np.concatenate([c.detected_px for c in corners.values()]),
                            residual_px=np.concatenate([c.residuals_px for c in corners.values()]))


class Calibrate(Step):
    name = "calibrate"
    help = "ChArUco multi-camera calibration (intrinsics, distortion, poses in metres) and its exports"
    version = "4"
    """Bump when this step's outputs change for the same inputs and params."""
    axes = ("subject",)
    config = CalibrationConfig
    after = ("ingest-captures",)

    def items(self, layout: Layout, params: CalibrationConfig) -> Iterator[Item]:
        # a subject whose tracking came with its recording (the speech rig) films no board and needs no cameras
        for subject in layout.subjects():
            if layout.rig_file(subject).exists() and not tracking_supplied(layout, subject):
                yield Item(subject=subject)

    def inputs(self, layout: Layout, item: Item, params: CalibrationConfig) -> list[Path]:
        return [layout.rig_file(item.subject), layout.capture_dir(item.subject, "charuco")]

    def outputs(self, layout: Layout, item: Item, params: CalibrationConfig) -> list[Path]:
        s = item.subject
        return [layout.cameras_file(s), layout.export_dir(s, "colmap"), layout.export_dir(s, "nersemble"),
                layout.export_dir(s, "transforms"), report_file(layout, s), corners_file(layout, s),
                *(picture_file(layout, s, name) for name in PICTURES)]

    def run(self, ctx: RunContext) -> None:
        from capture.calibration.calibrate import calibrate
        from capture.calibration.pictures import frustum_views, residual_histograms

        layout, subject, config = ctx.layout, ctx.item.subject, ctx.params
        serials = read_rig(layout.rig_file(subject)).serials
        calibration = calibrate(read_charuco_images(layout, subject, serials), config=config)
        calibration.write_cameras_json(ctx.out(layout.cameras_file(subject)))
        binary, text = layout.colmap_export(subject)
        calibration.write_colmap(ctx.out(binary), binary=True)
        calibration.write_colmap(ctx.out(text), binary=False)
        calibration.write_nersemble(ctx.out(layout.nersemble_camera_params(subject)))
        calibration.write_transforms(ctx.out(layout.export_dir(subject, "transforms")))
        calibration.report.write(ctx.out(report_file(layout, subject)))
        _write_corners(ctx.out(corners_file(layout, subject)), calibration.corners)
        pictures = {"residual_histograms": residual_histograms(calibration),
                    "camera_frustums": frustum_views(calibration)}
        for name, bgr in pictures.items():
            write_png(ctx.out(picture_file(layout, subject, name)), bgr[..., ::-1])
        report = calibration.report
        worst = max(report.cameras, key=lambda c: c.rms_px)
        warnings = [f"camera {c.serial}: no held-out board view to validate it" for c in report.held_out.cameras
                    if c.views == 0]
        ctx.report(metrics={"cameras": len(calibration.cameras), "reproj_rms_px": report.rms_px,
                            "noise_estimate_px": report.noise_estimate_px, "held_out_rms_px": report.held_out.rms_px,
                            "worst_camera_rms_px": worst.rms_px, "board_frames_used": len(report.frames_used),
                            "corners_used": sum(c.corners_used for c in report.cameras),
                            "corners_rejected": sum(c.corners_rejected for c in report.cameras)},
                   warnings=warnings, pictures=[picture_file(layout, subject, name) for name in PICTURES],
                   details={"worst_camera": worst.serial, "reference_frame": report.reference_frame})


STEPS = (Calibrate(),)

STAGE = Stage(description="ChArUco multi-camera calibration of each subject's session: per-camera "
              "intrinsics and distortion, a pose graph, then a robust bundle adjustment of all cameras and board "
              "poses (metres), validated on held-out board poses; writes calibration/cameras.json, COLMAP "
              "(binary and text), NeRSemble and GaussianAvatars exports, a report and pictures.",
              config=CalibrationConfig, steps=STEPS)
