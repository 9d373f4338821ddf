"""Gaussian PLY IO: round trip, and byte-for-byte GaussianAvatars' save_ply layout."""

from __future__ import annotations

import struct

import pytest
import torch

from training.splat import Gaussians
from training.splat.ply import PlyFormatError, encode_ply, read_ply, write_ply


def _avatar_gaussians(n: int = 5, k: int = 16) -> Gaussians:
    g = torch.Generator().manual_seed(0)
    return Gaussians(means=torch.randn(n, 3, generator=g), log_scales=torch.randn(n, 3, generator=g),
                     quats=torch.randn(n, 4, generator=g), opacity_logits=torch.randn(n, generator=g),
                     sh=torch.randn(n, k, 3, generator=g), binding=torch.arange(n, dtype=torch.int32) * 7)


def _gaussian_avatars_bytes(g: Gaussians) -> bytes:
    """What GaussianAvatars' save_ply writes, built by hand: its attribute order, all float32,
    features transposed to channel-major before flattening, binding as a float column."""
    n, k = g.sh.shape[0], g.sh.shape[1]
    names = ["x", "y", "z", "nx", "ny", "nz"] + [f"f_dc_{i}" for i in range(3)]
    names += [f"f_rest_{i}" for i in range(3 * (k - 1))] + ["opacity"]
    names += [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)] + ["binding_0"]
    header = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {n}\n"
    header += "".join(f"property float {name}\n" for name in names) + "end_header\n"
    f_dc = g.sh[:, :1].transpose(1, 2).flatten(1)
    f_rest = g.sh[:, 1:].transpose(1, 2).flatten(1)
    rows = torch.cat([g.means, torch.zeros(n, 3), f_dc, f_rest, g.opacity_logits[:, None], g.log_scales, g.quats,
                      g.binding[:, None].float()], 1)
    return header.encode("ascii") + b"".join(struct.pack(f"<{rows.shape[1]}f", *row.tolist()) for row in rows)


def test_writes_gaussian_avatars_bytes_exactly():
    g = _avatar_gaussians()
    assert encode_ply(g) == _gaussian_avatars_bytes(g)


def test_reads_gaussian_avatars_file(tmp_path):
    g = _avatar_gaussians(k=4)
    path = tmp_path / "point_cloud.ply"
    path.write_bytes(_gaussian_avatars_bytes(g))
    back = read_ply(path)
    for name in ("means", "log_scales", "quats", "opacity_logits", "sh"):
        assert torch.equal(getattr(back, name), getattr(g, name)), name
    assert back.binding.dtype == torch.int32 and torch.equal(back.binding, g.binding)
    assert back.sh_degree == 1


@pytest.mark.parametrize("k, bound", [(1, False), (9, True), (16, False)])
def test_round_trip(tmp_path, k, bound):
    g = _avatar_gaussians(n=11, k=k)
    if not bound:
        g = Gaussians(means=g.means, log_scales=g.log_scales, quats=g.quats, opacity_logits=g.opacity_logits, sh=g.sh)
    write_ply(tmp_path / "g.ply", g)
    back = read_ply(tmp_path / "g.ply")
    assert torch.equal(back.sh, g.sh) and torch.equal(back.means, g.means) and torch.equal(back.quats, g.quats)
    assert (back.binding is None) == (not bound)
    head = (tmp_path / "g.ply").read_bytes().split(b"end_header")[0].decode()
    assert ("binding_0" in head) == bound and "property float f_dc_0" in head


def test_rgb_is_written_as_degree_zero_sh(tmp_path):
    rgb = torch.tensor([[0.0, 0.5, 1.0]])
    g = Gaussians(means=torch.zeros(1, 3), log_scales=torch.zeros(1, 3), quats=torch.tensor([[1.0, 0, 0, 0]]),
                  opacity_logits=torch.zeros(1), rgb=rgb)
    write_ply(tmp_path / "g.ply", g)
    back = read_ply(tmp_path / "g.ply")
    assert back.sh.shape == (1, 1, 3)
    assert torch.allclose(back.sh[:, 0] * 0.28209479177387814 + 0.5, rgb, atol=1e-6)


def test_bad_files_name_the_problem(tmp_path):
    path = tmp_path / "mesh.ply"
    header = ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
              "end_header\n")
    path.write_text(header + "0 0 0\n")
    with pytest.raises(PlyFormatError, match="mesh.ply.*missing"):
        read_ply(path)
    (tmp_path / "junk.ply").write_bytes(b"not a ply")
    with pytest.raises(PlyFormatError, match="junk.ply"):
        read_ply(tmp_path / "junk.ply")
    g = _avatar_gaussians(n=3, k=4)
    data = bytearray(_gaussian_avatars_bytes(g))
    data[-4:] = struct.pack("<f", float("nan"))
    (tmp_path / "nan.ply").write_bytes(bytes(data))
    with pytest.raises(PlyFormatError, match="vertex 2"):
        read_ply(tmp_path / "nan.ply")
