"""Contact sheets: a few frames of every camera with its matte or its 2D landmarks drawn over."""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from gsdata.layout import Layout


def sheet_frames(n_frames: int, count: int) -> list[int]:
    """`count` frame indices spread evenly over 0..n_frames-1."""
    if n_frames <= 0:
        return []
    return sorted({int(round(x)) for x in np.linspace(0, n_frames - 1, min(count, n_frames))})


def _frame(layout: Layout, s: str, q: str, camera: str, frame: int) -> Image.Image | None:
    for scale in (4, 2, 1):
        path = layout.image(s, q, camera, frame, downscale=scale)
        if path.is_file():
            return Image.open(path).convert("RGB")
    return None


def _grid(rows: list[list[Image.Image | None]], tile: int) -> Image.Image | None:
    cells = [im for row in rows for im in row if im is not None]
    if not cells:
        return None
    h = max(round(im.height * tile / im.width) for im in cells)
    sheet = Image.new("RGB", (tile * max(len(r) for r in rows), h * len(rows)), (40, 40, 40))
    for r, row in enumerate(rows):
        for c, im in enumerate(row):
            if im is not None:
                sheet.paste(im.resize((tile, h)), (c * tile, r * h))
    return sheet


def matte_sheet(layout: Layout, s: str, q: str, cameras: list[str], frames: list[int], tile: int) -> Image.Image | None:
    """Each camera a row, each frame a tile: the frame dimmed where the matte says background."""
    rows = []
    for camera in cameras:
        row: list[Image.Image | None] = []
        for f in frames:
            image, path = _frame(layout, s, q, camera, f), layout.matte(s, q, camera, f)
            if image is None or not path.is_file():
                row.append(None)
                continue
            with Image.open(path) as matte:
                full = 65535.0 if matte.mode.startswith("I") else 255.0
                alpha = np.asarray(matte.convert("F").resize(image.size, Image.BILINEAR), np.float32)
            alpha = np.clip(alpha / full, 0, 1)
            rgb = np.asarray(image, np.float32)
            shown = rgb * (0.25 + 0.75 * alpha[..., None]) + np.array([0, 60, 0]) * (1 - alpha[..., None])
            row.append(Image.fromarray(np.clip(shown, 0, 255).astype(np.uint8)))
        rows.append(row)
    return _grid(rows, tile)


def landmark_sheet(layout: Layout, s: str, q: str, cameras: list[str], frames: list[int], widths: dict[str, int],
                   tile: int) -> Image.Image | None:
    """Each camera a row: the detected 68 points (full-resolution pixels in the npz) over the frame;
    frames whose detection failed get a red border."""
    rows = []
    for camera in cameras:
        path = layout.landmarks_2d(s, q, camera)
        if not path.is_file():
            continue
        with np.load(path, allow_pickle=False) as npz:
            points, status = npz["points"], npz["status"]
        row: list[Image.Image | None] = []
        for f in frames:
            image = _frame(layout, s, q, camera, f)
            if image is None or f >= len(points):
                row.append(None)
                continue
            scale = image.width / widths.get(camera, image.width)
            draw = ImageDraw.Draw(image)
            r = max(1.0, image.width / 200)
            for x, y in points[f] * scale:
                if np.isfinite(x) and x >= 0:
                    draw.ellipse((x - r, y - r, x + r, y + r), fill=(255, 220, 0))
            if str(status[f]) != "detected":
                draw.rectangle((0, 0, image.width - 1, image.height - 1), outline=(220, 0, 0), width=int(3 * r))
            row.append(image)
        rows.append(row)
    return _grid(rows, tile)
