"""The viser server: builds the scene of a `SequenceScene`, a timeline slider and a play toggle
that move the mesh, landmarks, splats and every frustum's image to the same frame."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from PIL import Image

from gsdata.geometry.camera import CalibratedCamera
from gsdata.geometry.pose import quaternion_from_rotation
from gsdata.layout import Layout
from gsdata.view.config import ViewConfig
from gsdata.view.scene import SequenceScene
from gsdata.view.splats import posed


def _say(text: str) -> None:
    print(f"gsdata view: {text}", flush=True)


class Viewer:
    """The scene handles on the server side, one per thing shown."""

    def __init__(self, layout: Layout, scene: SequenceScene, config: ViewConfig) -> None:
        import viser

        self.layout, self.scene, self.config = layout, scene, config
        self.server = viser.ViserServer(host=config.host, port=config.port, verbose=False)
        self.server.on_client_connect(lambda client: _say(f"client {client.client_id} connected"))
        self.frustums = {serial: self._frustum(serial, c) for serial, c in scene.cameras.items()}
        self._aim()
        self.mesh = self.landmarks = self.splats = None
        n = max(scene.n_frames, 1)
        self.slider = self.server.gui.add_slider("frame", min=0, max=n - 1, step=1, initial_value=0)
        self.play = self.server.gui.add_checkbox("play", initial_value=False)
        self.server.gui.add_markdown("\n\n".join([f"**{scene.subject} / {scene.sequence}**", *scene.notes]))
        self.slider.on_update(lambda _: self.show(int(self.slider.value)))
        self.show(0)

    @property
    def url(self) -> str:
        return f"http://{self.config.host}:{self.server.get_port()}"

    def _aim(self) -> None:
        """World up from the cameras' (OpenCV: y down) axes; the first view from behind the rig, at its target."""
        cams = list(self.scene.cameras.values())
        if not cams:
            return
        up = -np.mean([c.world_2_cam.matrix[1, :3] for c in cams], axis=0)
        up /= max(float(np.linalg.norm(up)), 1e-9)
        centres = np.array([c.centre for c in cams])
        target = (self.scene.mesh.vertices[0].mean(axis=0) if self.scene.mesh is not None
                  else np.zeros(3))
        self.server.scene.set_up_direction(tuple(float(x) for x in up))
        camera = self.server.initial_camera
        camera.up = tuple(float(x) for x in up)
        camera.look_at = tuple(float(x) for x in target)
        camera.position = tuple(float(x) for x in target + 1.8 * (centres.mean(axis=0) - target) + 0.3 * up)

    def _frustum(self, serial: str, camera: CalibratedCamera):
        cam_2_world = camera.world_2_cam.as_cam_2_world().matrix
        fy = camera.K[1, 1]
        return self.server.scene.add_camera_frustum(
            f"/cameras/{serial}", fov=float(2 * np.arctan(camera.height / (2 * fy))),
            aspect=camera.width / camera.height, scale=self.config.frustum_scale,
            thickness=self.config.frustum_scale / 40,
            wxyz=quaternion_from_rotation(cam_2_world[:3, :3]), position=cam_2_world[:3, 3])

    def _image(self, serial: str, frame: int) -> np.ndarray | None:
        path: Path = self.layout.image(self.scene.subject, self.scene.sequence, serial, frame, self.config.downscale)
        return np.asarray(Image.open(path).convert("RGB")) if path.is_file() else None

    def show(self, frame: int) -> None:
        """Every handle to `frame` (re-adding a node under its name replaces it in the client)."""
        sc, scene = self.server.scene, self.scene
        with self.server.atomic():
            for serial, handle in self.frustums.items():
                image = self._image(serial, frame)
                if image is not None:
                    handle.image = image
            vertices = None
            if scene.mesh is not None and len(scene.mesh.vertices):
                row = int(np.clip(np.searchsorted(scene.mesh.frames, frame), 0, len(scene.mesh.frames) - 1))
                vertices = scene.mesh.vertices[row]
                self.mesh = sc.add_mesh_simple("/tracked/mesh", vertices, scene.mesh.faces, color=(200, 170, 150))
            if scene.landmarks is not None and frame < len(scene.landmarks):
                points = scene.landmarks[frame]
                points = points[np.isfinite(points).all(axis=1)]
                self.landmarks = sc.add_point_cloud("/tracked/landmarks", points.astype(np.float32),
                                                    colors=(255, 40, 40), point_size=0.004)
            if scene.splats is not None:
                means, covariances = posed(scene.splats, vertices, None if scene.mesh is None else scene.mesh.faces)
                self.splats = sc.add_gaussian_splats("/avatar/splats", means, covariances,
                                                     scene.splats.rgb.astype(np.float32),
                                                     scene.splats.opacity[:, None].astype(np.float32))

    def summary(self) -> str:
        s = self.scene
        mesh = (f"mesh {s.mesh.vertices.shape[1]} vertices x {len(s.mesh.frames)} frames" if self.mesh is not None
                else "no mesh")
        lmk = f"{len(s.landmarks[0])} landmarks" if self.landmarks is not None else "no landmarks"
        splats = f"{len(s.splats.means)} splats from {s.splats_file}" if self.splats is not None else "no splats"
        return f"scene {s.subject}/{s.sequence}: {len(self.frustums)} cameras, {mesh}, {lmk}, {splats}"

    def run(self) -> None:
        """Play when asked, until Ctrl-C (KeyboardInterrupt is left to the caller)."""
        fps = self.config.fps or self.scene.fps or 30.0
        while True:
            time.sleep(1.0 / fps)
            if self.play.value and self.scene.n_frames > 1:
                self.slider.value = (int(self.slider.value) + 1) % self.scene.n_frames

    def stop(self) -> None:
        self.server.stop()
