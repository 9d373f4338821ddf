"""The tracking stage's config (`gsdata track` flags and the [track] config section).

Defaults follow VHAP's staging (landmark rigid -> landmark all -> colour and silhouette -> sequential
per-frame -> global temporal), scaled to run on a CPU: fewer steps, half-resolution images.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from gsdata.config import runtime_field


@dataclass(frozen=True)
class ModelConfig:
    """The head model tracking fits: all that the `flame-model` step reads."""

    flame_dir: Path | None = None
    """FLAME folder (generic_model.pkl or flame2023.pkl, FLAME_masks.pkl, landmark_embedding.npy); also
    $GSDATA_FLAME_DIR. Required for tracking. The synthetic rig's head is such a folder (OUT/flame of
    `gsdata synth-rig OUT`, what CI and the demo use), and every output made with it says so."""
    teeth: bool = True
    """Add GaussianAvatars' teeth (and subdivide them) to a FLAME model that has none."""


@dataclass(frozen=True)
class SequenceConfig:
    """Sequential per-frame tracking, its global refinement and QA: read by the `track` step, not by
    `track-subject`."""

    frame_steps: int = 30
    """Steps per frame of sequential tracking, started from the previous frame (time per frame in proportion)."""
    global_epochs: int = 1
    """Epochs of the global temporal refinement over all frames of a sequence (0 turns it off)."""
    global_batch: int = 8
    """Frames per window of the global refinement (windows overlap by half)."""
    global_steps: int = 2
    """Steps per window and epoch of the global refinement."""
    frame_lr_scale: float = 2.0
    """Learning rates of sequential tracking as a multiple of the rates below (a frame has few steps to follow
    the motion since the previous one; the rates decay to lr_final_scale within them)."""
    global_lr_scale: float = 0.05
    """Learning rates of the global refinement as a fraction of the rates below (it polishes, it does not move)."""
    qa_lmk_px: float = 10.0
    """Frames whose mean landmark reprojection error (full-resolution pixels) exceeds this are flagged."""
    qa_silhouette_iou: float = 0.9
    """Frames whose silhouette IoU with the mattes falls below this are flagged."""
    qa_photo: float = 0.08
    """Frames whose mean absolute colour error exceeds this are flagged."""
    sheet_frame: int | None = None
    """Frame drawn on the overlay contact sheet (default: the middle frame)."""


@dataclass(frozen=True)
class ExportConfig:
    """The GaussianAvatars export: all that the `track-export` step reads."""

    val_camera: str | None = None
    """Camera of the GaussianAvatars val split, held out of its train split (default: the most frontal one)."""


@dataclass(frozen=True)
class TrackConfig:
    """How FLAME is fitted to a subject's sequences. The groups below are what each tracking step is keyed by
    (flame-model: model; track-subject: the fields here; track: these and sequence; track-export: export)."""

    model: ModelConfig = field(default_factory=ModelConfig)
    """The head model."""
    n_shape: int | None = None
    """Shape components fitted (default: all the model has; 300 for FLAME)."""
    n_expr: int | None = None
    """Expression components fitted (default: all the model has; 100 for FLAME)."""
    downscale: int = 2
    """Image pyramid level (1, 2 or 4) the silhouette and colour terms compare against."""
    shape_frames: int = 8
    """Frames per subject, spread over its sequences, on which shape is fitted (then held fixed); the subject
    stage's time grows in proportion."""
    rigid_steps: int = 100
    """Steps of the rigid stage (rotation + translation from the 3D landmarks)."""
    landmark_steps: int = 200
    """Steps of the landmark stage on the shape frames (shape, joints, expression)."""
    silhouette_steps: int = 40
    """Steps of each silhouette-only round on the shape frames (before colour: the mattes are unbiased where
    the detector's landmarks are not)."""
    silhouette_sigmas_px: tuple[float, ...] = (3.0,)
    """Soft-silhouette widths of the silhouette rounds, coarse to fine (pyramid-image pixels, > 0)."""
    sigma_px: float = 0.7
    """Soft-silhouette width of the colour and tracking stages (pyramid-image pixels)."""
    texture_steps: int = 20
    """Steps fitting only the per-vertex albedo and SH lighting, the geometry held (VHAP's "rgb texture")."""
    photo_steps: int = 80
    """Steps of the colour + silhouette stage on the shape frames (shape, texture, lighting, all per-frame)."""
    photo_rounds: int = 5
    """Rounds of (albedo re-sampled at the current geometry, texture steps, colour steps): each round's albedo
    is registered to a better geometry than the last. Each round costs ~1/6 of the subject stage."""
    photo_lr_scale: float = 1.0
    """Learning rates of the subject's colour stage as a fraction of the rates below (it starts from the
    landmark and silhouette fit; larger steps let the albedo and the geometry trade misalignment)."""
    lr_pose: float = 5e-3
    """Adam learning rate of rotation and joint rotations (radians)."""
    lr_translation: float = 1e-3
    """Adam learning rate of translation (metres)."""
    lr_expr: float = 2e-2
    """Adam learning rate of expression coefficients."""
    lr_shape: float = 1e-2
    """Adam learning rate of shape coefficients."""
    lr_shape_photo: float = 8e-2
    """Adam learning rate of shape coefficients in the subject's colour rounds (the images, not the detector's
    biased points, fix shape there). The landmark stage keeps lr_shape."""
    lr_texture: float = 2e-2
    """Adam learning rate of the per-vertex albedo and the SH lighting."""
    lr_final_scale: float = 0.05
    """Each stage's learning rates decay exponentially to this fraction of their start."""
    w_landmark: float = 1.0
    """Weight of the 2D landmark reprojection term (per view, confidence weighted, in pixels^2 / 100)."""
    w_landmark_photo: float = 0.1
    """Weight of the 2D landmark term once colour and silhouette take over: the detector's points are biased
    by a few pixels, the images are not."""
    w_landmark_contour: float = 0.0
    """Factor on the 2D weight of the 17 jaw-contour points (iBUG 0-16), in [0, 1]: the detector puts them on the
    outline each camera sees while the embedding holds them at fixed mesh points, so the silhouette fits the
    outline instead."""
    w_landmark_3d: float = 1.0
    """Weight of the 3D landmark term (triangulated points, in mm^2 / 10)."""
    landmark_offsets: bool = True
    """Fit, in the subject's colour rounds, one 3D offset per landmark (in the head's frame, shared by every
    frame) between the model's landmark embedding and where the 2D detector puts that point, then hold them
    while tracking: the detector's constant disagreement with the embedding stops pulling shape and
    expression, and its frame-to-frame motion still constrains them."""
    w_landmark_offset: float = 1e-3
    """Weight of the L2 prior on the landmark offsets (mm^2, mean over landmarks)."""
    lr_landmark_offset: float = 1e-3
    """Adam learning rate of the landmark offsets (metres)."""
    w_silhouette: float = 0.5
    """Weight of the silhouette term (squared alpha difference against the matte) in the silhouette rounds; a
    strong weight turns the head to fit the outline of a still-wrong shape."""
    w_silhouette_photo: float = 0.5
    """Weight of the silhouette term once colour takes over (the subject's colour rounds and tracking)."""
    w_photo: float = 30.0
    """Weight of the photometric term (mean absolute colour difference over covered pixels), VHAP's 30."""
    w_shape_reg: float = 1e-3
    """Weight of the L2 prior on shape coefficients (unit-variance components)."""
    w_expr_reg: float = 1e-2
    """Weight of the L2 prior on expression coefficients (VHAP's 1e-2)."""
    w_joint_reg: float = 1e-1
    """Weight of the L2 prior on neck, jaw and eye rotations (radians^2)."""
    w_smooth: float = 1.0
    """Weight of the temporal term: squared frame-to-frame change (sequential) or acceleration (global) of
    pose, joints and expression."""
    sequence: SequenceConfig = field(default_factory=SequenceConfig)
    """Per-frame tracking of every sequence."""
    export: ExportConfig = field(default_factory=ExportConfig)
    """The GaussianAvatars export."""
    threads: int = runtime_field(0)
    """torch threads per item; 0 = the item's share of the cores (all of them for a lone track-subject,
    one each when --jobs items run at once on as many cores)."""
