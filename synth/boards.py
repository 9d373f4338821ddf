"""Calibration captures of the synthetic rig: ChArUco board views, colour-chart views, background plates.

All images are linear RGB float32 (H,W,3) as the sensor would see them (distortion included), to be
mosaicked by synth.sensor. Planar targets are rendered exactly: the target texture is warped
into a pinhole image by the plane's homography at SUPERSAMPLE x resolution, remapped through the
distortion maps of that finer camera, and box-downsampled (the lens bends the light before the pixels
integrate it); then composited over the camera's background plate. Remapping after the downsample
instead would resample box-filtered edges bilinearly, which moves them by up to ~0.08 px depending on
their sub-pixel phase: on the 4-camera rig that put a common 0.018 px error on the corners of each view.

Ground truth comes from geometry, never from the images: board corners are the board's chessboard
corners projected with cv2.projectPoints (distortion included), with the ids CharucoDetector uses;
no noise is added to them beyond what rendering and the sensor introduce.

Board frame (OpenCV's CharucoBoard): origin at the outer corner of the top-left square, x along the
columns, y along the rows, z = x cross y into the board (away from a viewer who reads it upright).
Colour chart frame: the same convention, origin at the chart's top-left corner.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from capture.calibration.board import Board
from capture.colour_chart import CHART_COLUMNS, CHART_ROWS, macbeth_linear
from synth.cameras import SimCamera

SUPERSAMPLE = 2
PSF_SIGMA_PX = 0.5
"""The lens's point spread, a Gaussian of this standard deviation in sensor pixels."""
TEXELS_PER_SQUARE = 120
BOARD_WHITE = 0.80
BOARD_BLACK = 0.03
MAX_TILT_DEG = 45.0
MAX_SPIN_DEG = 25.0
BOARD_SPREAD_M = (0.15, 0.10, 0.15)
"""Half extent (x, y, z) of the box board centres are drawn from, about the head centre: the working
volume the rig's cameras share (at 1 m their ~30 x 20 deg fields cover about 0.53 x 0.36 m)."""
MIN_VISIBLE_CORNERS = 4
LIGHT_DIRECTION = np.array([0.0, 0.45, 1.0]) / np.linalg.norm([0.0, 0.45, 1.0])
AMBIENT = 0.35
CHART_PATCH_M = 0.04
CHART_GAP_M = 0.01
CHART_SURROUND = 0.02
CHART_TEXELS_PER_M = 2000
CHART_DISTANCE_M = 0.75
CHART_MAX_TILT_DEG = 10.0
RESPONSE_MIXING = 0.08
RESPONSE_GAIN = 0.15
PLATE_BASE = np.array([0.16, 0.18, 0.22])


class BoardSpecError(ValueError):
    """A board description or a render request is not usable."""


@dataclass(frozen=True)
class BoardSpec(Board):
    """The calibration's board description (fields and checks), plus how it looks printed."""

    def albedo(self) -> np.ndarray:
        """The printed board as linear reflectance, (rows*TEXELS_PER_SQUARE, cols*TEXELS_PER_SQUARE) float32."""
        size = (self.squares[0] * TEXELS_PER_SQUARE, self.squares[1] * TEXELS_PER_SQUARE)
        printed = self.cv_board().generateImage(size, marginSize=0, borderBits=1).astype(np.float32) / 255.0
        return BOARD_BLACK + (BOARD_WHITE - BOARD_BLACK) * printed


@dataclass(frozen=True)
class BoardPose:
    """Where the board is for one capture: world_from_board (4,4) and its lighting gradient (2,)."""

    world_from_board: np.ndarray
    gradient: np.ndarray


@dataclass(frozen=True)
class BoardView:
    """One camera's image of one board pose and its ground truth."""

    pose_index: int
    serial: str
    image: np.ndarray
    """Linear RGB (H,W,3) float32."""
    world_from_board: np.ndarray
    corner_ids: np.ndarray
    """(K,) int32 ids of the chessboard corners that project inside the image."""
    corners_px: np.ndarray
    """(K,2) float64 their distorted pixel positions (OpenCV convention)."""
    facing_deg: float
    """Angle between the board's front normal and the direction to the camera."""


@dataclass(frozen=True)
class BoardCapture:
    """A ChArUco calibration capture: the board, its poses and every (pose, camera) view rendered."""

    spec: BoardSpec
    poses: tuple[BoardPose, ...]
    views: tuple[BoardView, ...]


def camera_seed(seed: int, serial: str) -> np.random.Generator:
    """A generator that depends only on (seed, serial), so per-camera output ignores camera order."""
    return np.random.default_rng([seed, zlib.crc32(serial.encode("utf-8"))])


def _rotation(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    rvec = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis) * angle_rad
    return cv2.Rodrigues(rvec)[0]


def _facing_frame(tilt_rng: np.random.Generator, max_tilt_deg: float, max_spin_deg: float) -> np.ndarray:
    """Rotation (3,3) of a target frame that reads upright from +z, tilted and spun at random.

    The tilt axis is horizontal with a uniform heading, so the board turns towards side cameras (about
    the vertical axis) as often as towards high and low ones (about the horizontal axis); the tilt angle
    is uniform in [0, max_tilt_deg]: oblique views are what pin down focal length and distortion.
    """
    upright = np.diag([1.0, -1.0, -1.0])
    spin = _rotation(np.array([0.0, 0.0, 1.0]), math.radians(tilt_rng.uniform(-max_spin_deg, max_spin_deg)))
    heading = tilt_rng.uniform(0.0, 2.0 * math.pi)
    tilt = _rotation(np.array([math.cos(heading), math.sin(heading), 0.0]),
                     math.radians(tilt_rng.uniform(0.0, max_tilt_deg)))
    return tilt @ spin @ upright


def board_poses(spec: BoardSpec, n_poses: int, seed: int = 0,
                head_centre: np.ndarray = np.zeros(3)) -> tuple[BoardPose, ...]:
    """n_poses board poses over the rig's shared working volume.

    The first is centred on the head facing +z squarely (calibration takes it as the world frame);
    the others have their centre anywhere in the box head_centre +- BOARD_SPREAD_M (so their distance to
    each camera varies by +-15 cm too) and are tilted up to MAX_TILT_DEG and spun up to MAX_SPIN_DEG.
    """
    if n_poses < 1:
        raise BoardSpecError(f"board_poses: need at least one pose, got {n_poses}")
    rng = np.random.default_rng(seed)
    width, height = spec.size_m
    spread = np.asarray(BOARD_SPREAD_M)
    poses = []
    for index in range(n_poses):
        R = _facing_frame(rng, MAX_TILT_DEG if index else 0.0, MAX_SPIN_DEG if index else 0.0)
        offset = rng.uniform(-spread, spread) if index else np.zeros(3)
        centre = np.asarray(head_centre, dtype=np.float64) + offset
        pose = np.eye(4)
        pose[:3, :3] = R
        pose[:3, 3] = centre - R @ np.array([width / 2, height / 2, 0.0])
        poses.append(BoardPose(world_from_board=pose, gradient=rng.uniform(-0.08, 0.08, 2)))
    return tuple(poses)


def background_plate(camera: SimCamera, seed: int = 0) -> np.ndarray:
    """The empty rig seen by ``camera``: a smooth grey-blue backdrop, (H,W,3) float32 linear RGB.

    A per-camera tilted gradient times cos^4 vignetting about the principal point; the same
    (camera serial, seed) always gives the same plate.
    """
    rng = camera_seed(seed, camera.serial)
    tint = PLATE_BASE * rng.uniform(0.9, 1.1, 3)
    slope = rng.uniform(-0.15, 0.15, 2)
    u = (np.arange(camera.width) - camera.K[0, 2]) / camera.K[0, 0]
    v = (np.arange(camera.height) - camera.K[1, 2]) / camera.K[1, 1]
    uu, vv = np.meshgrid(u, v)
    span = max(camera.width / camera.K[0, 0], camera.height / camera.K[1, 1])
    gradient = 1.0 + (slope[0] * uu + slope[1] * vv) / span
    vignetting = (1.0 + uu**2 + vv**2) ** -2
    return (tint[None, None, :] * (gradient * vignetting)[..., None]).astype(np.float32)


class _Renderer:
    """Per-camera cache of the distortion maps (they cost more than a render)."""

    def __init__(self, camera: SimCamera):
        self.camera = camera

    @cached_property
    def maps(self) -> tuple[np.ndarray, np.ndarray]:
        return self.camera.scaled(SUPERSAMPLE).distortion_maps()

    def plane(self, texture: np.ndarray, texel_m: float,
              world_from_plane: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Premultiplied colour (H,W,C) and coverage (H,W) of a textured plane, distortion included.

        ``texture`` is (h,w,C) float32 whose texel (i, j) centre lies at plane point
        ((i + 0.5) * texel_m, (j + 0.5) * texel_m, 0).
        """
        fine = self.camera.scaled(SUPERSAMPLE)
        cam_from_plane = self.camera.world_2_cam @ world_from_plane
        half = 0.5 * texel_m
        texel_to_plane = np.array([[texel_m, 0.0, half], [0.0, texel_m, half], [0.0, 0.0, 1.0]])
        homography = fine.K @ cam_from_plane[:3][:, [0, 1, 3]] @ texel_to_plane
        size = (fine.width, fine.height)
        warp = dict(flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        colour = cv2.warpPerspective(texture, homography, size, **warp)
        coverage = cv2.warpPerspective(np.ones(texture.shape[:2], np.float32), homography, size, **warp)
        map_x, map_y = self.maps
        remap = dict(interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        colour = cv2.remap(colour, map_x, map_y, **remap)
        coverage = cv2.remap(coverage, map_x, map_y, **remap)
        if PSF_SIGMA_PX > 0:
            sigma = PSF_SIGMA_PX * SUPERSAMPLE
            colour = cv2.GaussianBlur(colour, (0, 0), sigma)
            coverage = cv2.GaussianBlur(coverage, (0, 0), sigma)
        coarse = (self.camera.width, self.camera.height)
        colour = cv2.resize(colour, coarse, interpolation=cv2.INTER_AREA)
        coverage = cv2.resize(coverage, coarse, interpolation=cv2.INTER_AREA)
        return colour.reshape(coverage.shape + (-1,)), coverage


def _composite(plate: np.ndarray, colour: np.ndarray, coverage: np.ndarray) -> np.ndarray:
    return (plate * (1.0 - coverage[..., None]) + colour).astype(np.float32)


def _in_front(camera: SimCamera, world_from_plane: np.ndarray, extent_m: tuple[float, float]) -> bool:
    w, h = extent_m
    outline = np.array([[0, 0, 0, 1], [w, 0, 0, 1], [w, h, 0, 1], [0, h, 0, 1]], dtype=np.float64)
    depth = (camera.world_2_cam @ world_from_plane @ outline.T)[2]
    return bool(np.all(depth > 0.05))


def facing_angle_deg(camera: SimCamera, world_from_plane: np.ndarray, extent_m: tuple[float, float]) -> float:
    """Angle (deg) between a plane's front normal (-z of its frame) and the ray to the camera."""
    centre = world_from_plane @ np.array([extent_m[0] / 2, extent_m[1] / 2, 0.0, 1.0])
    to_camera = camera.centre - centre[:3]
    front = -world_from_plane[:3, 2]
    cosine = float(front @ to_camera / np.linalg.norm(to_camera))
    return math.degrees(math.acos(max(-1.0, min(1.0, cosine))))


def _board_texture(spec: BoardSpec, pose: BoardPose) -> np.ndarray:
    """Albedo times Lambertian light and a mild linear gradient across the board, (h,w,3) float32."""
    albedo = spec.albedo()
    front = -pose.world_from_board[:3, 2]
    lambert = AMBIENT + (1.0 - AMBIENT) * max(0.0, float(front @ LIGHT_DIRECTION))
    rows, cols = albedo.shape
    x = (np.arange(cols) + 0.5) / cols - 0.5
    y = (np.arange(rows) + 0.5) / rows - 0.5
    shading = lambert * (1.0 + pose.gradient[0] * x[None, :] + pose.gradient[1] * y[:, None])
    return np.repeat((albedo * shading)[..., None], 3, axis=2).astype(np.float32)


def iter_board_views(spec: BoardSpec, cameras: Sequence[SimCamera], poses: Sequence[BoardPose],
                     seed: int = 0) -> Iterator[BoardView]:
    """Render every (pose, camera) view where the camera sees the board's front, pose by pose.

    A camera sees a pose when the whole board is in front of it, the front faces it (angle < 90 deg)
    and at least MIN_VISIBLE_CORNERS corners project inside the image. Streams, to bound memory.
    """
    renderers = [_Renderer(c) for c in cameras]
    plates = {c.serial: background_plate(c, seed) for c in cameras}
    corners = spec.corners()
    corners_h = np.hstack([corners, np.ones((len(corners), 1))])
    texel_m = spec.square_length_m / TEXELS_PER_SQUARE
    for index, pose in enumerate(poses):
        texture = _board_texture(spec, pose)
        world_corners = (pose.world_from_board @ corners_h.T).T[:, :3]
        for renderer in renderers:
            camera = renderer.camera
            facing = facing_angle_deg(camera, pose.world_from_board, spec.size_m)
            if facing >= 90.0 or not _in_front(camera, pose.world_from_board, spec.size_m):
                continue
            uv = camera.project(world_corners)
            inside = np.all((uv >= 0) & (uv <= [camera.width - 1, camera.height - 1]), axis=1)
            if inside.sum() < MIN_VISIBLE_CORNERS:
                continue
            colour, coverage = renderer.plane(texture, texel_m, pose.world_from_board)
            yield BoardView(pose_index=index, serial=camera.serial,
                            image=_composite(plates[camera.serial], colour, coverage),
                            world_from_board=pose.world_from_board,
                            corner_ids=np.flatnonzero(inside).astype(np.int32), corners_px=uv[inside],
                            facing_deg=facing)


def render_board_views(spec: BoardSpec, cameras: Sequence[SimCamera], n_poses: int,
                       seed: int = 0) -> BoardCapture:
    """Pose the board n_poses times over the working volume and render every view that sees it."""
    poses = board_poses(spec, n_poses, seed)
    return BoardCapture(spec=spec, poses=poses, views=tuple(iter_board_views(spec, cameras, poses, seed)))


@dataclass(frozen=True)
class ColourResponse:
    """A camera's colour response in linear light: observed = gains * (matrix @ scene)."""

    matrix: np.ndarray
    """(3,3) channel mixing, rows summing to 1 (neutral stays neutral before the gains)."""
    gains: np.ndarray
    """(3,) per-channel gain."""

    @property
    def combined(self) -> np.ndarray:
        """The whole response as one (3,3) matrix, diag(gains) @ matrix."""
        return np.diag(self.gains) @ self.matrix

    def apply(self, rgb: np.ndarray) -> np.ndarray:
        """Scene linear RGB (...,3) -> what this camera records (...,3), same dtype."""
        rgb = np.asarray(rgb)
        return (rgb @ self.combined.T.astype(rgb.dtype)).astype(rgb.dtype)


def colour_response(serial: str, seed: int = 0) -> ColourResponse:
    """A camera's seeded colour response: mixing near identity (+-8%) and gains within +-15%."""
    rng = camera_seed(seed + 1, serial)
    matrix = np.eye(3) + rng.uniform(-RESPONSE_MIXING, RESPONSE_MIXING, (3, 3)) * (1.0 - np.eye(3))
    matrix /= matrix.sum(axis=1, keepdims=True)
    return ColourResponse(matrix=matrix, gains=rng.uniform(1.0 - RESPONSE_GAIN, 1.0 + RESPONSE_GAIN, 3))


@dataclass(frozen=True)
class ChartView:
    """One camera's image of the colour chart and its ground truth."""

    serial: str
    image: np.ndarray
    """Linear RGB (H,W,3) float32, the camera's colour response applied."""
    scene: np.ndarray
    """The same view before the camera's colour response (what the rig writer films)."""
    world_from_chart: np.ndarray
    response: ColourResponse
    patch_centres_px: np.ndarray
    """(24,2) distorted pixel positions of the patch centres (OpenCV convention)."""
    patch_half_px: float
    """Half the smallest patch side in the image, pixels (a safe sampling window)."""


def chart_layout() -> tuple[np.ndarray, tuple[float, float]]:
    """Patch centres in the chart frame (24,2) metres, row by row, and the chart size (w, h)."""
    pitch = CHART_PATCH_M + CHART_GAP_M
    cols, rows = np.meshgrid(np.arange(CHART_COLUMNS), np.arange(CHART_ROWS))
    centres = np.stack([CHART_GAP_M + cols.ravel() * pitch + CHART_PATCH_M / 2,
                        CHART_GAP_M + rows.ravel() * pitch + CHART_PATCH_M / 2], axis=1)
    return centres, (CHART_COLUMNS * pitch + CHART_GAP_M, CHART_ROWS * pitch + CHART_GAP_M)


def _chart_texture() -> np.ndarray:
    centres, (width, height) = chart_layout()
    texel_m = 1.0 / CHART_TEXELS_PER_M
    cols, rows = round(width / texel_m), round(height / texel_m)
    texture = np.full((rows, cols, 3), CHART_SURROUND, dtype=np.float32)
    half = round(CHART_PATCH_M / 2 / texel_m)
    for centre, colour in zip(centres, macbeth_linear(), strict=True):
        c, r = round(centre[0] / texel_m), round(centre[1] / texel_m)
        texture[r - half:r + half, c - half:c + half] = colour
    return texture


def render_colour_charts(cameras: Sequence[SimCamera], seed: int = 0) -> list[ChartView]:
    """Hold the ColorChecker in front of each camera (CHART_DISTANCE_M along its axis, tilted <= 10 deg)."""
    texture = _chart_texture()
    centres, extent = chart_layout()
    views = []
    for camera in cameras:
        rng = camera_seed(seed + 2, camera.serial)
        cam_2_world = np.linalg.inv(camera.world_2_cam)
        # Read upright by this camera: chart x along camera x, chart y along camera y, then tilted.
        tilt = _rotation(rng.normal(size=3), math.radians(rng.uniform(0.0, CHART_MAX_TILT_DEG)))
        R = cam_2_world[:3, :3] @ tilt
        middle = camera.centre + CHART_DISTANCE_M * camera.view_direction()
        pose = np.eye(4)
        pose[:3, :3] = R
        pose[:3, 3] = middle - R @ np.array([extent[0] / 2, extent[1] / 2, 0.0])
        colour, coverage = _Renderer(camera).plane(texture, 1.0 / CHART_TEXELS_PER_M, pose)
        response = colour_response(camera.serial, seed)
        scene = _composite(background_plate(camera, seed), colour, coverage)
        centres_h = np.column_stack([centres, np.zeros(len(centres)), np.ones(len(centres))])
        world_centres = (pose @ centres_h.T).T[:, :3]
        half_px = CHART_PATCH_M / 2 * camera.K[0, 0] / (CHART_DISTANCE_M + extent[0]) * math.cos(
            math.radians(CHART_MAX_TILT_DEG))
        views.append(ChartView(serial=camera.serial, image=response.apply(scene), scene=scene, world_from_chart=pose,
                               response=response, patch_centres_px=camera.project(world_centres),
                               patch_half_px=float(half_px)))
    return views
