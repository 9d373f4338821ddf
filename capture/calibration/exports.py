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

from capture.calibration.points import TrackedPoints
from gsdata import atomic
from gsdata.geometry.camera import CalibratedCamera, opencv_pose
from gsdata.geometry.pose import Convention, Direction, Pose

COLMAP_PIXEL_OFFSET = 0.5
# COLMAP camera model ids (colmap/src/colmap/sensor/models.h).
COLMAP_MODELS = {"PINHOLE": 1, "OPENCV": 4, "FULL_OPENCV": 6}
POINT_RGB = (128, 128, 128)
"""Colour of the board-corner points (a corner is where black and white squares meet)."""
NERSEMBLE_RESAMPLE = "resample.json"
"""Beside camera_params.json: what turns each lens image into one that its shared intrinsics describe."""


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


def _colmap_tracks(serials: Sequence[str], points: TrackedPoints) -> list[list[tuple[int, int]]]:
    """Per point, its (image_id, point2D_idx) observations; image_id = position of the serial + 1."""
    tracks: list[list[tuple[int, int]]] = [[] for _ in range(len(points.xyz))]
    for image_id, serial in enumerate(serials, start=1):
        observed = points.images.get(serial)
        for idx, point in enumerate(observed.point_index.tolist() if observed is not None else []):
            if point >= 0:
                tracks[point].append((image_id, idx))
    return tracks


def _points2d(serial: str, points: TrackedPoints | None) -> list[tuple[float, float, int]]:
    """An image's POINTS2D: (x, y) in COLMAP's pixel convention and POINT3D_ID (point row + 1, or -1)."""
    observed = None if points is None else points.images.get(serial)
    if observed is None:
        return []
    xy = observed.pixels + COLMAP_PIXEL_OFFSET
    return [(float(x), float(y), p + 1 if p >= 0 else -1) for (x, y), p in zip(xy, observed.point_index.tolist(),
                                                                                  strict=True)]


def write_colmap(folder: Path, cameras: Mapping[str, CalibratedCamera], binary: bool = True,
                 points: TrackedPoints | None = None) -> None:
    """A COLMAP sparse model (cameras, images, points3D) in ``folder``, text or binary.

    One image per camera, named <serial>.png, camera_id = image_id = position + 1. COLMAP's images hold
    cam_from_world (OpenCV axes) as qvec (w, x, y, z) and tvec; the classic three-file layout is used,
    which COLMAP 3.x and 4.x (and pycolmap) read, the latter giving each camera a trivial rig. ``points``
    (point3D_id = row + 1, grey) fill points3D and each image's POINTS2D with their tracks; without them
    points3D is empty.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for index, (serial, camera) in enumerate(cameras.items(), start=1):
        model, params = _colmap_camera(camera)
        pose = camera.world_2_cam
        rows.append((index, serial, camera, model, params, pose.qvec, pose.translation, _points2d(serial, points)))
    tracks = _colmap_tracks(list(cameras), points) if points is not None else []
    xyz = points.xyz if points is not None else np.zeros((0, 3))
    errors = points.error_px if points is not None else np.zeros(0)
    if binary:
        cameras_bin = struct.pack("<Q", len(rows))
        images_bin = struct.pack("<Q", len(rows))
        for index, serial, camera, model, params, qvec, tvec, points2d in rows:
            cameras_bin += struct.pack("<iiQQ", index, COLMAP_MODELS[model], camera.width, camera.height)
            cameras_bin += struct.pack(f"<{len(params)}d", *params)
            images_bin += struct.pack("<i4d3di", index, *qvec, *tvec, index)
            images_bin += _image_name(serial).encode("utf-8") + b"\0" + struct.pack("<Q", len(points2d))
            images_bin += b"".join(struct.pack("<ddq", *p) for p in points2d)
        points_bin = [struct.pack("<Q", len(xyz))]
        for p, (point, error, track) in enumerate(zip(xyz, errors, tracks, strict=True), start=1):
            points_bin.append(struct.pack("<Q3d3BdQ", p, *point, *POINT_RGB, float(error), len(track)))
            points_bin.append(b"".join(struct.pack("<ii", *element) for element in track))
        atomic.write_bytes(folder / "cameras.bin", cameras_bin)
        atomic.write_bytes(folder / "images.bin", images_bin)
        atomic.write_bytes(folder / "points3D.bin", b"".join(points_bin))
        return
    camera_lines = ["# Camera list with one line of data per camera:",
                    "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]", f"# Number of cameras: {len(rows)}"]
    image_lines = ["# Image list with two lines of data per image:",
                   "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
                   "#   POINTS2D[] as (X, Y, POINT3D_ID)", f"# Number of images: {len(rows)}"]
    for index, serial, camera, model, params, qvec, tvec, points2d in rows:
        camera_lines.append(" ".join([str(index), model, str(camera.width), str(camera.height),
                                      *(repr(float(p)) for p in params)]))
        image_lines.append(" ".join([str(index), *(repr(float(q)) for q in qvec), *(repr(float(t)) for t in tvec),
                                     str(index), _image_name(serial)]))
        image_lines.append(" ".join(f"{x!r} {y!r} {p}" for x, y, p in points2d))
    point_lines = ["# 3D point list with one line of data per point:",
                   "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
                   f"# Number of points: {len(xyz)}"]
    for p, (point, error, track) in enumerate(zip(xyz, errors, tracks, strict=True), start=1):
        point_lines.append(" ".join([str(p), *(repr(float(v)) for v in point), *map(str, POINT_RGB),
                                     repr(float(error)), *(f"{i} {j}" for i, j in track)]))
    atomic.write_text(folder / "cameras.txt", "\n".join(camera_lines) + "\n")
    atomic.write_text(folder / "images.txt", "\n".join(image_lines) + "\n")
    atomic.write_text(folder / "points3D.txt", "\n".join(point_lines) + "\n")


def write_nersemble(path: Path, cameras: Mapping[str, CalibratedCamera]) -> None:
    """NeRSemble calibration/camera_params.json: {"world_2_cam": {serial: 4x4 OpenCV}, "intrinsics": 3x3}.

    NeRSemble's reader (nersemble-data ``load_camera_calibration``) builds one dreifus ``Intrinsics`` from
    "intrinsics" for every camera, so that is :func:`shared_pinhole`'s K, and the images it goes with are
    each camera's lens image resampled to it (:func:`resample_maps`). What the resampling needs from our
    calibration (each camera's own K, distortion and size) goes beside it, in resample.json; cameras.json
    keeps the full per-camera calibration.
    """
    path = Path(path)
    K = shared_pinhole(cameras)
    doc = {"world_2_cam": {s: c.world_2_cam.matrix.tolist() for s, c in cameras.items()}, "intrinsics": K.tolist()}
    atomic.write_text(path, json.dumps(doc, indent=2) + "\n")
    resample = {"target": "intrinsics of camera_params.json (pinhole, integer pixel centres)",
                "remap": "cv2.initUndistortRectifyMap(K, distortion, None, intrinsics, (width, height), "
                         "cv2.CV_32FC1), then cv2.remap(lens_image, map_x, map_y, cv2.INTER_LINEAR)",
                "cameras": {s: {"width": c.width, "height": c.height, "K": c.K.tolist(), "distortion": c.dist.tolist()}
                            for s, c in cameras.items()}}
    atomic.write_text(path.with_name(NERSEMBLE_RESAMPLE), json.dumps(resample, indent=2) + "\n")


def read_nersemble(path: Path) -> tuple[dict[str, Pose], np.ndarray]:
    """camera_params.json -> (serial -> OpenCV world_2_cam Pose, the shared K (3,3))."""
    doc = json.loads(Path(path).read_text())
    for key in ("world_2_cam", "intrinsics"):
        if key not in doc:
            raise ExportError(f"{path}: missing {key!r}")
    poses = {s: opencv_pose(np.array(m)) for s, m in doc["world_2_cam"].items()}
    K = np.asarray(doc["intrinsics"], dtype=np.float64) if isinstance(doc["intrinsics"], list) else None
    if K is None or K.shape != (3, 3):
        raise ExportError(f"{path}: 'intrinsics' must be one 3x3 matrix shared by every camera")
    return poses, K


def pinhole_K(width: int, height: int, focal: float) -> np.ndarray:
    """A pinhole K with one focal length and the principal point at the image centre (integer pixel centres)."""
    return np.array([[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def centred_pinhole(camera: CalibratedCamera) -> CalibratedCamera:
    """The camera GaussianAvatars' reader assumes, for ``camera``'s images resampled by :func:`resample_maps`.

    Same pose and size, no distortion, fx = fy and the principal point at the image centre. The focal length
    is the mean of fx and fy: it keeps the sampling density of the lens image (no zoom, so the head keeps its
    place in the frame up to the principal point's shift, a few pixels), where fx alone would squash y by
    fy / fx. Idempotent.
    """
    focal = float(camera.K[0, 0] + camera.K[1, 1]) / 2.0
    return CalibratedCamera(width=camera.width, height=camera.height, K=pinhole_K(camera.width, camera.height, focal),
                            dist=np.zeros(5), world_2_cam=camera.world_2_cam, model=camera.model)


def shared_pinhole(cameras: Mapping[str, CalibratedCamera]) -> np.ndarray:
    """One pinhole K (3,3) for every camera, as NeRSemble shares it: the mean of the cameras' (fx + fy) / 2,
    principal point at the centre. The cameras must have one image size."""
    sizes = {(c.width, c.height) for c in cameras.values()}
    if len(sizes) != 1:
        raise ExportError(f"NeRSemble export: one intrinsics matrix needs one image size, the cameras have "
                          f"{', '.join(f'{w}x{h}' for w, h in sorted(sizes))}")
    (width, height), = sizes
    focal = float(np.mean([(c.K[0, 0] + c.K[1, 1]) / 2.0 for c in cameras.values()]))
    return pinhole_K(width, height, focal)


def resample_maps(camera: CalibratedCamera, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap tables (H, W) float32 x and y taking ``camera``'s lens image to the undistorted pinhole image
    of the same size and pose with intrinsics ``K``: pixel (u, v) of the result samples the lens image at
    (map_x[v, u], map_y[v, u])."""
    import cv2  # here, not at the top: the evaluators import this module for read_cameras_json alone

    return cv2.initUndistortRectifyMap(camera.K, camera.dist, None, np.asarray(K, np.float64),
                                       (camera.width, camera.height), cv2.CV_32FC1)


def transform_entry(camera: CalibratedCamera, camera_index: int) -> dict[str, float | int | list]:
    """The per-camera keys of a GaussianAvatars / VHAP transforms frame (OpenGL camera_to_world).

    They describe :func:`centred_pinhole` of ``camera``, the camera GaussianAvatars' reader builds from
    transform_matrix and camera_angle_x alone (fovy = focal2fov(fov2focal(fovx, w), h), a symmetric frustum):
    fl_x = fl_y, cx = w / 2 and cy = h / 2 in the +0.5 pixel convention, and camera_angle_y from the same
    focal length. Images written beside must be resampled to it with :func:`resample_maps`.
    """
    pinhole = centred_pinhole(camera)
    c2w = pinhole.world_2_cam.to(Convention.OPENGL).as_cam_2_world()
    focal = float(pinhole.K[0, 0])
    return {"transform_matrix": c2w.matrix.tolist(),
            "camera_angle_x": 2.0 * math.atan(camera.width / (2.0 * focal)),
            "camera_angle_y": 2.0 * math.atan(camera.height / (2.0 * focal)),
            "fl_x": focal, "fl_y": focal,
            "cx": float(pinhole.K[0, 2] + COLMAP_PIXEL_OFFSET), "cy": float(pinhole.K[1, 2] + COLMAP_PIXEL_OFFSET),
            "w": camera.width, "h": camera.height, "camera_index": camera_index}


def write_transforms(folder: Path, cameras: Mapping[str, CalibratedCamera],
                     splits: Mapping[str, Sequence[str]] | None = None,
                     timesteps: Sequence[int] = (0,)) -> list[Path]:
    """transforms_<split>.json per split (default: one "train" split of every camera), GaussianAvatars layout.

    A frame per (timestep, camera) with file_path images/{t:05d}_{c:02d}.png, fg_mask_path
    fg_masks/{t:05d}_{c:02d}.png, flame_param_path flame_param/{t:05d}.npz and :func:`transform_entry`'s
    keys; camera_index c is the camera's position in ``cameras``, and "camera_serials" lists them in that
    order. The intrinsics are :func:`centred_pinhole`'s: images written beside must be resampled to it.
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

