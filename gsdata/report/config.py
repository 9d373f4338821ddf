"""The report's typed config."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class ReportConfig:
    """How `gsdata report` draws its pages."""

    thumb_px: int = 640
    """Longest side (pixels) of the thumbnails shown on the pages; each links to the full picture. 64-4096."""
    sheet_frames: int = 6
    """Frames per camera in the matte and landmark contact sheets (evenly spaced over the sequence). 1-64."""
    sheet_tile_px: int = 200
    """Width (pixels) of one tile of a contact sheet. 32-1024."""
    max_rows: int = 200
    """Rows of a metric table before it is cut (the rest is counted, not shown): keeps big roots fast."""
