"""The landmark stage's config (`gsdata landmarks` flags and the [landmarks] config section)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class LandmarksConfig:
    """How 68-point landmarks are found per view, triangulated and smoothed."""

    models_dir: Path | None = None
    """Folder with shape_predictor_68_face_landmarks.dat (default: face-recognition-models' data)."""
    downscale: int = 1
    """Pyramid level the detector and predictor read (1, 2 or 4); points are written at full resolution."""
    upsample: tuple[int, ...] = (0, 1)
    """dlib detector upsamplings tried in turn until one finds a face (each doubles the image)."""
    detector_threshold: float = 0.0
    """dlib detector score a face box needs."""
    max_track_gap: int = 6
    """A frame the detector misses borrows the box of the nearest detected frame at most this many frames away."""
    spread_scale: float = 0.02
    """Point confidence falls to 0.61 when the nudged fits of a point spread by this fraction of the box size."""
    min_confidence: float = 0.15
    """2D points below this confidence are not triangulated."""
    ransac_threshold_px: float = 5.0
    """Reprojection error (full-resolution pixels) under which a view is an inlier of a 3D point."""
    min_views: int = 2
    """Inlier views a 3D point needs."""
    oblique_power: float = 0.0
    """Triangulate twice: the second time, each view's point confidences are scaled by the cosine between the
    face's forward direction (from the first) and the direction to that camera, to this power (0: once, no
    scaling). dlib's points shift consistently in oblique views; with every oblique camera on one side (CI rig,
    cameras at 45, 22.5 and 0 deg) the raw 3D median error is 4.78 mm at 0, 4.47 at 2, 4.31 at 4, 4.23 at 8.
    Off by default: on the same rig, tracking from the power-8 points fitted a shape that holds the jaw 0.9 deg
    more closed throughout (jaw error 0.65 -> 1.04 deg, vertex error 0.83 -> 0.85 mm), though its rigid pose
    and shape alone were closer to the truth."""
    refit_missing_views: bool = True
    """Refit the 68 points of views where the detector missed inside the box of the head projected from the
    other views."""
    sheet_frame: int | None = None
    """Frame drawn on the contact sheet (default: the middle frame)."""
    min_cutoff_hz: float = 1.5
    """One-euro filter: cutoff at rest for all points but the lips."""
    beta: float = 30.0
    """One-euro filter: how fast the cutoff rises with speed (per m/s) for all points but the lips."""
    lips_min_cutoff_hz: float = 4.0
    """One-euro filter cutoff at rest for the lip points (48-67): higher, so speech does not lag."""
    lips_beta: float = 150.0
    """One-euro filter speed coefficient for the lip points."""
    d_cutoff_hz: float = 1.0
    """One-euro filter: cutoff of the speed estimate."""
