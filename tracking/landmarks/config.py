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
    face's forward direction (from the first) and the direction to that camera, to this power (0: once, no
    scaling). dlib's points shift consistently in oblique views; with every oblique camera on one side (CI rig,
    cameras at 45, 22.5 and 0 deg) the raw 3D median error is 4.78 mm at 0, 4.47 at 2, 4.31 at 4, 4.23 at 8.
    Off by default: on the same rig, tracking from the power-8 points fitted a shape that holds the jaw 0.9 deg
    more closed throughout (jaw error 0.65 -> 1.04 deg, vertex error 0.83 -> 0.85 mm), though its rigid pose
    and shape alone were closer to the truth."""
    photo_depth: bool = True
    """Move each 3D landmark along the rays of the views that see the face most squarely to the depth where the
    neighbouring views see the same surface patch (photo_depth.py); the jaw contour only where the first of
    those views has a matte. All 68 points' median error, triangulated -> refined: CI rig (cameras at -45,
    -22.5 and 0 deg working, +22.5 missing; 3 sentences) 4.78 -> 2.17 mm (inner 51: 3.78 -> 1.93 mm);
    16-camera rig (2 sentences) 3.84 -> 1.94 mm. Tracking on the CI rig from refined points (one reference,
    before the mouth mask): vertex error 0.83 -> 0.70 mm, jaw 0.65 -> 0.52 deg."""
    photo_range_mm: float = 15.0
    """Depths searched: the triangulated depth plus or minus this."""
    photo_step_mm: float = 0.5
    """Spacing of the searched depths (a parabola through the peak refines within one step; 0.25 gave the
    same errors on the CI rig)."""
    photo_patch_radius_px: int = 3
    """Half-width in samples of the correlated patch (at the fine scale one reference pixel apart, at the coarse
    one two). On the CI rig radius 1/2/3/4/5 gave all-68 medians of 2.40/2.12/2.18/2.23/2.44 mm (min NCC 0.5):
    a larger patch matches worse on the curved face, a smaller one finds look-alikes. Against a neighbour
    showing another surface (tests/tracking/test_landmarks_photo_depth.py) radius 2 moved 23% of the points
    at min NCC 0.5 and 4% at 0.7, radius 3 6% at 0.5 and 0.7% at 0.6: radius 3 at 0.6 is the safe pair."""
    photo_max_angle_deg: float = 35.0
    """Only views within this angle of the reference view (seen from the face) are matched: adding the CI rig's
    45 deg view to its 22.5 deg one raised the median from 2.23 to 2.75 mm (the patch's perspective changes too
    much that far round)."""
    photo_min_ncc: float = 0.6
    """Correlation peak (mean over views and patch scales) a point needs to move (radius 3: 0.5/0.6 gave
    2.18/2.19 mm on the CI rig; see photo_patch_radius_px for what it guards against)."""
    photo_lip_depth_mm: float = 6.0
    """Each inner-lip point (60-67) may only move to depths (along the reference camera's axis) within this of
    the outer-lip point across the lip from it: with the mouth open, dlib puts the inner lips on the teeth's
    edges, some 10 mm behind the lips, and the patch matches there."""
    photo_references: int = 3
    """Views whose rays the points move along, each with its own dlib points: the refined points are averaged
    over them (the jaw contour's from the first only: each view outlines another line on the face). The first
    is the view that sees the face most squarely, the others must be within photo_reference_angle_deg of it.
    16-camera rig: 1/2/3 references gave 2.03/1.98/1.94 mm over all 68 points."""
    photo_reference_angle_deg: float = 18.0
    """How far (seen from the face) a further reference view may be from the first: on the CI rig, averaging in
    the 22.5 deg view's points raised the median from 2.17 to 2.25 mm (dlib's points drift in oblique views);
    on the 16-camera rig the 15 deg views lowered it."""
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
