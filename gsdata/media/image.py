"""Image and matte files: the one decoder and encoder every stage uses (OpenCV underneath, RGB order above).

Mattes: a single-channel PNG (8 or 16 bit) is the alpha; a PNG with an alpha channel (grey + alpha or
RGBA) carries it in that channel. Any other layout is refused, naming the file: a 3-channel picture is
not a matte, and guessing which channel is alpha would silently use a colour channel.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np


class ImageFileError(ValueError):
    """An image or matte file that cannot be used; the message names the file and what was expected."""


def read_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file; ImageFileError naming it when missing or undecodable."""
    image = read_rgb_if_any(path)
    if image is None:
        raise ImageFileError(f"{path}: not a readable image")
    return image


def read_rgb_if_any(path: Path) -> np.ndarray | None:
    """(H, W, 3) uint8 RGB, or None when the file is missing (a dropped frame) or undecodable. The file's
    existence is checked first, so OpenCV prints no warning for an expected gap."""
    import cv2
    import numpy as np

    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR) if Path(path).is_file() else None
    return None if bgr is None else np.ascontiguousarray(bgr[..., ::-1])


def read_alpha(path: Path) -> np.ndarray | None:
    """(H, W) float32 alpha in [0, 1] of a matte PNG (module docstring), or None when the file is missing or
    undecodable; ImageFileError when it decodes to something that is not a matte."""
    import cv2
    import numpy as np

    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if Path(path).is_file() else None
    if raw is None:
        return None
    if raw.ndim == 3:
        if raw.shape[2] not in (2, 4):
            raise ImageFileError(f"{path}: matte has {raw.shape[2]} channels, expected 1 (alpha) or an alpha channel")
        raw = raw[..., -1]
    if raw.dtype not in (np.uint8, np.uint16):
        raise ImageFileError(f"{path}: matte samples are {raw.dtype}, expected 8-bit or 16-bit")
    return raw.astype(np.float32) / float(np.iinfo(raw.dtype).max)


def encode_png(image: np.ndarray, where: Path | str, compression: int | None = None) -> bytes:
    """PNG bytes of an (H, W) grey or (H, W, 3) RGB / (H, W, 4) RGBA uint8 or uint16 image."""
    import cv2

    if image.ndim == 3:
        code = {3: cv2.COLOR_RGB2BGR, 4: cv2.COLOR_RGBA2BGRA}.get(image.shape[2])
        if code is None:
            raise ImageFileError(f"{where}: cannot write a {image.shape[2]}-channel PNG")
        image = cv2.cvtColor(image, code)
    params = [cv2.IMWRITE_PNG_COMPRESSION, compression] if compression is not None else []
    ok, data = cv2.imencode(".png", image, params)
    if not ok:
        raise OSError(f"{where}: OpenCV could not encode the PNG")
    return data.tobytes()


def write_png(path: Path, image: np.ndarray, compression: int | None = None) -> None:
    """Write ``image`` (see :func:`encode_png`) to ``path``, its folder made as needed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(encode_png(image, path, compression))


def write_alpha(path: Path, alpha: np.ndarray) -> None:
    """8-bit single-channel matte PNG of (H, W) alpha in [0, 1]."""
    import numpy as np

    write_png(path, np.round(np.clip(alpha, 0, 1) * 255).astype(np.uint8))
