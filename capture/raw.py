"""Reading raw Bayer frames as rig software writes them: Adobe DNG (via rawpy) or GSRAW.

GSRAW1 (docs/recording-format.md): a 32-byte header ``<8sIIIIII`` = magic b"GSRAW1\\0\\0", width,
height, bit depth, pattern, black level, white level, then width*height uint16 little-endian
pixels, row-major. The pattern is a uint32 whose four little-endian bytes are the colour indices
(0 R, 1 G, 2 B) of the 2x2 tile in row-major order (DNG's CFAPattern codes: RGGB = 0,1,1,2).
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rawpy

GSRAW_MAGIC = b"GSRAW1\0\0"
GSRAW_HEADER = struct.Struct("<8sIIIIII")


class RawFormatError(ValueError):
    """A raw frame file is malformed or truncated (the message names the file)."""


@dataclass(frozen=True)
class RawFrame:
    """A Bayer frame as read from disk: bayer (H,W) uint16 and how to interpret it."""

    bayer: np.ndarray
    pattern: str
    black_level: int
    white_level: int
    bit_depth: int


def read_raw(path: Path) -> RawFrame:
    """Read a Bayer frame from a .dng (via rawpy) or a .raw (GSRAW1) file."""
    path = Path(path)
    if path.suffix.lower() not in (".dng", ".raw"):
        raise RawFormatError(f"{path}: unknown raw frame suffix {path.suffix!r}, expected .dng or .raw")
    return read_raw_bytes(path.read_bytes(), path)


def read_raw_bytes(data: bytes, path: Path) -> RawFrame:
    """Decode the bytes of a raw frame file (`path` gives the kind and names it in errors)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".dng":
        return _checked(_read_dng(data, path), path)
    if suffix == ".raw":
        return _checked(_read_gsraw(data, path), path)
    raise RawFormatError(f"{path}: unknown raw frame suffix {Path(path).suffix!r}, expected .dng or .raw")


BAYER_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")


def _checked(frame: RawFrame, path: Path) -> RawFrame:
    """``frame`` if its header values can be demosaiced, else RawFormatError naming ``path``."""
    height, width = frame.bayer.shape if frame.bayer.ndim == 2 else (0, 0)
    if width < 2 or height < 2:
        raise RawFormatError(f"{path}: image size {width}x{height}; a Bayer frame needs at least 2x2 photosites")
    if frame.pattern not in BAYER_PATTERNS:
        raise RawFormatError(f"{path}: Bayer pattern {frame.pattern!r}; expected one of {', '.join(BAYER_PATTERNS)}")
    if not 1 <= frame.bit_depth <= 16:
        raise RawFormatError(f"{path}: bit depth {frame.bit_depth}; expected 1 to 16")
    if not frame.black_level < frame.white_level <= 65535:
        raise RawFormatError(f"{path}: white level {frame.white_level} must be above the black level "
                             f"{frame.black_level} and at most 65535")
    return frame


_TIFF_TYPES = {1: 1, 3: 2, 4: 4, 16: 8}
"""Byte size of the TIFF field types an image-data extent can use (BYTE, SHORT, LONG, LONG8)."""
_EXTENTS = ((273, 279), (324, 325))
"""(offsets tag, byte counts tag): StripOffsets/StripByteCounts and TileOffsets/TileByteCounts."""
_SUB_IFDS = 330


def _dng_extent_problem(data: bytes) -> str | None:
    """Walk the DNG's TIFF structure (every IFD, SubIFDs included) and say what is cut short, or None.

    LibRaw reads a truncated file until it runs out and prints "Unexpected end of file" on stderr; this
    finds the same damage first and names it.
    """
    if len(data) < 8 or data[:4] not in (b"II*\0", b"MM\0*"):
        return f"not a TIFF/DNG file (header {data[:4]!r}, {len(data)} bytes)"
    order = "<" if data[:2] == b"II" else ">"

    def unpack(fmt: str, offset: int) -> tuple:
        size = struct.calcsize(order + fmt)
        if offset < 0 or offset + size > len(data):
            raise EOFError(offset + size)
        return struct.unpack_from(order + fmt, data, offset)

    def values(kind: int, count: int, inline: int) -> list[int]:
        width = _TIFF_TYPES[kind]
        offset = inline if width * count <= 4 else unpack("I", inline)[0]
        fmt = {1: "B", 2: "H", 4: "I", 8: "Q"}[width]
        return list(unpack(f"{count}{fmt}", offset))

    todo, seen = [unpack("I", 4)[0]], set()
    try:
        while todo:
            ifd = todo.pop()
            if ifd == 0 or ifd in seen:
                continue
            seen.add(ifd)
            (n,) = unpack("H", ifd)
            tags = {}
            for k in range(n):
                tag, kind, count = unpack("HHI", ifd + 2 + 12 * k)
                if kind in _TIFF_TYPES:
                    tags[tag] = (kind, count, ifd + 2 + 12 * k + 8)
            for offsets_tag, counts_tag in _EXTENTS:
                if offsets_tag in tags and counts_tag in tags:
                    for start, length in zip(values(*tags[offsets_tag]), values(*tags[counts_tag])):
                        if start + length > len(data):
                            return (f"truncated: image data at bytes {start}-{start + length} of IFD at {ifd}, "
                                    f"but the file has {len(data)} bytes")
            if _SUB_IFDS in tags:
                todo.extend(values(*tags[_SUB_IFDS]))
            todo.append(unpack("I", ifd + 2 + 12 * n)[0])
    except EOFError as end:
        return f"truncated: its TIFF structure needs byte {end.args[0]}, but the file has {len(data)} bytes"
    return None


def _read_dng(data: bytes, path: Path) -> RawFrame:
    problem = _dng_extent_problem(data)
    if problem is not None:
        raise RawFormatError(f"{path}: not a readable DNG: {problem}")
    try:
        with rawpy.imread(io.BytesIO(data)) as raw:
            bayer = raw.raw_image_visible.copy()
            desc = raw.color_desc.decode("ascii")
            pattern = "".join(desc[i] for i in raw.raw_pattern.ravel())
            blacks = set(raw.black_level_per_channel)
            white = int(raw.white_level)
    except rawpy.LibRawError as error:
        raise RawFormatError(f"{path}: not a readable DNG (truncated or corrupt): {error}") from error
    if len(blacks) != 1:
        raise RawFormatError(f"{path}: per-channel black levels {sorted(blacks)} are not supported")
    return RawFrame(bayer=bayer.astype(np.uint16), pattern=pattern, black_level=int(blacks.pop()),
                    white_level=white, bit_depth=white.bit_length())


def _read_gsraw(data: bytes, path: Path) -> RawFrame:
    if len(data) < GSRAW_HEADER.size:
        raise RawFormatError(f"{path}: truncated GSRAW1 header ({len(data)} of {GSRAW_HEADER.size} bytes)")
    magic, width, height, bit_depth, pattern_code, black, white = GSRAW_HEADER.unpack_from(data)
    if magic != GSRAW_MAGIC:
        raise RawFormatError(f"{path}: bad magic {magic!r}, expected {GSRAW_MAGIC!r}")
    expected = GSRAW_HEADER.size + 2 * width * height
    if len(data) != expected:
        kind = "truncated" if len(data) < expected else "trailing bytes after"
        raise RawFormatError(f"{path}: {kind} pixel data: {len(data)} bytes, expected {expected} "
                             f"for {width}x{height}")
    letters = "RGB"
    codes = pattern_code.to_bytes(4, "little")
    if any(c > 2 for c in codes):
        raise RawFormatError(f"{path}: bad Bayer pattern code {pattern_code:#010x}")
    bayer = np.frombuffer(data, dtype="<u2", offset=GSRAW_HEADER.size).reshape(height, width)
    return RawFrame(bayer=bayer.astype(np.uint16), pattern="".join(letters[c] for c in codes),
                    black_level=black, white_level=white, bit_depth=bit_depth)
