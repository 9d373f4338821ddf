"""The landmark stage's config (`gsdata landmarks` flags and the [landmarks] config section)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class DetectionConfig:
    """How dlib finds the face and its 68 points in each view (per camera, frame by frame)."""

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


@dataclass(frozen=True)
class LandmarksConfig:
    """How 68-point landmarks are found per view, triangulated and smoothed."""

    detection: DetectionConfig = field(default_factory=DetectionConfig)
    """Per-camera detection (the `landmarks` step reads only this group)."""
    min_confidence: float = 0.15
    """2D points below this confidence are not triangulated."""
    ransac_threshold_px: float = 5.0
    """Reprojection error (full-resolution pixels) under which a view is an inlier of a 3D point."""
    min_views: int = 2
    """Inlier views a 3D point needs."""
    oblique_power: float = 0.0
    """Triangulate twice: the second time, each view's point confidences are scaled by the cosine between the
    face's forward direction (from the first) and the direction to that camera, to this power (>= 0; 0: once,
    no scaling)."""
    photo_depth: bool = True
    """Move each 3D landmark along the rays of the views that see the face most squarely to the depth where the
    neighbouring views see the same surface patch (photo_depth.py); the jaw contour only where the first of
    those views has a matte."""
    photo_range_mm: float = 15.0
    """Depths searched: the triangulated depth plus or minus this."""
    photo_step_mm: float = 0.5
    """Spacing of the searched depths, mm (a parabola through the correlation peak refines within one step)."""
    photo_patch_radius_px: int = 3
    """Half-width in samples of the correlated patch (at the fine scale one reference pixel apart, at the coarse
    one two): larger matches worse on the curved face, smaller finds look-alikes."""
    photo_max_angle_deg: float = 35.0
    """Only views within this angle (degrees, seen from the face) of the reference view are matched."""
    photo_min_ncc: float = 0.6
    """Correlation peak (mean over views and patch scales, in [-1, 1]) a point needs to move."""
    photo_lip_depth_mm: float = 6.0
    """Each inner-lip point (60-67) may only move to depths (along the reference camera's axis) within this of
    the outer-lip point across the lip from it: with the mouth open, dlib puts the inner lips on the teeth's
    edges, some 10 mm behind the lips, and the patch matches there."""
    photo_references: int = 3
    """Views whose rays the points move along, each with its own dlib points: the refined points are averaged
    over them (the jaw contour's from the first only: each view outlines another line on the face). The first
    is the view that sees the face most squarely, the others must be within photo_reference_angle_deg of it."""
    photo_reference_angle_deg: float = 18.0
    """How far (degrees, seen from the face) a further reference view may be from the first."""
    photo_max_neighbours: int = 4
    """Views matched per frame at most (the closest in angle to the reference)."""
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
