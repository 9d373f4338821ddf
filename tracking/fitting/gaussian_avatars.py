"""The GaussianAvatars-ready export of one subject: undistorted images, masks, cameras and FLAME parameters.

Folder layout (what GaussianAvatars' DynamicNerf reader loads; VHAP's exports have the same layout)::

    transforms_train.json  transforms_val.json  transforms_test.json
    canonical_flame_param.npz
    flame_param/{t:05d}.npz
    images/{t:05d}_{c:02d}.png      undistorted sRGB, 8-bit RGB
    fg_masks/{t:05d}_{c:02d}.png    undistorted alpha, 8-bit grayscale

Timesteps t count the exported frames of all sequences in the order given (a frame none of whose cameras
has both an image and a matte gets no timestep, so t stays contiguous, as GaussianAvatars sizes its
parameter tables by the largest t). c is the camera's position in ``cameras``.

Split rule:
- train: every camera except ``val_camera``, on the frames of the sequences not in ``test_sequences``;
- val: ``val_camera`` alone (the frontal camera, held out for novel-view synthesis) on those same frames;
- test: every camera, val_camera included, on the frames of the sequences in ``test_sequences``
  (novel expressions and poses).
GaussianAvatars reads the FLAME parameters of train and test timesteps; val shares train's timesteps.

Each frame of a transforms file holds file_path, fg_mask_path, flame_param_path, timestep_index and
:func:`capture.calibration.exports.transform_entry`'s keys (transform_matrix as OpenGL camera_to_world,
camera_angle_x / _y, fl_x, fl_y, cx, cy in the +0.5 pixel convention, w, h, camera_index), plus
timestep_id "<sequence>/<frame:05d>" and camera_id (the serial; its presence also lets GaussianAvatars'
--select_camera_id filter on camera_index). The top level lists camera_serials (index -> serial),
timestep_indices and camera_indices of the split.

GaussianAvatars' reader builds each camera from transform_matrix and camera_angle_x alone (fx = fy, the
principal point at the image centre, fovy from the aspect), so every image and matte is resampled to exactly
that camera, :func:`capture.calibration.exports.centred_pinhole` (one focal length, the mean of fx and fy;
same size; undistorted): one remap table per camera, bilinear for both, and the transforms describe that
camera (fl_x = fl_y, cx = w / 2, cy = h / 2). Pixels whose source lies outside the lens image become black
with zero alpha; the share of each view's foreground (matte) that falls outside the resampled frame is
measured and reported (``ExportSummary.cropped_foreground``).

Everything is written to a hidden folder beside ``folder`` and renamed onto it at the end: a killed export
leaves ``.<name>.*.tmp`` beside it, never a half folder at ``folder``. A missing or unreadable source image
or matte skips that view and is listed in the summary.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from capture.calibration.exports import centred_pinhole, resample_maps, transform_entry
from gsdata import atomic
from gsdata.geometry.camera import CalibratedCamera
from gsdata.media.image import read_alpha, read_rgb_if_any
from tracking.fitting.formats import flame_param_arrays, write_canonical_flame_param, write_flame_param
from tracking.fitting.params import FlameSequence
from tracking.flame.assets import FLAME_N_EXPR, FLAME_N_SHAPE

SPLITS = ("train", "val", "test")
IMAGE_EXTS = ("png", "jpg")
JPEG_QUALITY = 95


class GaussianAvatarsExportError(ValueError):
    """The export's inputs contradict each other or a source file does not fit its camera."""


@dataclass(frozen=True)
class ExportSequence:
    """One tracked sequence to export and where its lens (distorted) source frames live."""

    name: str
    params: FlameSequence
    image_path: Callable[[str, int], Path]
    """(camera serial, frame index from params.frames) -> sRGB PNG / JPEG path."""
    matte_path: Callable[[str, int], Path]
    """(camera serial, frame index) -> alpha PNG path, 8-bit or 16-bit grayscale (or RGBA: its alpha)."""


@dataclass(frozen=True)
class SkippedView:
    """A view (or, with camera None, a whole frame) left out of the export, and why."""

    sequence: str
    frame: int
    camera: str | None
    reason: str


@dataclass(frozen=True)
class ExportSummary:
    folder: Path
    n_timesteps: int
    counts: Mapping[str, int]
    """Split -> number of frame entries (views) in its transforms file."""
    timesteps: tuple[tuple[str, int], ...]
    """(sequence, frame index) of each timestep t, in t order."""
    skipped: tuple[SkippedView, ...] = field(default=())
    cropped_foreground: float = 0.0
    """Largest share of a written view's foreground (matte mass) outside the resampled (centred pinhole) frame."""


@dataclass(frozen=True)
class ViewResampling:
    """One camera's remap to the centred pinhole and the source pixels that land outside its frame."""

    maps: tuple[np.ndarray, np.ndarray]
    outside: np.ndarray
    """(H, W) bool over the lens image: pixels whose pinhole position falls outside the resampled image."""

    @classmethod
    def of(cls, camera: CalibratedCamera) -> ViewResampling:
        map_x, map_y = resample_maps(camera, centred_pinhole(camera).K)
        # The resampled frame's border, followed through the maps, outlines the lens pixels it keeps.
        edges = (np.s_[0, :], np.s_[:, -1], np.s_[-1, ::-1], np.s_[::-1, 0])
        border = np.concatenate([np.stack([map_x[e], map_y[e]], axis=1) for e in edges])
        inside = np.zeros((camera.height, camera.width), np.uint8)
        cv2.fillPoly(inside, [np.round(border * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
        return cls(maps=(map_x, map_y), outside=inside == 0)

    def remap(self, image: np.ndarray) -> np.ndarray:
        return cv2.remap(image, self.maps[0], self.maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=0)

    def cropped(self, alpha: np.ndarray) -> float:
        """Share of the lens image's foreground (alpha mass) that the resampled frame leaves out."""
        total = float(alpha.sum())
        return float(alpha[self.outside].sum()) / total if total > 0 else 0.0


def _check_size(path: Path, array: np.ndarray, camera: CalibratedCamera, serial: str) -> None:
    if array.shape[:2] != (camera.height, camera.width):
        raise GaussianAvatarsExportError(f"{path}: {array.shape[1]}x{array.shape[0]} pixels, camera {serial} is "
                                         f"calibrated at {camera.width}x{camera.height}")


def _write_image(path: Path, image: np.ndarray) -> None:
    """An (H, W, 3) RGB image (JPEG or PNG by suffix) or an (H, W) grey one."""
    params = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY] if path.suffix == ".jpg" else []
    if not cv2.imwrite(str(path), image[..., ::-1] if image.ndim == 3 else image, params):
        raise OSError(f"OpenCV could not write {path}")


def _composite(rgb: np.ndarray, alpha: np.ndarray, background: tuple[float, float, float]) -> np.ndarray:
    """(H, W, 3) uint8 RGB over an RGB background in [0, 1], mixed in the stored (sRGB) values as
    GaussianAvatars composites RGBA images."""
    bg = np.array(background, np.float32) * 255.0
    a = alpha[..., None]
    return np.round(rgb.astype(np.float32) * a + bg * (1.0 - a)).clip(0, 255).astype(np.uint8)


def _check_inputs(cameras: Mapping[str, CalibratedCamera], sequences: Sequence[ExportSequence], val_camera: str,
                  test_sequences: Collection[str], image_ext: str, n_shape: int | None, n_expr: int | None,
                  n_vertices: int | None) -> None:
    if image_ext not in IMAGE_EXTS:
        raise GaussianAvatarsExportError(f"image_ext {image_ext!r}: expected one of {', '.join(IMAGE_EXTS)} "
                                         f"(GaussianAvatars itself appends .png to paths without it)")
    if val_camera not in cameras:
        raise GaussianAvatarsExportError(f"val_camera {val_camera!r} is not among the cameras "
                                         f"({', '.join(cameras)})")
    if len(cameras) < 2:
        raise GaussianAvatarsExportError("the train split needs a camera besides val_camera")
    names = [s.name for s in sequences]
    if len(set(names)) != len(names):
        raise GaussianAvatarsExportError(f"sequence names repeat: {names}")
    unknown = sorted(set(test_sequences) - set(names))
    if unknown:
        raise GaussianAvatarsExportError(f"test_sequences {unknown} are not among the exported sequences {names}")
    if not any(name not in test_sequences for name in names):
        raise GaussianAvatarsExportError("every sequence is a test sequence: the train split would be empty")
    # GaussianAvatars takes the subject's shape and static offset from timestep 0 for every timestep.
    first = flame_param_arrays(sequences[0].params, None, n_shape, n_expr, n_vertices, what=sequences[0].name)
    for seq in sequences[1:]:
        arrays = flame_param_arrays(seq.params, None, n_shape, n_expr, n_vertices, what=seq.name)
        differs = [key for key in ("shape", "static_offset", "expr") if arrays[key].shape != first[key].shape
                   or not np.allclose(arrays[key], first[key], rtol=0.0, atol=1e-6)]
        if seq.params.flame_version != sequences[0].params.flame_version:
            differs.append("flame_version")
        if differs:
            raise GaussianAvatarsExportError(
                f"sequence {seq.name}: {', '.join(differs)} differ(s) from sequence {sequences[0].name}'s; "
                f"GaussianAvatars uses one FLAME model, shape, static offset and expression width per subject")


def export_gaussian_avatars(folder: Path, cameras: Mapping[str, CalibratedCamera],
                            sequences: Sequence[ExportSequence], val_camera: str, test_sequences: Collection[str],
                            *, image_ext: str = "png", n_shape: int | None = FLAME_N_SHAPE,
                            n_expr: int | None = FLAME_N_EXPR, n_vertices: int | None = None,
                            background: tuple[float, float, float] | None = None) -> ExportSummary:
    """Write the GaussianAvatars folder of one subject (layout and split rule in the module docstring).

    ``n_shape`` / ``n_expr`` pad the FLAME coefficients to what GaussianAvatars' FlameHead expects (300 /
    100; None keeps the tracked counts). ``n_vertices`` sizes a zero static offset when the sequences have
    none (5023 for FLAME). ``background`` (RGB in [0, 1]), when given, composites each image over that
    colour with its matte (run GaussianAvatars with --white_background for (1, 1, 1)); None keeps the
    captured background. Raises GaussianAvatarsExportError before writing anything when the inputs
    disagree, and when a source file's size does not match its camera; ``folder`` is then left as it was.
    """
    folder = Path(folder)
    test_sequences = set(test_sequences)
    _check_inputs(cameras, sequences, val_camera, test_sequences, image_ext, n_shape, n_expr, n_vertices)
    folder.parent.mkdir(parents=True, exist_ok=True)
    staged = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent))
    try:
        summary = _write(staged, cameras, sequences, val_camera, test_sequences, image_ext, n_shape, n_expr,
                         n_vertices, background)
        trash = staged.with_name(staged.name + ".trash")
        atomic.publish(staged, folder, trash)
        atomic.remove_tree(trash)
    except BaseException:
        atomic.remove_tree(staged)
        raise
    return dataclasses.replace(summary, folder=folder)


def _write(out: Path, cameras: Mapping[str, CalibratedCamera], sequences: Sequence[ExportSequence],
           val_camera: str, test_sequences: set[str], image_ext: str, n_shape: int | None, n_expr: int | None,
           n_vertices: int | None, background: tuple[float, float, float] | None) -> ExportSummary:
    serials = list(cameras)
    entries = {serial: transform_entry(camera, c) for c, (serial, camera) in enumerate(cameras.items())}
    resampling = {serial: ViewResampling.of(camera) for serial, camera in cameras.items()}
    cropped = 0.0
    for sub in ("images", "fg_masks", "flame_param"):
        (out / sub).mkdir()
    frames: dict[str, list[dict]] = {split: [] for split in SPLITS}
    skipped: list[SkippedView] = []
    timesteps: list[tuple[str, int]] = []
    for seq in sequences:
        for row, frame in enumerate(seq.params.frames.tolist()):
            t = len(timesteps)
            views = []
            for serial, camera in cameras.items():
                c = entries[serial]["camera_index"]
                written = _write_view(out, t, c, serial, camera, resampling[serial], seq.image_path(serial, frame),
                                      seq.matte_path(serial, frame), image_ext, background)
                if isinstance(written, str):
                    skipped.append(SkippedView(seq.name, frame, serial, written))
                    continue
                cropped = max(cropped, written)
                split = "test" if seq.name in test_sequences else ("val" if serial == val_camera else "train")
                views.append((split, {"file_path": f"images/{t:05d}_{c:02d}.{image_ext}",
                                      "fg_mask_path": f"fg_masks/{t:05d}_{c:02d}.png",
                                      "flame_param_path": f"flame_param/{t:05d}.npz", "timestep_index": t,
                                      "timestep_id": f"{seq.name}/{frame:05d}", "camera_id": serial,
                                      **entries[serial]}))
            if not views:
                skipped.append(SkippedView(seq.name, frame, None, "no camera has both an image and a matte"))
                continue
            write_flame_param(out / "flame_param" / f"{t:05d}.npz", seq.params, row, n_shape, n_expr,
                              n_vertices=n_vertices, fsync=False)
            for split, entry in views:
                frames[split].append(entry)
            timesteps.append((seq.name, frame))
    write_canonical_flame_param(out / "canonical_flame_param.npz", sequences[0].params, n_shape, n_expr,
                                n_vertices=n_vertices, fsync=False)
    for split, split_frames in frames.items():
        doc = {"camera_serials": serials,
               "timestep_indices": sorted({f["timestep_index"] for f in split_frames}),
               "camera_indices": sorted({f["camera_index"] for f in split_frames}),
               "frames": split_frames}
        atomic.write_text(out / f"transforms_{split}.json", json.dumps(doc, indent=2) + "\n", fsync=False)
    return ExportSummary(folder=out, n_timesteps=len(timesteps),
                         counts={split: len(split_frames) for split, split_frames in frames.items()},
                         timesteps=tuple(timesteps), skipped=tuple(skipped), cropped_foreground=cropped)


def _write_view(out: Path, t: int, c: int, serial: str, camera: CalibratedCamera, resampling: ViewResampling,
                image_path: Path, matte_path: Path, image_ext: str,
                background: tuple[float, float, float] | None) -> str | float:
    """Resample and write one view's image and mask: the share of its foreground cropped, or the reason it
    was skipped."""
    image = read_rgb_if_any(image_path)
    if image is None:
        return f"image {'unreadable' if Path(image_path).is_file() else 'missing'}: {image_path}"
    alpha = read_alpha(matte_path)
    if alpha is None:
        return f"matte {'unreadable' if Path(matte_path).is_file() else 'missing'}: {matte_path}"
    _check_size(Path(image_path), image, camera, serial)
    _check_size(Path(matte_path), alpha, camera, serial)
    cropped = resampling.cropped(alpha)
    image, alpha = resampling.remap(image), resampling.remap(alpha)
    if background is not None:
        image = _composite(image, alpha, background)
    _write_image(out / "images" / f"{t:05d}_{c:02d}.{image_ext}", image)
    _write_image(out / "fg_masks" / f"{t:05d}_{c:02d}.png", np.round(np.clip(alpha, 0.0, 1.0) * 255).astype(np.uint8))
    return cropped
