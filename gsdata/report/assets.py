"""The report's own copies of what its pages show (so the folder opens anywhere, offline):
full pictures, thumbnails, audio re-encoded as 16-bit PCM WAV."""

from __future__ import annotations

import io
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from gsdata import atomic
from gsdata.report.html import Figure

VIDEO = (".mp4", ".webm")


@dataclass
class Assets:
    """Files under `folder` (the pages live there too); names are relative to it."""

    folder: Path
    thumb_px: int

    def path(self, name: str) -> Path:
        path = self.folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        return path

    def _fresh(self, src: Path, dst: Path) -> bool:
        return dst.is_file() and dst.stat().st_mtime >= src.stat().st_mtime

    def picture(self, src: Path, name: str, caption: str) -> Figure:
        """Copy `src` to full/NAME and a thumbnail to thumb/NAME.jpg (videos are copied only)."""
        full = self.path(f"full/{name}")
        if not self._fresh(src, full):
            shutil.copyfile(src, full)
        if src.suffix.lower() in VIDEO:
            return Figure(f"full/{name}", f"full/{name}", caption, video=True)
        thumb_name = f"thumb/{os.path.splitext(name)[0]}.jpg"
        thumb = self.path(thumb_name)
        if not self._fresh(src, thumb):
            with Image.open(src) as im:
                im = im.convert("RGB")
                im.thumbnail((self.thumb_px, self.thumb_px))
                buf = io.BytesIO()
                im.save(buf, "JPEG", quality=85)
            atomic.write_bytes(thumb, buf.getvalue(), fsync=False)
        return Figure(thumb_name, f"full/{name}", caption)

    def image(self, image: Image.Image, name: str, caption: str) -> Figure:
        """A picture made by the report itself (saved as PNG, then thumbnailed)."""
        src = self.path(f"made/{name}")
        buf = io.BytesIO()
        image.save(buf, "PNG")
        atomic.write_bytes(src, buf.getvalue(), fsync=False)
        return self.picture(src, name, caption)

    def audio(self, rate: int, samples: np.ndarray, name: str) -> str:
        """Mono samples in [-1, 1] as a 16-bit WAV every browser plays."""
        from scipy.io import wavfile

        buf = io.BytesIO()
        wavfile.write(buf, rate, (np.clip(samples, -1, 1) * 32767).astype(np.int16))
        atomic.write_bytes(self.path(f"audio/{name}"), buf.getvalue(), fsync=False)
        return f"audio/{name}"
