"""gsdata animate's writers: the mp4 holds video at the rig's rate and the audio; meshes as npz and PLY."""

from __future__ import annotations

import numpy as np
import pytest

from training.speech.animate import frame_strip, virtual_view, write_meshes, write_video


def test_video_has_frames_at_fps_and_the_audio(tmp_path):
    import av

    frames = [np.full((64, 80, 3), 20 * i, np.uint8) for i in range(12)]
    audio = np.sin(np.linspace(0, 400, 16_000 * 12 // 30)).astype(np.float32) * 0.5
    write_video(tmp_path / "a.mp4", frames, 30.0, audio, 16_000)
    with av.open(str(tmp_path / "a.mp4")) as box:
        kinds = sorted(s.type for s in box.streams)
        video = box.streams.video[0]
        assert float(video.average_rate) == 30.0
        n = sum(1 for _ in box.decode(video=0))
    assert kinds == ["audio", "video"] and n == 12


def test_meshes_and_plys(tmp_path):
    import trimesh

    verts = np.random.default_rng(0).normal(size=(3, 4, 3)).astype(np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    files = write_meshes(tmp_path / "out.mp4", verts, faces, 30.0, ply=True)
    assert files[0].name == "out.npz" and len(files) == 4
    assert np.allclose(trimesh.load(files[2], process=False).vertices, verts[1], atol=1e-6)


def test_orbit_swings_the_view_and_keeps_the_head_in_front():
    view = virtual_view(np.zeros(3), 20, orbit=True)
    depth = np.einsum("tij,j->ti", view.R, np.zeros(3)) + view.t
    assert np.all(depth[:, 2] > 0.5) and np.ptp(view.R[:, 0, 0]) > 0.3


def test_frame_strip_spreads_frames_over_the_animation():
    frames = [np.full((4, 5, 3), i, np.uint8) for i in range(11)]
    strip = frame_strip(frames, count=6)
    assert strip.shape == (4, 30, 3) and strip[0, ::5, 0].tolist() == [0, 2, 4, 6, 8, 10]
    assert frame_strip(frames[:2], count=6).shape == (4, 10, 3)


@pytest.mark.parametrize("orbit", [False, True])
def test_the_virtual_view_shows_the_head_upright_and_unmirrored(orbit):
    centre = np.array([0.0, 0.02, 0.01])
    view = virtual_view(centre, 9, orbit=orbit)

    def pixel(point: np.ndarray, i: int) -> np.ndarray:
        cam = view.R[i] @ point + view.t[i]
        return (view.K @ cam)[:2] / cam[2]

    for i in range(9):
        centre_px = pixel(centre, i)
        assert pixel(centre + [0, 0.1, 0], i)[1] < centre_px[1]  # the top of the head (+y) is higher in the image
        assert np.all(np.linalg.det(view.R) > 0)
    # seen from the front, the subject's left (+x) is on the image's right, as a camera (not a mirror) shows it
    assert pixel(centre + [0.1, 0, 0], 4 if orbit else 0)[0] > pixel(centre, 4 if orbit else 0)[0]
