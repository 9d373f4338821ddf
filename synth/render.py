"""Filming: the head rendered per camera and frame, composited, distorted, colour-shifted and
mosaicked into the raw files the rig writes, plus the ground-truth mattes and landmark views.

One `CameraJob` is one camera through one take; jobs are independent, so they run in any
order and in parallel, each with its own seeded noise.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from capture.recording import FrameRecord, write_frames_csv
from gsdata.media.image import write_png
from synth.boards import ColourResponse
from synth.cameras import SimCamera
from synth.head import read_head
from synth.sensor import mosaic_rggb, write_dng, write_raw
from tracking.render import Lambert, Texture, render_rgba

LIGHT_WORLD = np.array([0.35, 0.45, 1.0])
"""Key light direction in the world (towards the light): above, in front, to the subject's left."""
PIXEL_CENTER = 0.0
"""OpenCV's convention: integer pixel coordinates are pixel centres (calibration relies on it)."""


@dataclass(frozen=True)
class CameraJob:
    """One camera filming one take."""

    take: str
    camera: SimCamera
    colour: ColourResponse
    background: np.ndarray
    """(H, W, 3) linear empty-rig plate this camera sees."""
    out_dir: str
    """recording/takes/<take>/<serial>"""
    first_counter: int
    start_ns: int
    fps: float
    exposure_ms: float
    seed: tuple[int, ...]
    raw_format: str = "dng"
    head_dir: str | None = None
    """Ground-truth head folder (sequence takes): read once per worker process."""
    verts: np.ndarray | None = None
    """(T, V, 3) float32 world-space vertices per frame (sequence takes)."""
    expr: np.ndarray | None = None
    """(T, E) expression weights per frame (for the expression-dependent albedo)."""
    landmarks: np.ndarray | None = None
    """(T, 68, 3) world-space landmarks per frame."""
    images: tuple[np.ndarray, ...] = ()
    """Linear RGB frames for capture takes (board views, chart, plates)."""
    matte_dir: str | None = None
    supersample: int = 2
    dropped: frozenset[int] = field(default_factory=frozenset)
    truncated: frozenset[int] = field(default_factory=frozenset)

    @property
    def n_frames(self) -> int:
        return len(self.verts) if self.verts is not None else len(self.images)


@dataclass(frozen=True)
class CameraTakeResult:
    take: str
    serial: str
    stamps: tuple[FrameRecord, ...]
    landmarks_2d: np.ndarray | None
    """(T, 68, 2) distorted pixel positions (sequence takes)."""
    landmarks_visible: np.ndarray | None
    """(T, 68) bool: in the image and not hidden by the head itself."""
    files: tuple[str, ...]


@functools.lru_cache(maxsize=2)
def _head(head_dir: str):
    return read_head(Path(head_dir))


def _crop_box(camera: SimCamera, verts_cam: np.ndarray, margin: int = 6) -> tuple[int, int, int, int]:
    """Pixel box (x0, y0, x1, y1) of the mesh's pinhole projection, clamped to the image."""
    K = camera.K
    z = np.maximum(verts_cam[:, 2], 1e-6)
    u = K[0, 0] * verts_cam[:, 0] / z + K[0, 2]
    v = K[1, 1] * verts_cam[:, 1] / z + K[1, 2]
    x0 = int(np.clip(np.floor(u.min()) - margin, 0, camera.width))
    y0 = int(np.clip(np.floor(v.min()) - margin, 0, camera.height))
    x1 = int(np.clip(np.ceil(u.max()) + margin, 0, camera.width))
    y1 = int(np.clip(np.ceil(v.max()) + margin, 0, camera.height))
    return x0, y0, x1, y1


@dataclass(frozen=True)
class HeadRender:
    """The head in one camera's pinhole (undistorted) image, inside the box it covers."""

    rgba: np.ndarray
    """(y1 - y0, x1 - x0, 4) float32 linear RGB and straight alpha; the image is empty elsewhere."""
    box: tuple[int, int, int, int]
    """(x0, y0, x1, y1) pixel box of the crop."""
    depth: np.ndarray
    """(ss * (y1 - y0), ss * (x1 - x0)) supersampled camera z of the crop, 0 where empty."""


@dataclass(frozen=True)
class _MeshTensors:
    faces: torch.Tensor
    """(F, 3) int64"""
    uv: torch.Tensor
    """(V, 2) float32, OBJ convention (v up)"""


@functools.lru_cache(maxsize=2)
def _mesh_tensors(head) -> _MeshTensors:
    """The head's topology and uv as tensors, built once per head rather than once per frame."""
    faces = torch.from_numpy(head.assets.f.astype(np.int64))
    uv = torch.from_numpy(np.stack([head.uv[:, 0], 1.0 - head.uv[:, 1]], axis=1).astype(np.float32))
    return _MeshTensors(faces, uv)


def render_head(head, camera: SimCamera, verts_world: np.ndarray, expr: np.ndarray, ss: int) -> HeadRender:
    """The head in `camera` (pinhole, linear RGB, straight alpha) with its supersampled depth,
    for visibility tests."""

    R, t = camera.world_2_cam[:3, :3], camera.world_2_cam[:3, 3]
    verts_cam = verts_world @ R.T + t
    x0, y0, x1, y1 = _crop_box(camera, verts_cam)
    if x1 <= x0 or y1 <= y0:
        return HeadRender(np.zeros((0, 0, 4), np.float32), (x0, y0, x0, y0), np.zeros((0, 0), np.float32))
    K = camera.K.astype(np.float64).copy()
    K[0, 2] -= x0
    K[1, 2] -= y0
    mesh = _mesh_tensors(head)
    material = Texture(uv=mesh.uv, uv_faces=mesh.faces, image=torch.from_numpy(head.albedo(expr)))
    light = R @ (LIGHT_WORLD / np.linalg.norm(LIGHT_WORLD))
    with torch.inference_mode():
        out = render_rgba(torch.from_numpy(verts_cam.astype(np.float32)), mesh.faces,
                          torch.from_numpy(K.astype(np.float32)), y1 - y0, x1 - x0, material, ss=ss,
                          lighting=Lambert(tuple(light.tolist()), 0.35, 0.75), pixel_center=PIXEL_CENTER,
                          cull_backfaces=True, return_fragments=True)
        return HeadRender(out.rgba.numpy(), (x0, y0, x1, y1), out.fragments.depth.numpy())


def landmark_visibility(camera: SimCamera, lmk_world: np.ndarray, depth: np.ndarray, origin: tuple[int, int],
                        ss: int, tolerance_m: float = 0.004) -> np.ndarray:
    """(68,) True where a landmark is in front of whatever the head renders at its pixel."""
    R, t = camera.world_2_cam[:3, :3], camera.world_2_cam[:3, 3]
    cam = lmk_world @ R.T + t
    K = camera.K
    u = (K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2] - origin[0]) * ss
    v = (K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2] - origin[1]) * ss
    col, row = np.round(u).astype(int), np.round(v).astype(int)
    inside = (row >= 0) & (col >= 0) & (row < depth.shape[0]) & (col < depth.shape[1]) & (cam[:, 2] > 0)
    visible = np.zeros(len(lmk_world), bool)
    d = depth[row[inside], col[inside]]
    visible[inside] = (d > 0) & (cam[inside, 2] <= d + tolerance_m)
    return visible


class _Lens:
    """One camera's lens applied to head renders: remaps only the part of the sensor image a
    render can reach, everything else stays empty."""

    def __init__(self, camera: SimCamera) -> None:
        self.map_x, self.map_y = camera.distortion_maps()
        # BORDER_REPLICATE samples clamped coordinates, so clamped maps tell what each pixel reads
        x = np.clip(self.map_x, 0.0, camera.width - 1.0)
        y = np.clip(self.map_y, 0.0, camera.height - 1.0)
        self._col_range = x.min(axis=0), x.max(axis=0)
        self._row_range = y.min(axis=1), y.max(axis=1)
        self._pinhole = np.zeros((camera.height, camera.width, 4), np.float32)

    def reach(self, box: tuple[int, int, int, int]) -> tuple[slice, slice]:
        """Rows and columns of the sensor image whose bilinear taps can touch the pinhole box
        (x0, y0, x1, y1): a box holding every such pixel (possibly a few more)."""
        x0, y0, x1, y1 = box
        # a tap pair at coordinate c reads pixels floor(c) and floor(c) + 1
        cols = np.flatnonzero((self._col_range[1] > x0 - 2) & (self._col_range[0] < x1 + 1))
        rows = np.flatnonzero((self._row_range[1] > y0 - 2) & (self._row_range[0] < y1 + 1))
        if cols.size == 0 or rows.size == 0:
            return slice(0, 0), slice(0, 0)
        return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)

    def distort(self, render: HeadRender) -> tuple[tuple[slice, slice], np.ndarray]:
        """What the lens does to the render (bilinear resampling of premultiplied RGB and alpha,
        so edge pixels do not darken). Returns the reached (rows, cols) and (rows, cols, 4)
        premultiplied RGB and alpha there."""
        x0, y0, x1, y1 = render.box
        rgba = render.rgba
        pinhole = self._pinhole[y0:y1, x0:x1]
        np.multiply(rgba[..., :3], rgba[..., 3:], out=pinhole[..., :3])
        pinhole[..., 3] = rgba[..., 3]
        rows, cols = self.reach(render.box)
        if rows.stop == rows.start or cols.stop == cols.start:
            pinhole[...] = 0.0
            return (rows, cols), np.zeros((rows.stop - rows.start, cols.stop - cols.start, 4), np.float32)
        lens = cv2.remap(self._pinhole, self.map_x[rows, cols], self.map_y[rows, cols],
                         interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        pinhole[...] = 0.0
        return (rows, cols), lens.reshape(lens.shape[0], lens.shape[1], 4)


def film(job: CameraJob) -> CameraTakeResult:
    """Render, expose and write every frame of one camera in one take."""
    torch.set_num_threads(1)
    rng = np.random.default_rng(list(job.seed))
    camera = job.camera
    out = Path(job.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if job.matte_dir:
        Path(job.matte_dir).mkdir(parents=True, exist_ok=True)
    head = _head(job.head_dir) if job.verts is not None else None
    stamps: list[FrameRecord] = []
    files: list[str] = []
    lmk2d = np.zeros((job.n_frames, 68, 2), np.float32) if job.landmarks is not None else None
    lmkvis = np.zeros((job.n_frames, 68), bool) if job.landmarks is not None else None
    jitter = rng.normal(0.0, 20_000.0, size=job.n_frames).astype(np.int64)
    suffix = "dng" if job.raw_format == "dng" else "raw"
    lens = _Lens(camera) if head is not None else None
    combined = job.colour.combined.T.astype(np.float32)
    seen_background = job.colour.apply(np.asarray(job.background, np.float32))
    empty_frame = np.clip(seen_background, 0.0, 1.0)
    for k in range(job.n_frames):
        if head is not None:
            render = render_head(head, camera, job.verts[k], job.expr[k], job.supersample)
            if job.landmarks is not None:
                lmk2d[k] = camera.project(job.landmarks[k])
                lmkvis[k] = landmark_visibility(camera, job.landmarks[k], render.depth, render.box[:2],
                                                job.supersample)
            reach, seen = lens.distort(render)
            alpha = seen[..., 3:]
            # the colour response is linear: respond to the head and the uncovered background apart
            observed = empty_frame.copy()
            observed[reach] = np.clip(seen[..., :3] @ combined + (1.0 - alpha) * seen_background[reach], 0.0, 1.0)
            if job.matte_dir:
                matte = np.zeros((camera.height, camera.width), np.uint16)
                matte[reach] = np.round(np.clip(alpha[..., 0], 0.0, 1.0) * 65535)
                write_png(Path(job.matte_dir) / f"{k:05d}.png", matte, compression=1)
        else:
            observed = np.clip(job.colour.apply(job.images[k].astype(np.float32)), 0.0, 1.0)
        bayer = mosaic_rggb(observed, rng, exposure_us=job.exposure_ms * 1000.0)
        counter = job.first_counter + k
        if k in job.dropped:
            continue
        name = f"{counter:08d}.{suffix}"
        path = out / name
        if suffix == "dng":
            write_dng(path, bayer, serial=camera.serial, exposure_us=int(round(job.exposure_ms * 1000)))
        else:
            write_raw(path, bayer)
        if k in job.truncated:
            size = path.stat().st_size
            with open(path, "r+b") as fh:
                fh.truncate(size // 2)
        stamps.append(FrameRecord(frame=len(stamps), counter=counter,
                                  timestamp_ns=int(job.start_ns + round(k / job.fps * 1e9) + jitter[k]),
                                  exposure_us=int(round(job.exposure_ms * 1000)), file=name))
        files.append(str(path))
    write_frames_csv(out / "frames.csv", stamps)
    return CameraTakeResult(job.take, camera.serial, tuple(stamps), lmk2d, lmkvis, tuple(files))
