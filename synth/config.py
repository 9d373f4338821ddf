"""The synthetic rig's config (`gsdata synth-rig` flags)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class SynthRigConfig:
    """What to film: how many subjects, cameras and sentences, at what size, with which faults."""

    subjects: int = 1
    """Subjects to record (each gets its own identity shape and takes)."""
    first_subject: int = 1
    """Number of the first subject (ids S<n>, numbered on from it, as the paper numbers its subjects 1-6)."""
    cameras: int = 4
    """Cameras on the arc (the paper's rig has 16)."""
    sentences: int = 3
    """TIMIT prompts each subject reads (SA1, SA2 first, then seeded SX / SI picks)."""
    width: int = 640
    """Image width in pixels (the paper's rig: 3208)."""
    height: int = 440
    """Image height in pixels (the paper's rig: 2200)."""
    fps: float = 30.0
    """Camera trigger rate."""
    exposure_ms: float = 3.0
    """Exposure time per frame."""
    seed: int = 0
    """Everything random derives from it: the same seed gives the same bytes."""
    faults: str = "none"
    """'all', 'none', or a comma list of dropped-frame, av-sync, truncated-file, mismatched-take,
    missing-camera."""
    raw_format: Literal["dng", "raw"] = "dng"
    """Raw frame files: Adobe DNG (rawpy reads them) or the documented GSRAW layout."""
    supersample: int = 2
    """Antialiasing: subpixels per pixel side when rendering the head."""
    board_poses: int = 40
    """ChArUco board poses in the calibration take (40 spread over the shared volume keep the
    calibration's focal error under 0.1%; see the calibration issue notes)."""
    background_frames: int = 3
    """Frames of the empty rig in the background take."""
    idle_s: float = 0.5
    """Silent frames before and after each sentence."""
    voice: str = "en-us"
    """espeak-ng voice the subjects speak with."""
    tracked: bool = False
    """The speech rig: film only what the speech model reads (sequence takes, one frontal camera at
    tracked_width x tracked_height; --cameras, --width and --height are not used) and supply each take's
    performance with the recording as its tracking, marked source synthetic-ground-truth, so that `gsdata run
    all` trains the speech model without calibrating, matting or tracking (such a root is never released)."""
    tracked_width: int = 160
    """Image width of the speech rig's camera, pixels (>= 64; the wrinkle features read these frames)."""
    tracked_height: int = 110
    """Image height of the speech rig's camera, pixels (>= 64)."""
