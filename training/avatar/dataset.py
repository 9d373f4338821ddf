"""A GaussianAvatars-format folder, read as GaussianAvatars' own reader reads it.

Layout (ours, VHAP's and GaussianAvatars'): transforms_{train,val,test}.json, canonical_flame_param.npz,
flame_param/*.npz, images/, fg_masks/. Each frame's camera comes from ``transform_matrix`` (OpenGL / Blender
camera_to_world) and ``camera_angle_x`` alone, as `readCamerasFromTransforms` builds it: fx = fy = w / 2 /
tan(fovx / 2) and the principal point at the image centre (w / 2, h / 2 in continuous pixel coordinates,
i.e. (w - 1) / 2 in our pixel-centre convention); cx, cy, fl_y, when present, are not used. Image size:
the frame's w / h, else the file's top-level w / h, else the image itself. A frame without a
flame_param_path uses ``flame_param/{timestep_index:05d}.npz``. Images are composited over the background
with their fg_mask (GaussianAvatars' --white_background) and shrunk by an integer factor.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from gsdata.media.image import read_alpha, read_rgb
from tracking.fitting.formats import FlameFileError, read_flame_param
from training.splat.camera import SplatCamera

SPLITS = ("train", "val", "test")
POSE_KEYS = ("rotation", "neck_pose", "jaw_pose", "eyes_pose", "translation")


class AvatarDataError(ValueError):
    """The GaussianAvatars folder is not usable; the message names the file and the item."""


@dataclass(frozen=True)
class AvatarView:
    """One image of the folder: where it is, which timestep and camera, and the camera at full size."""

    image_path: Path
    mask_path: Path | None
    timestep: int
    camera_index: int
    camera_id: str
    """The camera's serial when the file names it (our export), else str(camera_index)."""
    world_2_cam: np.ndarray
    """(4,4) OpenCV world_2_cam (from transform_matrix)."""
    focal: float
    """fx = fy at full size, pixels."""
    width: int
    height: int

    def camera(self, downscale: int = 1) -> SplatCamera:
        """The splat camera of this view's images shrunk by ``downscale``."""
        w, h = self.width // downscale, self.height // downscale
        f = self.focal * (w / self.width)
        K = torch.tensor([[f, 0.0, w / 2 - 0.5], [0.0, f, h / 2 - 0.5], [0.0, 0.0, 1.0]], dtype=torch.float32)
        return SplatCamera(K=K, world_2_cam=torch.as_tensor(self.world_2_cam, dtype=torch.float32), width=w, height=h)

    @property
    def centre(self) -> np.ndarray:
        """(3,) camera centre in world coordinates."""
        R, t = self.world_2_cam[:3, :3], self.world_2_cam[:3, 3]
        return -R.T @ t

    def load(self, downscale: int, background: float) -> tuple[torch.Tensor, torch.Tensor]:
        """(H,W,3) float32 image in 0..1 composited over ``background`` by its mask, and (H,W) mask."""
        rgb = read_rgb(self.image_path).astype(np.float32) / 255.0
        if rgb.shape[:2] != (self.height, self.width):
            raise AvatarDataError(f"{self.image_path}: {rgb.shape[1]}x{rgb.shape[0]} pixels, its transforms entry "
                                  f"says {self.width}x{self.height}")
        alpha = read_alpha(self.mask_path) if self.mask_path is not None else None
        if alpha is None:
            alpha = np.ones(rgb.shape[:2], np.float32)
        elif alpha.shape != rgb.shape[:2]:
            raise AvatarDataError(f"{self.mask_path}: {alpha.shape[1]}x{alpha.shape[0]} pixels, the image "
                                  f"{self.image_path} has {self.width}x{self.height}")
        rgb = rgb * alpha[..., None] + background * (1.0 - alpha[..., None])
        if downscale > 1:
            size = (self.width // downscale, self.height // downscale)
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
            alpha = cv2.resize(alpha, size, interpolation=cv2.INTER_AREA)
        return torch.from_numpy(np.ascontiguousarray(rgb)), torch.from_numpy(np.ascontiguousarray(alpha))


@dataclass(frozen=True, eq=False)
class FlameParams:
    """The FLAME parameters of every timestep, stacked (T rows), plus the subject's shape and static offset."""

    timesteps: tuple[int, ...]
    """Timestep index of each row."""
    expr: torch.Tensor
    """(T,E)"""
    poses: dict[str, torch.Tensor]
    """rotation, neck_pose, jaw_pose (T,3), eyes_pose (T,6), translation (T,3)."""
    shape: torch.Tensor
    """(S,) from canonical_flame_param.npz (GaussianAvatars takes shape and static offset once per subject)."""
    static_offset: torch.Tensor | None
    """(1,V,3) or None."""

    def row(self, timestep: int) -> int:
        try:
            return self.timesteps.index(timestep)
        except ValueError:
            raise AvatarDataError(f"no FLAME parameters for timestep {timestep}") from None

    def frame(self, timestep: int) -> dict[str, torch.Tensor]:
        """The FlameLayer keyword arguments of one timestep (batch 1)."""
        i = self.row(timestep)
        out = {k: v[i:i + 1] for k, v in self.poses.items()}
        return {**out, "expr": self.expr[i:i + 1], "shape": self.shape, "static_offset": self.static_offset}


@dataclass(frozen=True, eq=False)
class AvatarFolder:
    """A GaussianAvatars folder: its views per split and the FLAME parameters of their timesteps."""

    root: Path
    splits: dict[str, tuple[AvatarView, ...]]
    flame: FlameParams

    def views(self, split: str) -> tuple[AvatarView, ...]:
        return self.splits.get(split, ())


def _frame_size(frame: dict, doc: dict, image: Path) -> tuple[int, int]:
    for source in (frame, doc):
        if "w" in source and "h" in source:
            return int(source["w"]), int(source["h"])
    return tuple(read_rgb(image).shape[1::-1])


def _view(root: Path, doc: dict, frame: dict, where: str) -> AvatarView:
    try:
        c2w = np.asarray(frame["transform_matrix"], dtype=np.float64)
        fovx = float(frame.get("camera_angle_x", doc.get("camera_angle_x")))
        path = str(frame["file_path"])
        timestep = int(frame["timestep_index"])
    except (KeyError, TypeError, ValueError) as error:
        raise AvatarDataError(f"{where}: needs transform_matrix (4x4), camera_angle_x, file_path and "
                              f"timestep_index ({error!r})") from error
    if c2w.shape != (4, 4) or not np.all(np.isfinite(c2w)) or not 0.0 < fovx < math.pi:
        raise AvatarDataError(f"{where}: transform_matrix must be a finite 4x4 and camera_angle_x in (0, pi), "
                              f"got shape {c2w.shape}, {fovx}")
    image = root / path
    if not image.suffix:
        image = image.with_suffix(".png")  # GaussianAvatars appends .png to extension-less paths
    mask = root / frame["fg_mask_path"] if frame.get("fg_mask_path") else None
    w, h = _frame_size(frame, doc, image)
    c2w[:3, 1:3] *= -1.0  # OpenGL (y up, z back) -> OpenCV (y down, z forward), as GaussianAvatars does
    index = int(frame.get("camera_index", -1))
    return AvatarView(image_path=image, mask_path=mask, timestep=timestep, camera_index=index,
                      camera_id=str(frame.get("camera_id", index)), world_2_cam=np.linalg.inv(c2w),
                      focal=w / (2.0 * math.tan(fovx / 2.0)), width=w, height=h)


def _read_split(root: Path, split: str) -> tuple[tuple[AvatarView, ...], dict[int, Path]]:
    path = root / f"transforms_{split}.json"
    if not path.is_file():
        return (), {}
    try:
        doc = json.loads(path.read_text())
        frames = doc["frames"]
    except (json.JSONDecodeError, KeyError, TypeError) as error:
        raise AvatarDataError(f"{path}: not a transforms file with a 'frames' list ({error})") from error
    views, params = [], {}
    for i, frame in enumerate(frames):
        view = _view(root, doc, frame, f"{path}: frame {i}")
        views.append(view)
        params[view.timestep] = root / frame.get("flame_param_path", f"flame_param/{view.timestep:05d}.npz")
    return tuple(views), params


def _read_params(root: Path, files: dict[int, Path]) -> FlameParams:
    canonical_path = root / "canonical_flame_param.npz"
    try:
        canonical = read_flame_param(canonical_path) if canonical_path.is_file() else None
        rows = {t: read_flame_param(files[t]) for t in sorted(files)}
    except FlameFileError as error:
        raise AvatarDataError(str(error)) from error
    if not rows:
        raise AvatarDataError(f"{root}: the transforms files list no frames")
    first = rows[min(rows)]
    base = canonical if canonical is not None else first
    widths = {k: first[k].shape for k in ("expr", *POSE_KEYS)}
    for t, row in rows.items():
        for key, shape in widths.items():
            if row[key].shape != shape:
                raise AvatarDataError(f"{files[t]}: {key} has shape {row[key].shape}, timestep {min(rows)} has {shape}")
    stack = lambda key: torch.from_numpy(np.concatenate([rows[t][key] for t in rows]))  # noqa: E731
    offset = base.get("static_offset")
    return FlameParams(timesteps=tuple(rows), expr=stack("expr"), poses={k: stack(k) for k in POSE_KEYS},
                       shape=torch.from_numpy(base["shape"]),
                       static_offset=None if offset is None else torch.from_numpy(offset))


def read_avatar_folder(root: Path) -> AvatarFolder:
    """Read the transforms and FLAME parameters of a GaussianAvatars folder (images are read per view)."""
    root = Path(root)
    if not root.is_dir():
        raise AvatarDataError(f"{root}: no such folder (expected a GaussianAvatars export)")
    splits, files = {}, {}
    for split in SPLITS:
        views, params = _read_split(root, split)
        splits[split] = views
        files.update(params)
    if not splits["train"]:
        raise AvatarDataError(f"{root / 'transforms_train.json'}: missing or empty; training needs it")
    return AvatarFolder(root=root, splits=splits, flame=_read_params(root, files))


def frontal_camera(views: tuple[AvatarView, ...]) -> str:
    """The camera id whose viewing direction is nearest the cameras' mean one (the frontal camera)."""
    axes = {}
    for view in views:
        axes.setdefault(view.camera_id, view.world_2_cam[2, :3])
    mean = np.mean(list(axes.values()), axis=0)
    return max(axes, key=lambda c: float(axes[c] @ mean))


def held_out_split(folder: AvatarFolder,
                   val_camera: str | None) -> tuple[tuple[AvatarView, ...], tuple[AvatarView, ...]]:
    """(train views, held-out views). ``val_camera`` given: that camera's views of train + val are held out;
    else the folder's val split, or with none, the frontal camera's train views."""
    pool = folder.views("train") + folder.views("val")
    if val_camera is None and folder.views("val"):
        return folder.views("train"), folder.views("val")
    camera = val_camera or frontal_camera(pool)
    if camera not in {v.camera_id for v in pool}:
        raise AvatarDataError(f"{folder.root}: val_camera {camera!r} is not among the cameras "
                              f"{sorted({v.camera_id for v in pool})}")
    train = tuple(v for v in pool if v.camera_id != camera)
    if not train:
        raise AvatarDataError(f"{folder.root}: holding out camera {camera} leaves no training views")
    return train, tuple(v for v in pool if v.camera_id == camera)
