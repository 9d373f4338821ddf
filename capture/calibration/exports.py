"""Exports of calibrated cameras: cameras.json, a COLMAP model, NeRSemble camera_params.json, and
GaussianAvatars / VHAP transforms. Each has a reader (or, for COLMAP, pycolmap reads it) for round trips.

Pixel conventions: our K, NeRSemble's intrinsics and OpenCV put integer coordinates at pixel centres.
COLMAP (and nerfstudio-style transforms, whose cx / cy come from COLMAP) put the top-left pixel's
centre at (0.5, 0.5), so their principal point is ours + 0.5.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from gsdata import atomic
from gsdata.geometry.camera import CalibratedCamera, opencv_pose
from gsdata.geometry.pose import Convention, Direction, Pose

COLMAP_PIXEL_OFFSET = 0.5
# COLMAP camera model ids (colmap/src/colmap/sensor/models.h).
COLMAP_MODELS = {"PINHOLE": 1, "OPENCV": 4, "FULL_OPENCV": 6}


class ExportError(ValueError):
    """An export cannot represent the cameras, or a file read back is not what was written."""


def _colmap_camera(camera: CalibratedCamera) -> tuple[str, list[float]]:
    """COLMAP model name and parameters; principal point shifted to COLMAP's pixel convention."""
    fx, fy = camera.K[0, 0], camera.K[1, 1]
    cx, cy = camera.K[0, 2] + COLMAP_PIXEL_OFFSET, camera.K[1, 2] + COLMAP_PIXEL_OFFSET
    if abs(camera.K[0, 1]) > 1e-9:
        raise ExportError(f"COLMAP export: camera has skew {camera.K[0, 1]}, which COLMAP cannot represent")
    d = np.zeros(8)
    d[: len(camera.dist)] = camera.dist
    if not np.any(d):
        return "PINHOLE", [fx, fy, cx, cy]
    if not np.any(d[4:]):
        return "OPENCV", [fx, fy, cx, cy, *d[:4]]
    # FULL_OPENCV orders k1, k2, p1, p2, k3, k4, k5, k6 like OpenCV.
    return "FULL_OPENCV", [fx, fy, cx, cy, *d]


def _image_name(serial: str) -> str:
    return f"{serial}.png"


def write_colmap(folder: Path, cameras: Mapping[str, CalibratedCamera], binary: bool = True) -> None:
    """A COLMAP sparse model (cameras, images, empty points3D) in ``folder``, text or binary.

    One image per camera, named <serial>.png, camera_id = image_id = position + 1. COLMAP's images hold
    cam_from_world (OpenCV axes) as qvec (w, x, y, z) and tvec; the classic three-file layout is used,
    which COLMAP 3.x and 4.x (and pycolmap) read, the latter giving each camera a trivial rig.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for index, (serial, camera) in enumerate(cameras.items(), start=1):
        model, params = _colmap_camera(camera)
        pose = camera.world_2_cam
        rows.append((index, serial, camera, model, params, pose.qvec, pose.translation))
    if binary:
        cameras_bin = struct.pack("<Q", len(rows))
        images_bin = struct.pack("<Q", len(rows))
        for index, serial, camera, model, params, qvec, tvec in rows:
            cameras_bin += struct.pack("<iiQQ", index, COLMAP_MODELS[model], camera.width, camera.height)
            cameras_bin += struct.pack(f"<{len(params)}d", *params)
            images_bin += struct.pack("<i4d3di", index, *qvec, *tvec, index)
            images_bin += _image_name(serial).encode("utf-8") + b"\0" + struct.pack("<Q", 0)
        atomic.write_bytes(folder / "cameras.bin", cameras_bin)
        atomic.write_bytes(folder / "images.bin", images_bin)
        atomic.write_bytes(folder / "points3D.bin", struct.pack("<Q", 0))
        return
    camera_lines = ["# Camera list with one line of data per camera:",
                    "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]", f"# Number of cameras: {len(rows)}"]
    image_lines = ["# Image list with two lines of data per image:",
                   "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
                   "#   POINTS2D[] as (X, Y, POINT3D_ID)", f"# Number of images: {len(rows)}"]
    for index, serial, camera, model, params, qvec, tvec in rows:
        camera_lines.append(" ".join([str(index), model, str(camera.width), str(camera.height),
                                      *(repr(float(p)) for p in params)]))
        image_lines.append(" ".join([str(index), *(repr(float(q)) for q in qvec), *(repr(float(t)) for t in tvec),
                                     str(index), _image_name(serial)]))
        image_lines.append("")
    atomic.write_text(folder / "cameras.txt", "\n".join(camera_lines) + "\n")
    atomic.write_text(folder / "images.txt", "\n".join(image_lines) + "\n")
    atomic.write_text(folder / "points3D.txt", "# 3D point list\n# Number of points: 0\n")


def write_nersemble(path: Path, cameras: Mapping[str, CalibratedCamera]) -> None:
    """NeRSemble calibration/camera_params.json: {"world_2_cam": {serial: 4x4 OpenCV}, "intrinsics": 3x3}.

    NeRSemble shares one K across cameras. When every camera has the same K (to 1e-9) "intrinsics" is that
    3x3; otherwise it is {serial: 3x3}, so a reader that expects one matrix fails loudly instead of using
    the wrong one. Distortion, which NeRSemble's undistorted images do not need, goes to "distortion"
    {serial: OpenCV (k1, k2, p1, p2, k3[, k4, k5, k6])}.
    """
    Ks = [camera.K for camera in cameras.values()]
    shared = all(np.allclose(K, Ks[0], rtol=0.0, atol=1e-9) for K in Ks)
    doc = {"world_2_cam": {s: c.world_2_cam.matrix.tolist() for s, c in cameras.items()},
           "intrinsics": Ks[0].tolist() if shared else {s: c.K.tolist() for s, c in cameras.items()},
           "distortion": {s: c.dist.tolist() for s, c in cameras.items()}}
    atomic.write_text(Path(path), json.dumps(doc, indent=2) + "\n")


def read_nersemble(path: Path) -> tuple[dict[str, Pose], dict[str, np.ndarray]]:
    """camera_params.json -> (serial -> OpenCV world_2_cam Pose, serial -> K (3,3))."""
    doc = json.loads(Path(path).read_text())
    for key in ("world_2_cam", "intrinsics"):
        if key not in doc:
            raise ExportError(f"{path}: missing {key!r}")
    poses = {s: opencv_pose(np.array(m)) for s, m in doc["world_2_cam"].items()}
    intrinsics = doc["intrinsics"]
    Ks = ({s: np.array(intrinsics[s]) for s in poses} if isinstance(intrinsics, dict)
          else dict.fromkeys(poses, np.array(intrinsics)))
    return poses, Ks


def transform_entry(camera: CalibratedCamera, camera_index: int) -> dict[str, float | int | list]:
    """The per-camera keys of a GaussianAvatars / VHAP transforms frame (OpenGL camera_to_world)."""
    c2w = camera.world_2_cam.to(Convention.OPENGL).as_cam_2_world()
    fx, fy = camera.K[0, 0], camera.K[1, 1]
    return {"transform_matrix": c2w.matrix.tolist(),
            "camera_angle_x": 2.0 * math.atan(camera.width / (2.0 * fx)),
            "camera_angle_y": 2.0 * math.atan(camera.height / (2.0 * fy)),
            "fl_x": float(fx), "fl_y": float(fy),
            "cx": float(camera.K[0, 2] + COLMAP_PIXEL_OFFSET), "cy": float(camera.K[1, 2] + COLMAP_PIXEL_OFFSET),
            "w": camera.width, "h": camera.height, "camera_index": camera_index}


def write_transforms(folder: Path, cameras: Mapping[str, CalibratedCamera],
                     splits: Mapping[str, Sequence[str]] | None = None,
                     timesteps: Sequence[int] = (0,)) -> list[Path]:
    """transforms_<split>.json per split (default: one "train" split of every camera), GaussianAvatars layout.

    A frame per (timestep, camera) with file_path images/{t:05d}_{c:02d}.png, fg_mask_path
    fg_masks/{t:05d}_{c:02d}.png, flame_param_path flame_param/{t:05d}.npz and :func:`transform_entry`'s
    keys; camera_index c is the camera's position in ``cameras``, and "camera_serials" lists them in that
    order. The intrinsics are a pinhole's: images written beside must be undistorted with the same K.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    serials = list(cameras)
    splits = {"train": serials} if splits is None else splits
    written = []
    for split, members in splits.items():
        unknown = [s for s in members if s not in cameras]
        if unknown:
            raise ExportError(f"transforms_{split}.json: camera(s) {', '.join(unknown)} not calibrated")
        frames = []
        for t in timesteps:
            for serial in members:
                c = serials.index(serial)
                frames.append({"file_path": f"images/{t:05d}_{c:02d}.png",
                               "fg_mask_path": f"fg_masks/{t:05d}_{c:02d}.png",
                               "flame_param_path": f"flame_param/{t:05d}.npz", "timestep_index": int(t),
                               **transform_entry(cameras[serial], c)})
        path = folder / f"transforms_{split}.json"
        atomic.write_text(path, json.dumps({"camera_serials": serials, "frames": frames}, indent=2) + "\n")
        written.append(path)
    return written


def read_transforms_world_2_cam(path: Path) -> dict[str, Pose]:
    """serial -> OpenCV world_2_cam from a transforms file's OpenGL camera_to_world matrices."""
    doc = json.loads(Path(path).read_text())
    serials = doc["camera_serials"]
    out = {}
    for frame in doc["frames"]:
        c2w = Pose(np.array(frame["transform_matrix"]), Convention.OPENGL, Direction.CAM_2_WORLD)
        out[serials[frame["camera_index"]]] = c2w.to(Convention.OPENCV).as_world_2_cam()
    return out

