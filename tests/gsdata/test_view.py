"""`gsdata view`: the viser scene of the demo's sequence (cameras, mesh) in headless Chromium, stopped by
Ctrl-C; the 3DGS PLY reader and the binding-frame pose of splats."""

from __future__ import annotations

import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from browser import chrome, screenshot
from conftest import DEMO_SUBJECT

from gsdata.geometry.binding import face_frames
from gsdata.layout import Layout
from gsdata.records.cameras import read_cameras_json
from gsdata.records.sequence import read_sequence_meta
from gsdata.view.scene import avatar_ply
from gsdata.view.splats import posed, read_splats

START_S = 120


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _lines(proc: subprocess.Popen) -> queue.Queue:
    q: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [q.put(line) for line in proc.stdout], daemon=True).start()
    return q


def _wait_for(q: queue.Queue, text: str, seen: list[str]) -> str:
    deadline = time.monotonic() + START_S
    while time.monotonic() < deadline:
        try:
            line = q.get(timeout=1)
        except queue.Empty:
            continue
        seen.append(line)
        if text in line:
            return line
    raise AssertionError(f"no {text!r} in {seen}")


@pytest.mark.slow
def test_view_shows_the_cameras_and_the_tracked_mesh(demo_run: Path, tmp_path: Path):
    root = demo_run / "data"
    layout = Layout(root)
    meta = read_sequence_meta(layout, DEMO_SUBJECT, "SA1")
    cameras = [c for c in read_cameras_json(layout.cameras_file(DEMO_SUBJECT)) if c in meta.cameras]
    port = _free_port()
    exe = Path(sys.executable).with_name("gsdata")
    proc = subprocess.Popen([str(exe), "view", str(root), "--port", str(port)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=os.environ.copy())
    seen: list[str] = []
    try:
        lines = _lines(proc)
        scene = _wait_for(lines, f"scene {DEMO_SUBJECT}/SA1", seen)
        url = _wait_for(lines, "open http://127.0.0.1:", seen).split("open ")[1].split(" ")[0]
        assert url == f"http://127.0.0.1:{port}"
        assert f"{len(cameras)} cameras" in scene and f"x {meta.n_frames} frames" in scene, scene
        assert ("splats from" in scene) == (avatar_ply(layout, DEMO_SUBJECT) is not None), scene  # when trained
        driver = chrome(1280, 800)
        try:
            driver.get(url)
            _wait_for(lines, "client 0 connected", seen)
            deadline = time.monotonic() + 60
            webgl = False
            while not webgl and time.monotonic() < deadline:
                webgl = driver.execute_script(
                    "return [...document.querySelectorAll('canvas')].some("
                    "c => c.width > 0 && !!(c.getContext('webgl2') || c.getContext('webgl')))")
                time.sleep(0.5)
            assert webgl, "the viewer page has no WebGL canvas"
            assert "Connected" in driver.execute_script("return document.body.textContent")  # viser's status
            time.sleep(3)
            screenshot(driver, tmp_path / "view_demo.png")
        finally:
            driver.quit()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0, seen
    finally:
        if proc.poll() is None:
            proc.kill()


def _write_ply(path: Path, xyz: np.ndarray, binding: np.ndarray, log_scale: float) -> None:
    from plyfile import PlyData, PlyElement

    names = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
             "rot_0", "rot_1", "rot_2", "rot_3"]
    rows = np.zeros(len(xyz), dtype=[(n, "f4") for n in names] + [("binding_0", "i4")])
    for i, n in enumerate("xyz"):
        rows[n] = xyz[:, i]
    rows["scale_0"] = rows["scale_1"] = rows["scale_2"] = log_scale
    rows["rot_0"] = 1.0
    rows["binding_0"] = binding
    PlyData([PlyElement.describe(rows, "vertex")]).write(str(path))


def test_splats_ride_on_their_faces(tmp_path: Path):
    # Face 0: a right triangle with legs of 2 in the z = 0 plane, shifted by x + 1: k = 2, centroid (5/3, 2/3, 0).
    vertices = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [5, 5, 5]], float) + [1, 0, 0]
    faces = np.array([[0, 1, 2], [1, 3, 2]])
    R, k, T = face_frames(vertices, faces)
    assert np.allclose(R[0] @ R[0].T, np.eye(3)) and np.isclose(k[0], 2.0)
    assert np.allclose(T[0], [1 + 2 / 3, 2 / 3, 0])
    _write_ply(tmp_path / "point_cloud.ply", np.array([[0.0, 0, 0], [0.5, 0, 0]]), np.array([0, 0]), np.log(0.1))
    splats = read_splats(tmp_path / "point_cloud.ply")
    means, cov = posed(splats, vertices, faces)
    assert np.allclose(means[0], T[0]) and np.allclose(means[1], T[0] + 2 * 0.5 * R[0][:, 0])
    assert np.allclose(cov[0], np.eye(3) * (2 * 0.1) ** 2, atol=1e-6)
    # moving the mesh moves the splats with it
    moved, _ = posed(splats, vertices + [0, 0, 1], faces)
    assert np.allclose(moved - means, [0, 0, 1], atol=1e-6)


def test_the_viewer_scene_holds_a_handle_per_thing_and_follows_the_slider(tmp_path: Path):
    from gsdata.geometry.camera import CalibratedCamera, opencv_pose
    from gsdata.view.config import ViewConfig
    from gsdata.view.scene import Mesh, SequenceScene
    from gsdata.view.server import Viewer

    K = np.array([[500.0, 0, 320], [0, 500, 220], [0, 0, 1]])
    w2c = np.eye(4)
    w2c[2, 3] = 1.0
    cameras = {"cam0": CalibratedCamera(640, 440, K, np.zeros(5), opencv_pose(w2c)),
               "cam1": CalibratedCamera(640, 440, K, np.zeros(5), opencv_pose(w2c @ np.diag([-1.0, 1, -1, 1])))}
    vertices = np.zeros((3, 4, 3), np.float32)
    vertices[:, 1, 0] = vertices[:, 2, 1] = vertices[:, 3, 2] = 0.1
    vertices[2] += 0.5  # the last frame moves
    scene = SequenceScene("S1", "SA1", 3, 30.0, cameras, np.zeros((3, 68, 3)), Mesh(vertices, np.array([[0, 1, 2]]),
                          np.arange(3)), None, None, [])
    viewer = Viewer(Layout(tmp_path), scene, ViewConfig(port=_free_port()))
    try:
        assert set(viewer.frustums) == {"cam0", "cam1"} and viewer.mesh is not None and viewer.landmarks is not None
        first = viewer.mesh
        viewer.slider.value = 2
        deadline = time.monotonic() + 5
        while viewer.mesh is first and time.monotonic() < deadline:
            time.sleep(0.05)
        assert viewer.mesh is not first  # the slider re-posed the mesh
        assert "2 cameras, mesh 4 vertices x 3 frames, 68 landmarks, no splats" in viewer.summary()
    finally:
        viewer.stop()
