"""What the synthetic rig's sensors write: 12-bit RGGB Bayer frames as DNG or GSRAW.

Sensor model (per photosite of colour c, linear scene value L in [0, 1]):
    electrons  lambda = L * channel_response[c] * full_well_e * exposure_us / reference_exposure_us
    signal     e ~ Poisson(lambda) + Normal(0, read_noise_e)
    digital    DN = clip(round(black_level + k * e), 0, white_level),  k = gain * (white - black) / full_well_e
so, below saturation, mean DN = black + k * lambda and var DN = k^2 * (lambda + read_noise_e^2) + 1/12
(the last term is the rounding). :func:`noise_model` returns exactly these two numbers.

Sampling: photosites with lambda < POISSON_EXACT_BELOW_E draw the Poisson term exactly; brighter ones draw
the whole signal as one Normal(lambda, lambda + read_noise_e^2), which has the same mean and variance
(the mean and variance above hold exactly either way) and differs from the Poisson-plus-read-noise
shape only by a skew of 1 / sqrt(lambda) / (1 + read_noise_e^2 / lambda)^1.5, under 0.13 there.

Two file layouts (read back by :func:`capture.raw.read_raw`, chosen by suffix):
- ``.dng``: written with pidng, uncompressed 12-bit packed, CFAPattern RGGB, BlackLevel, WhiteLevel,
  ColorMatrix1 (XYZ -> camera for D65, i.e. the sensor's channel response times XYZ -> linear sRGB)
  and AsShotNeutral (the channel response), so a raw developer's default white balance is neutral.
  Read back with rawpy (LibRaw), bit-exactly.
- ``.raw`` (GSRAW1): a 32-byte header ``<8sIIIIII`` = magic b"GSRAW1\\0\\0", width, height,
  bit depth, pattern, black level, white level, then width*height uint16 little-endian pixels,
  row-major. The pattern is a uint32 whose four little-endian bytes are the colour indices
  (0 R, 1 G, 2 B) of the 2x2 tile in row-major order, the codes of DNG's CFAPattern: RGGB = 0,1,1,2.

The per-camera frames.csv beside the frames is part of the recording format (capture.recording).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pidng.core import RAW2DNG
from pidng.defs import CalibrationIlluminant, CFAPattern, Orientation, PhotometricInterpretation
from pidng.dng import DNGTags, Tag

from capture.raw import GSRAW_HEADER, GSRAW_MAGIC, RawFormatError

_COLOUR_CODES = {"R": 0, "G": 1, "B": 2}
_TILE_OFFSETS = ((0, 0), (0, 1), (1, 0), (1, 1))
"""(row, column) of the four photosites of a 2x2 tile, in CFA-pattern order."""
POISSON_EXACT_BELOW_E = 30.0
"""Mean electron count under which the Poisson term is sampled exactly (see the module docstring)."""
_RATIONAL_DENOMINATOR = 1_000_000
# CIE XYZ (D65) -> linear sRGB, IEC 61966-2-1.
XYZ_TO_LINEAR_SRGB = np.array([[3.2406, -1.5372, -0.4986],
                               [-0.9689, 1.8758, 0.0415],
                               [0.0557, -0.2040, 1.0570]])


@dataclass(frozen=True)
class SensorModel:
    """Photometric model of one sensor (see the module docstring for the equations)."""

    bit_depth: int = 12
    """Bits per sample of the ADC."""
    black_level: int = 64
    """DN of zero light."""
    full_well_e: float = 9000.0
    """Electrons that fill the DN range at gain 1."""
    read_noise_e: float = 3.0
    """Standard deviation of the read noise, electrons."""
    reference_exposure_us: float = 3000.0
    """Exposure at which a linear value of 1 in the green channel fills the well at gain 1."""
    channel_response: tuple[float, float, float] = (0.55, 1.0, 0.72)
    """Relative sensitivity of the R, G and B photosites to a D65 white."""

    @property
    def white_level(self) -> int:
        return (1 << self.bit_depth) - 1

    def dn_per_electron(self, gain: float) -> float:
        return gain * (self.white_level - self.black_level) / self.full_well_e


def bayer_channels(height: int, width: int, pattern: str = "RGGB") -> np.ndarray:
    """Colour index (0 R, 1 G, 2 B) of every photosite: (H,W) uint8."""
    codes = _pattern_codes(pattern, "bayer_channels")
    tile = np.array(codes, dtype=np.uint8).reshape(2, 2)
    return np.tile(tile, ((height + 1) // 2, (width + 1) // 2))[:height, :width]


def noise_model(linear: float, channel: int, exposure_us: float = 3000.0, gain: float = 1.0,
                sensor: SensorModel = SensorModel()) -> tuple[float, float]:
    """Expected mean and variance in DN of one photosite below saturation."""
    electrons = linear * sensor.channel_response[channel] * sensor.full_well_e * exposure_us
    electrons /= sensor.reference_exposure_us
    k = sensor.dn_per_electron(gain)
    return sensor.black_level + k * electrons, k * k * (electrons + sensor.read_noise_e**2) + 1.0 / 12.0


def mosaic_rggb(linear_rgb: np.ndarray, rng: np.random.Generator, exposure_us: float = 3000.0,
                gain: float = 1.0, sensor: SensorModel = SensorModel()) -> np.ndarray:
    """Linear RGB (H,W,3) float in [0, 1] -> noisy RGGB Bayer frame (H,W) uint16, ``sensor.bit_depth`` bits.

    Negative inputs (interpolation undershoot) count as no light; values past saturation clip at
    the white level. H and W must be even (a whole number of 2x2 tiles).
    """
    image = np.asarray(linear_rgb)
    if image.ndim != 3 or image.shape[2] != 3:
        raise RawFormatError(f"mosaic_rggb: expected linear RGB of shape (H, W, 3), got {image.shape}")
    height, width = image.shape[:2]
    if height % 2 or width % 2 or height == 0 or width == 0:
        raise RawFormatError(f"mosaic_rggb: height and width must be even and positive, got {height}x{width}")
    if not np.all(np.isfinite(image)):
        raise RawFormatError("mosaic_rggb: linear RGB contains NaN or infinity")
    if exposure_us <= 0 or gain <= 0:
        raise RawFormatError(f"mosaic_rggb: exposure_us and gain must be positive, got {exposure_us}, {gain}")
    scale = sensor.full_well_e * exposure_us / sensor.reference_exposure_us
    # Beyond about 3x the full well every value clips anyway; capping keeps Poisson rates finite.
    cap = 3.0 * sensor.full_well_e / gain
    electrons_mean = np.empty((height, width), np.float32)
    for (row, col), code in zip(_TILE_OFFSETS, _pattern_codes("RGGB", "mosaic_rggb"), strict=True):
        np.multiply(image[row::2, col::2, code], sensor.channel_response[code] * scale,
                    out=electrons_mean[row::2, col::2])
    np.clip(electrons_mean, 0.0, cap, out=electrons_mean)
    read = np.float32(sensor.read_noise_e)
    normal = rng.standard_normal((height, width), dtype=np.float32)
    electrons = np.sqrt(electrons_mean + read * read) * normal
    electrons += electrons_mean
    dim = np.flatnonzero(electrons_mean < POISSON_EXACT_BELOW_E)
    if dim.size:
        exact = rng.poisson(electrons_mean.ravel()[dim]).astype(np.float32)
        electrons.ravel()[dim] = exact + read * normal.ravel()[dim]
    # float32 is exact enough: DN values stay below 2^14, far inside its 24-bit mantissa
    dn = electrons
    dn *= np.float32(sensor.dn_per_electron(gain))
    dn += np.float32(sensor.black_level)
    np.rint(dn, out=dn)
    return np.clip(dn, 0, sensor.white_level, out=dn).astype(np.uint16)


def _pattern_codes(pattern: str, where: str) -> tuple[int, int, int, int]:
    if len(pattern) != 4 or any(c not in _COLOUR_CODES for c in pattern):
        raise RawFormatError(f"{where}: Bayer pattern must be 4 letters of R, G, B, got {pattern!r}")
    return tuple(_COLOUR_CODES[c] for c in pattern)


def _check_bayer(bayer: np.ndarray, bit_depth: int, path: Path) -> np.ndarray:
    array = np.asarray(bayer)
    if array.dtype != np.uint16 or array.ndim != 2:
        raise RawFormatError(f"{path}: expected a (H, W) uint16 Bayer array, got {array.dtype} {array.shape}")
    if array.shape[0] % 2 or array.shape[1] % 2 or array.size == 0:
        raise RawFormatError(f"{path}: Bayer height and width must be even and positive, got {array.shape}")
    if int(array.max()) >= 1 << bit_depth:
        raise RawFormatError(f"{path}: Bayer values exceed {bit_depth} bits (max {int(array.max())})")
    return np.ascontiguousarray(array)


def _rational(value: float) -> list[int]:
    return [int(round(value * _RATIONAL_DENOMINATOR)), _RATIONAL_DENOMINATOR]


def write_dng(path: Path, bayer: np.ndarray, sensor: SensorModel = SensorModel(), serial: str = "",
              exposure_us: float | None = None) -> None:
    """Write a 12-bit RGGB Bayer frame (H,W) uint16 as an uncompressed DNG (pidng), same bytes per input."""
    path = Path(path)
    if sensor.bit_depth != 12:
        raise RawFormatError(f"{path}: the DNG writer packs 12-bit samples, sensor has {sensor.bit_depth}")
    array = _check_bayer(bayer, sensor.bit_depth, path)
    height, width = array.shape
    response = np.asarray(sensor.channel_response, dtype=np.float64)
    colour_matrix = np.diag(response / response[1]) @ XYZ_TO_LINEAR_SRGB
    tags = DNGTags()
    tags.set(Tag.ImageWidth, width)
    tags.set(Tag.ImageLength, height)
    tags.set(Tag.TileWidth, width)
    tags.set(Tag.TileLength, height)
    tags.set(Tag.Orientation, Orientation.Horizontal)
    tags.set(Tag.PhotometricInterpretation, PhotometricInterpretation.Color_Filter_Array)
    tags.set(Tag.SamplesPerPixel, 1)
    tags.set(Tag.BitsPerSample, sensor.bit_depth)
    tags.set(Tag.CFARepeatPatternDim, [2, 2])
    tags.set(Tag.CFAPattern, CFAPattern.RGGB)
    tags.set(Tag.BlackLevel, sensor.black_level)
    tags.set(Tag.WhiteLevel, sensor.white_level)
    tags.set(Tag.ColorMatrix1, [_rational(v) for v in colour_matrix.ravel()])
    tags.set(Tag.CalibrationIlluminant1, CalibrationIlluminant.D65)
    tags.set(Tag.AsShotNeutral, [_rational(v) for v in response / response[1]])
    tags.set(Tag.Make, "gsdata")
    tags.set(Tag.Model, "synthetic rig")
    tags.set(Tag.UniqueCameraModel, "gsdata synthetic rig")
    if serial:
        tags.set(Tag.CameraSerialNumber, serial)
    if exposure_us is not None:
        tags.set(Tag.ExposureTime, [[int(round(exposure_us)), 1_000_000]])
    converter = RAW2DNG()
    converter.options(tags, path="", compress=False)
    path.write_bytes(bytes(converter.convert(array)))


def write_raw(path: Path, bayer: np.ndarray, pattern: str = "RGGB", bit_depth: int = 12,
              black_level: int = 64, white_level: int | None = None) -> None:
    """Write a Bayer frame (H,W) uint16 in the GSRAW1 layout (see the module docstring)."""
    path = Path(path)
    array = _check_bayer(bayer, bit_depth, path)
    codes = _pattern_codes(pattern, str(path))
    white = (1 << bit_depth) - 1 if white_level is None else white_level
    header = GSRAW_HEADER.pack(GSRAW_MAGIC, array.shape[1], array.shape[0], bit_depth,
                               int.from_bytes(bytes(codes), "little"), black_level, white)
    path.write_bytes(header + array.astype("<u2").tobytes())
