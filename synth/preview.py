"""Pictures of a synthetic recording for people: one frame from every camera, and the mouth
opening over time against the word timings (drawn with OpenCV: no plotting dependency)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

from capture.demosaic import demosaic, linear_to_srgb8
from capture.raw import read_raw
from capture.recording import RecordingLayout, read_frames_csv
from gsdata.media.image import write_png
from synth.motion import mouth_opening_from
from synth.truth import TruthLayout


def develop(path: Path) -> np.ndarray:
    """A raw frame file as 8-bit sRGB (BGR order, for cv2.imwrite), grey-world balanced: a
    preview, not the colour-corrected frames ingest writes."""
    raw = read_raw(path)
    rgb = demosaic(raw.bayer, raw.pattern, raw.black_level, raw.white_level)
    means = rgb.reshape(-1, 3).mean(axis=0)
    rgb = rgb * (means.mean() / np.maximum(means, 1e-6))
    return cv2.cvtColor(linear_to_srgb8(rgb), cv2.COLOR_RGB2BGR)


def contact_sheet(rec: RecordingLayout, take: str, serials: list[str], frame: int, tile_width: int = 320) -> np.ndarray:
    """Frame `frame` of `take` from every camera, labelled, in a grid (missing ones marked)."""
    tiles = []
    for serial in serials:
        tile = None
        csv = rec.frames_csv(take, serial)
        if csv.exists():
            rows = read_frames_csv(csv)
            if rows:
                row = rows[min(frame, len(rows) - 1)]
                try:
                    tile = develop(rec.camera_dir(take, serial) / row.file)
                except (OSError, ValueError):
                    tile = None
        if tile is None:
            tile = np.full((int(tile_width * 0.69), tile_width, 3), 40, np.uint8)
            cv2.putText(tile, "no frame", (20, tile.shape[0] // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 255), 2)
        scale = tile_width / tile.shape[1]
        tile = cv2.resize(tile, (tile_width, int(round(tile.shape[0] * scale))), interpolation=cv2.INTER_AREA)
        cv2.putText(tile, serial, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
        tiles.append(tile)
    height = max(t.shape[0] for t in tiles)
    tiles = [np.pad(t, ((0, height - t.shape[0]), (0, 0), (0, 0))) for t in tiles]
    cols = min(4, len(tiles))
    rows = math.ceil(len(tiles) / cols)
    blank = np.zeros_like(tiles[0])
    grid = [np.hstack(tiles[r * cols:(r + 1) * cols] + [blank] * (cols - len(tiles[r * cols:(r + 1) * cols])))
            for r in range(rows)]
    return np.vstack(grid)


def mouth_plot(truth: TruthLayout, take: str, width: int = 1000, height: int = 300) -> np.ndarray:
    """Mouth opening per frame (jaw + lips) with the spoken words' spans underneath."""

    flame = np.load(truth.flame(take))
    timings = json.loads(truth.timings(take).read_text())
    opening = mouth_opening_from(flame["jaw_pose"], flame["expr"])
    times = flame["frame_times_s"]
    img = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 50, width - 10, 20, height - 70
    t0, t1 = float(times[0]), float(times[-1]) if len(times) > 1 else float(times[0]) + 1.0
    top_value = max(float(opening.max()), 1e-3)

    def x(t: float) -> int:
        return int(left + (t - t0) / (t1 - t0) * (right - left))

    def y(v: float) -> int:
        return int(bottom - v / top_value * (bottom - top))

    cv2.line(img, (left, bottom), (right, bottom), (0, 0, 0), 1)
    cv2.line(img, (left, top), (left, bottom), (0, 0, 0), 1)
    for i, w in enumerate(timings["words"]):
        xa, xb = x(w["start_s"]), x(w["end_s"])
        shade = (235, 225, 205) if i % 2 == 0 else (215, 235, 215)
        cv2.rectangle(img, (xa, top), (xb, bottom), shade, -1)
        cv2.putText(img, w["word"], (xa, bottom + 18 + 16 * (i % 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (60, 60, 60), 1)
    points = np.array([[x(float(t)), y(float(v))] for t, v in zip(times, opening)], np.int32)
    cv2.polylines(img, [points], False, (180, 40, 40), 2, lineType=cv2.LINE_AA)
    cv2.putText(img, f"{take}: mouth opening vs words (spoken {timings['spoken_id']})", (left, 14),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    return img


def write_previews(out: Path, rec: RecordingLayout, truth: TruthLayout, sequence_takes: list[str],
                   serials: list[str]) -> list[Path]:
    """OUT/preview/cameras.png (the middle frame of the first take, every camera) and one
    mouth_<take>.png per sequence take; returns the paths written."""
    folder = Path(out) / "preview"
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    if sequence_takes:
        first = sequence_takes[0]
        n = len(np.load(truth.flame(first))["frame_times_s"])
        path = folder / "cameras.png"
        write_png(path, contact_sheet(rec, first, serials, n // 2)[..., ::-1])
        written.append(path)
    for take in sequence_takes:
        path = folder / f"mouth_{take}.png"
        write_png(path, mouth_plot(truth, take)[..., ::-1])
        written.append(path)
    return written
