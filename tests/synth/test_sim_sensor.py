from __future__ import annotations

import numpy as np
import pytest
import rawpy

from capture.raw import GSRAW_MAGIC, RawFormatError, read_raw
from synth.sensor import (
    SensorModel,
    bayer_channels,
    mosaic_rggb,
    noise_model,
    write_dng,
    write_raw,
)


@pytest.fixture
def bayer() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 4096, (44, 64)).astype(np.uint16)


def test_dng_round_trips_bit_exactly_through_rawpy(tmp_path, bayer):
    path = tmp_path / "frame.dng"
    write_dng(path, bayer, serial="222200008", exposure_us=3000.0)
    with rawpy.imread(str(path)) as raw:
        assert np.array_equal(raw.raw_image_visible, bayer)
        assert raw.white_level == 4095 and list(raw.black_level_per_channel) == [64] * 4
    frame = read_raw(path)
    assert np.array_equal(frame.bayer, bayer) and frame.bayer.dtype == np.uint16
    assert (frame.pattern, frame.black_level, frame.white_level, frame.bit_depth) == ("RGGB", 64, 4095, 12)


def test_gsraw_round_trips_and_has_the_documented_header(tmp_path, bayer):
    path = tmp_path / "frame.raw"
    write_raw(path, bayer, black_level=64)
    data = path.read_bytes()
    assert data[:8] == GSRAW_MAGIC
    assert np.frombuffer(data[8:32], "<u4").tolist() == [64, 44, 12, 0x02010100, 64, 4095]
    assert len(data) == 32 + 2 * bayer.size
    frame = read_raw(path)
    assert np.array_equal(frame.bayer, bayer)
    assert (frame.pattern, frame.black_level, frame.white_level, frame.bit_depth) == ("RGGB", 64, 4095, 12)


@pytest.mark.parametrize("suffix", [".dng", ".raw"])
def test_truncated_files_raise_naming_the_file(tmp_path, bayer, suffix):
    path = tmp_path / f"cut{suffix}"
    (write_dng if suffix == ".dng" else write_raw)(path, bayer)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 100])
    with pytest.raises(RawFormatError, match="cut"):
        read_raw(path)
    path.write_bytes(data[:20])
    with pytest.raises(RawFormatError, match="cut"):
        read_raw(path)


def test_a_truncated_dng_is_named_before_libraw_reads_it(tmp_path, bayer, capfd):
    """The DNG's TIFF structure is walked first: the error says which bytes are missing, and LibRaw never
    gets to print its own "Unexpected end of file" on stderr."""
    path = tmp_path / "cut.dng"
    write_dng(path, bayer)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(RawFormatError, match=rf"cut\.dng: .*truncated: image data .* file has {len(data) // 2} bytes"):
        read_raw(path)
    path.write_bytes(data[:20])
    with pytest.raises(RawFormatError, match="truncated: its TIFF structure needs byte"):
        read_raw(path)
    path.write_bytes(b"JUNK" + data[4:])
    with pytest.raises(RawFormatError, match="not a TIFF/DNG file"):
        read_raw(path)
    assert capfd.readouterr().err == ""


def test_bad_inputs_are_refused(tmp_path, bayer):
    with pytest.raises(RawFormatError, match="12 bits"):
        write_raw(tmp_path / "a.raw", np.full((4, 4), 5000, np.uint16))
    with pytest.raises(RawFormatError, match="uint16"):
        write_dng(tmp_path / "a.dng", bayer.astype(np.int32))
    with pytest.raises(RawFormatError, match="suffix"):
        read_raw(tmp_path / "a.tiff")
    (tmp_path / "bad.raw").write_bytes(b"NOTRAW00" + bytes(24))
    with pytest.raises(RawFormatError, match="magic"):
        read_raw(tmp_path / "bad.raw")
    with pytest.raises(RawFormatError, match="even"):
        mosaic_rggb(np.zeros((3, 4, 3)), np.random.default_rng(0))


def test_mosaic_layout_is_rggb():
    image = np.zeros((4, 4, 3))
    image[..., 0], image[..., 1], image[..., 2] = 0.2, 0.5, 0.8
    quiet = SensorModel(read_noise_e=0.0, full_well_e=1e9)
    out = mosaic_rggb(image, np.random.default_rng(0), sensor=quiet)
    expected = [noise_model(v, c, sensor=quiet)[0] for c, v in enumerate((0.2, 0.5, 0.8))]
    channels = bayer_channels(4, 4)
    assert channels[:2, :2].tolist() == [[0, 1], [1, 2]]
    for c in range(3):
        assert np.all(np.abs(out[channels == c] - expected[c]) <= 1)


def test_flat_field_statistics_follow_the_noise_model():
    sensor = SensorModel()
    height, width, level = 400, 400, 0.3
    for exposure_us, gain in ((3000.0, 1.0), (1500.0, 2.0)):
        flat = np.full((height, width, 3), level, np.float32)
        out = mosaic_rggb(flat, np.random.default_rng(7), exposure_us=exposure_us, gain=gain, sensor=sensor)
        channels = bayer_channels(height, width)
        for c in range(3):
            samples = out[channels == c].astype(np.float64)
            mean, variance = noise_model(level, c, exposure_us, gain, sensor)
            n = samples.size
            assert abs(samples.mean() - mean) < 4 * np.sqrt(variance / n)
            # The sample variance's relative standard error is sqrt(2 / n).
            assert abs(samples.var(ddof=1) / variance - 1.0) < 4 * np.sqrt(2.0 / n)


def test_saturation_and_black_clip():
    image = np.zeros((4, 4, 3))
    image[:2] = 3.0
    image[2:] = -0.5
    out = mosaic_rggb(image, np.random.default_rng(0), sensor=SensorModel(read_noise_e=0.0))
    assert np.all(out[:2] == 4095) and np.all(out[2:] == 64)


def test_same_seed_same_bytes(tmp_path):
    image = np.random.default_rng(3).uniform(0, 1, (40, 60, 3))
    for name in ("a", "b"):
        write_dng(tmp_path / f"{name}.dng", mosaic_rggb(image, np.random.default_rng(11)))
    assert (tmp_path / "a.dng").read_bytes() == (tmp_path / "b.dng").read_bytes()
    other = mosaic_rggb(image, np.random.default_rng(12))
    assert not np.array_equal(other, read_raw(tmp_path / "a.dng").bayer)


def test_raw_developer_defaults_come_out_neutral(tmp_path):
    grey = np.full((64, 64, 3), 0.4, np.float32)
    path = tmp_path / "grey.dng"
    write_dng(path, mosaic_rggb(grey, np.random.default_rng(0), sensor=SensorModel(read_noise_e=0.0, full_well_e=1e7)))
    with rawpy.imread(str(path)) as raw:
        linear = raw.postprocess(use_camera_wb=True, gamma=(1, 1), no_auto_bright=True, output_bps=16)
        default = raw.postprocess()
    assert np.allclose(linear[8:-8, 8:-8].reshape(-1, 3).mean(0) / 65535, 0.4, atol=0.01)
    means = default[8:-8, 8:-8].reshape(-1, 3).mean(0)
    assert means.max() - means.min() < 2.0


