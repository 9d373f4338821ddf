"""Inference: an audio file -> the subject's mesh sequence (npz, PLY on request) and a video with the
audio muxed in. With a trained avatar the video is the avatar on the predicted meshes (its colour MLP and latents
refined by the speech model's step (b) when it ran), without one the mesh, Lambert-shaded by the CPU renderer."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsdata.layout import Layout

VIEW_SIZE = (320, 320)
"""(width, height) of the virtual view when no rig camera is asked for."""
VIEW_DISTANCE_M = 0.6
ORBIT_DEG = 60.0
"""The orbit swings this far either side of the front over the clip."""


@dataclass(frozen=True)
class View:
    K: np.ndarray
    R: np.ndarray
    """(T, 3, 3) world -> camera rotation per frame."""
    t: np.ndarray
    """(T, 3)."""
    width: int
    height: int


def virtual_view(centre: np.ndarray, n: int, orbit: bool) -> View:
    """A camera in front of the canonical head (FLAME: +z out of the face, +y up), fixed or orbiting."""
    w, h = VIEW_SIZE
    f = 1.6 * w
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    az = np.radians(ORBIT_DEG) * np.sin(np.linspace(0, 2 * np.pi, n)) if orbit else np.zeros(n)
    Rs, ts = [], []
    for a in az:
        eye = centre + VIEW_DISTANCE_M * np.array([np.sin(a), 0.0, np.cos(a)])
        z = (centre - eye) / np.linalg.norm(centre - eye)
        # OpenCV axes: x right, y down (world -y), z forward; x = y cross z keeps them right-handed
        x = np.cross([0.0, -1.0, 0.0], z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        Rs.append(R)
        ts.append(-R @ eye)
    return View(K, np.stack(Rs), np.stack(ts), w, h)


def rig_view(layout: Layout, subject: str, serial: str, canonical0: np.ndarray, n: int) -> View:
    """A calibrated rig camera, the head placed where tracking saw it (the rigid fit of the canonical mesh
    onto the first tracked frame)."""
    from gsdata.records.cameras import read_cameras_json

    cams = read_cameras_json(layout.cameras_file(subject))
    if serial not in cams:
        raise ValueError(f"{layout.cameras_file(subject)}: no camera {serial!r}; it has {sorted(cams)}")
    cam = cams[serial]
    posed = _first_tracked_mesh(layout, subject)
    Rh, th = _rigid(canonical0, posed)
    w2c = cam.world_2_cam.matrix
    R = w2c[:3, :3] @ Rh
    t = w2c[:3, :3] @ th + w2c[:3, 3]
    return View(np.asarray(cam.K, float), np.repeat(R[None], n, 0), np.repeat(t[None], n, 0), cam.width, cam.height)


def _first_tracked_mesh(layout: Layout, subject: str) -> np.ndarray:
    for q in layout.sequences(subject):
        path = layout.tracking_mesh(subject, q)
        if path.is_file():
            with np.load(path) as d:
                return d["vertices"][0]
    raise FileNotFoundError(f"{layout.sequences_dir(subject)}: no tracked mesh to place the head with")


def _rigid(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation and translation taking src onto dst (Kabsch)."""
    a, b = src - src.mean(0), dst - dst.mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    R = vt.T @ np.diag([1, 1, d]) @ u.T
    return R, dst.mean(0) - R @ src.mean(0)


def shaded_frames(vertices: np.ndarray, faces: np.ndarray, view: View) -> list[np.ndarray]:
    """(H, W, 3) uint8 Lambert-shaded grey mesh per frame."""
    import torch

    from tracking.render import Lambert, VertexColors, render_rgba

    f = torch.from_numpy(np.asarray(faces, np.int64))
    K = torch.tensor(view.K, dtype=torch.float32)
    grey = VertexColors(torch.full((vertices.shape[1], 3), 0.75))
    out = []
    for i, v in enumerate(vertices):
        cam = torch.from_numpy((v @ view.R[i].T + view.t[i]).astype(np.float32))
        rgba = render_rgba(cam, f, K, view.height, view.width, grey, ss=1, lighting=Lambert()).rgba
        rgb = rgba[..., :3] * rgba[..., 3:] + (1 - rgba[..., 3:])
        out.append((rgb.clamp(0, 1).numpy() * 255).astype(np.uint8))
    return out


def avatar_frames(rig, vertices: np.ndarray, expr: np.ndarray, view: View) -> list[np.ndarray]:
    """(H, W, 3) uint8 renders of a photometric.AvatarRig on canonical ``vertices`` (T, V, 3) coloured by the
    predicted expressions ``expr`` (T, E), seen from ``view`` (in the canonical head's frame: no head rotation)."""
    import torch

    from training.splat.camera import SplatCamera

    K = torch.tensor(view.K, dtype=torch.float32)
    out = []
    for i, v in enumerate(vertices):
        w2c = np.eye(4)
        w2c[:3, :3], w2c[:3, 3] = view.R[i], view.t[i]
        camera = SplatCamera(K=K, world_2_cam=torch.tensor(w2c, dtype=torch.float32), width=view.width,
                             height=view.height)
        centre = torch.tensor(-view.R[i].T @ view.t[i], dtype=torch.float32)
        with torch.no_grad():
            rgb = rig.draw(torch.from_numpy(np.asarray(v, np.float32)), torch.from_numpy(expr[i]), torch.zeros(3),
                           camera, centre).rgb
        out.append(np.round(rgb.clamp(0, 1).numpy() * 255).astype(np.uint8))
    return out


def frame_strip(frames: list[np.ndarray], count: int = 6) -> np.ndarray:
    """(H, count * W, 3) uint8: `count` frames spread evenly over the animation, side by side (fewer when it
    is shorter), for a report."""
    picks = np.unique(np.linspace(0, len(frames) - 1, min(count, len(frames))).round().astype(int))
    return np.concatenate([frames[i] for i in picks], axis=1)


def write_video(path: Path, frames: list[np.ndarray], fps: float, audio: np.ndarray, rate: int) -> None:
    """H.264 mp4 (mpeg4 where libx264 is absent) with the audio as AAC, through PyAV."""
    from fractions import Fraction

    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    with av.open(str(path), "w") as box:
        codec = "libx264" if "libx264" in av.codecs_available else "mpeg4"
        video = box.add_stream(codec, rate=Fraction(fps).limit_denominator(1001))
        video.width, video.height, video.pix_fmt = w - w % 2, h - h % 2, "yuv420p"
        sound = box.add_stream("aac", rate=rate)
        sound.layout = "mono"
        for img in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img[: video.height, : video.width]), format="rgb24")
            box.mux(video.encode(frame))
        box.mux(video.encode())
        pcm = np.clip(audio, -1, 1).astype(np.float32)
        step = 1024
        for start in range(0, len(pcm), step):
            chunk = av.AudioFrame.from_ndarray(pcm[None, start:start + step], format="fltp", layout="mono")
            chunk.sample_rate = rate
            chunk.pts = start
            box.mux(sound.encode(chunk))
        box.mux(sound.encode())


def write_meshes(out: Path, vertices: np.ndarray, faces: np.ndarray, fps: float, ply: bool) -> list[Path]:
    """out.npz (vertices (T, V, 3) m, faces, fps) and, with ply, one PLY per frame beside it (trimesh)."""
    npz = out.with_suffix(".npz")
    npz.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(npz, vertices=vertices.astype(np.float32), faces=np.asarray(faces, np.int32), fps=fps)
    files = [npz]
    if ply:
        import trimesh

        folder = out.with_suffix("")
        folder = folder.parent / f"{folder.name}_ply"
        folder.mkdir(parents=True, exist_ok=True)
        for i, v in enumerate(vertices):
            path = folder / f"{i:05d}.ply"
            trimesh.Trimesh(v, faces, process=False).export(path)
            files.append(path)
    return files
