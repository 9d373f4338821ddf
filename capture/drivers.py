"""Reading what a camera delivered: raw Bayer frames (DNG, GSRAW), JPEG / PNG frames, or one
video file per camera (PyAV). Every reader returns linear RGB float32 in [0, 1]."""

from __future__ import annotations

import hashlib
import os
import stat
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from capture.demosaic import demosaic
from capture.raw import RawFormatError, read_raw_bytes
from gsdata.media.srgb import srgb_to_linear

RAW_SUFFIXES = (".dng", ".raw")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
VIDEO_SUFFIXES = (".mp4", ".mov", ".mkv", ".avi")

MAX_FRAME_BYTES = 1 << 30
"""Largest frame file read (a 3208x2200 16-bit raw frame is 14 MB)."""

MAX_VIDEO_BYTES = 64 << 30
"""Largest per-camera video file read."""


class FrameReadError(ValueError):
    """A frame file cannot be decoded; the message names the file and what was wrong."""


@dataclass(frozen=True)
class LoadedFrame:
    linear: np.ndarray
    """(H, W, 3) float32 linear RGB."""
    source_sha256: str
    """SHA-256 of the file's bytes (of the whole video for video frames)."""


def frame_path(camera_dir: Path, name: str, frames_csv: Path) -> tuple[Path, str | None]:
    """The file a frames.csv row names, and a warning when it is a symlink leading out.

    The name must stay inside the camera folder (the folder the ingest steps fingerprint):
    an absolute path, ``..`` or a symlinked folder leading out is refused (FrameReadError).
    The frame file itself may be a symlink to a file elsewhere (raw data on another disk):
    it is followed, since the fingerprint hashes what a symlinked file points to, and warned.
    """
    folder = Path(camera_dir).resolve()
    candidate = Path(camera_dir) / name
    parent = candidate.parent.resolve()
    if Path(name).is_absolute() or (parent != folder and folder not in parent.parents) or candidate.name in ("",
                                                                                                             ".", ".."):
        raise FrameReadError(f"{frames_csv}: file {name!r} leads outside the camera folder {camera_dir}; "
                             "frames must be files inside it")
    if not candidate.is_symlink():
        return candidate, None
    target = candidate.resolve()
    if target.parent == folder or folder in target.parents:
        return candidate, None
    return candidate, f"{candidate}: symlink to {target}, outside the camera folder (followed)"


def read_regular_file(path: Path, limit: int) -> bytes:
    """The bytes of ``path``, refused (FrameReadError) unless it is a regular file of at most
    ``limit`` bytes: a FIFO would block forever and /dev/zero never ends."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as exc:
        raise FrameReadError(f"{path}: cannot read: {exc.strerror}") from exc
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise FrameReadError(f"{path}: not a regular file (a FIFO, device or socket); a frame must be a file")
        if st.st_size > limit:
            raise FrameReadError(f"{path}: {st.st_size} bytes, more than the {limit} bytes a frame may have")
        try:
            return fh.read(limit + 1)
        except OSError as exc:
            raise FrameReadError(f"{path}: cannot read: {exc.strerror}") from exc


def load_frame(path: Path, size: tuple[int, int] | None = None) -> LoadedFrame:
    """Decode one frame file; raises FrameReadError (truncated, corrupt, unknown kind, not a
    regular file, larger than :data:`MAX_FRAME_BYTES`, or not ``size`` = (width, height),
    the size rig.json gives the camera)."""
    frame = _decode_frame(Path(path))
    if size is not None and (frame.linear.shape[1], frame.linear.shape[0]) != tuple(size):
        raise FrameReadError(f"{path}: frame is {frame.linear.shape[1]}x{frame.linear.shape[0]}, "
                             f"expected {size[0]}x{size[1]} (the camera's size in rig.json)")
    return frame


def _decode_frame(path: Path) -> LoadedFrame:
    suffix = path.suffix.lower()
    data = read_regular_file(path, MAX_FRAME_BYTES)
    digest = hashlib.sha256(data).hexdigest()
    if suffix in RAW_SUFFIXES:
        try:
            raw = read_raw_bytes(data, path)
        except RawFormatError as exc:
            raise FrameReadError(str(exc)) from exc
        try:
            linear = demosaic(raw.bayer, raw.pattern, raw.black_level, raw.white_level)
        except (ValueError, cv2.error) as exc:
            raise FrameReadError(f"{path}: cannot demosaic: {exc}") from exc
        return LoadedFrame(linear, digest)
    if suffix in IMAGE_SUFFIXES:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
        if image is None or image.ndim != 3:
            raise FrameReadError(f"{path}: not a decodable colour {suffix[1:].upper()} image (truncated or corrupt)")
        scale = 65535.0 if image.dtype == np.uint16 else 255.0
        rgb = cv2.cvtColor(image[..., :3], cv2.COLOR_BGR2RGB).astype(np.float32) / scale
        return LoadedFrame(srgb_to_linear(rgb).astype(np.float32), digest)
    raise FrameReadError(f"{path}: unknown frame file kind {suffix!r}; expected one of "
                         f"{', '.join(RAW_SUFFIXES + IMAGE_SUFFIXES)} or a video")


def video_frames(path: Path):
    """Every frame of a per-camera video file, in order (PyAV)."""
    import av

    path = Path(path)
    digest = hashlib.sha256(read_regular_file(path, MAX_VIDEO_BYTES)).hexdigest()
    try:
        with av.open(str(path)) as container:
            for frame in container.decode(video=0):
                rgb = frame.to_ndarray(format="rgb24").astype(np.float32) / 255.0
                yield LoadedFrame(srgb_to_linear(rgb).astype(np.float32), digest)
    except av.error.FFmpegError as exc:
        raise FrameReadError(f"{path}: video cannot be decoded: {exc}") from exc
