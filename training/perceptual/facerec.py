"""dlib's face-recognition ResNet (dlib_face_recognition_resnet_model_v1.dat) ported to torch.

The .dat file is dlib's own serialisation of its `anet_type` (dnn_face_recognition_ex.cpp), read here
without dlib: integers are a length byte (0x80 = negative) plus little-endian bytes, floats a mantissa and
a base-2 exponent in that integer code, strings a length and bytes, bools one ASCII digit, and tensors
(version 2) four dims plus raw little-endian float32. The network is written bottom-up: the input layer
first, then each layer's details (con_4, affine_, relu_, max_pool_2, avg_pool_2, add_prev_, fc_2) with
add_layer's training state after it. Tag and skip wrappers carry nothing, so the residual wiring comes
from anet_type, and the parsed layer sequence is checked against it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from training.perceptual.vgg import check_images
from training.perceptual.weights import WeightFileError

FACEREC_DAT = "dlib_face_recognition_resnet_model_v1.dat"
CHIP_SIZE = 150


@dataclass
class DlibLayer:
    """One parsed layer: its dlib name, integer fields and parameter arrays."""

    kind: str
    fields: list[int] = field(default_factory=list)
    params: np.ndarray | None = None
    shapes: list[list[int]] = field(default_factory=list)


class _Reader:
    def __init__(self, data: bytes, path: Path):
        self.data, self.pos, self.path = data, 0, path

    def fail(self, what: str) -> WeightFileError:
        return WeightFileError(f"{self.path}: byte {self.pos}: {what} (not dlib's face-recognition ResNet v1)")

    def int(self) -> int:
        if self.pos >= len(self.data):
            raise self.fail("file ends early")
        head = self.data[self.pos]
        n = head & 0x0F
        value = int.from_bytes(self.data[self.pos + 1 : self.pos + 1 + n], "little")
        self.pos += 1 + n
        return -value if head & 0x80 else value

    def float(self) -> float:
        mantissa = self.int()
        return mantissa * 2.0 ** self.int()

    def string(self) -> str:
        n = self.int()
        if n > 64:
            raise self.fail(f"a layer name of {n} bytes")
        text = self.data[self.pos : self.pos + n].decode("latin-1")
        self.pos += n
        return text

    def bools(self, n: int) -> None:
        chunk = self.data[self.pos : self.pos + n]
        if any(c not in b"01" for c in chunk):
            raise self.fail(f"expected {n} bools, got {chunk!r}")
        self.pos += n

    def tensor(self) -> np.ndarray:
        if self.int() != 2:
            raise self.fail("tensor version is not 2")
        shape = [self.int() for _ in range(4)]
        count = int(np.prod(shape))
        if self.pos + 4 * count > len(self.data):
            raise self.fail(f"tensor {shape} runs past the end of the file")
        out = np.frombuffer(self.data, "<f4", count, self.pos).astype(np.float32)
        self.pos += 4 * count
        return out

    def alias(self) -> list[int]:
        self.int()
        return [self.int() for _ in range(4)]


def _details(r: _Reader, kind: str) -> DlibLayer:
    if kind == "con_4":
        params = r.tensor()
        fields = [r.int() for _ in range(7)]  # filters, nr, nc, stride y, x, padding y, x
        shapes = [r.alias(), r.alias()]
        for _ in range(4):
            r.float()  # learning-rate / weight-decay multipliers
        return DlibLayer(kind, fields, params, shapes)
    if kind == "affine_":
        params = r.tensor()
        shapes = [r.alias(), r.alias()]
        return DlibLayer(kind, [r.int()], params, shapes)
    if kind in ("max_pool_2", "avg_pool_2"):
        return DlibLayer(kind, [r.int() for _ in range(6)])  # nr, nc, stride y, x, padding y, x
    if kind in ("relu_", "add_prev_"):
        return DlibLayer(kind)
    if kind == "fc_2":
        fields = [r.int(), r.int()]  # outputs, inputs
        return DlibLayer(kind, fields, r.tensor())
    raise r.fail(f"unknown layer {kind!r}")


def parse_dat(path: Path) -> tuple[tuple[float, float, float], list[DlibLayer]]:
    """(input channel means, layers bottom-up) of the serialized network at `path`."""
    r = _Reader(Path(path).read_bytes(), Path(path))
    r.int()
    if r.string() != "loss_metric_2":
        raise r.fail("does not start with loss_metric_2")
    r.float(), r.float()  # margin, distance threshold
    versions = []
    while r.pos + 1 < len(r.data) and r.data[r.pos] == 1 and r.data[r.pos + 1] in (1, 2):
        versions.append(r.int())
    r.int()
    if r.string() != "input_rgb_image_sized":
        raise r.fail("no input_rgb_image_sized layer at the bottom")
    means = (r.float(), r.float(), r.float())
    if (r.int(), r.int()) != (CHIP_SIZE, CHIP_SIZE):
        raise r.fail(f"input is not {CHIP_SIZE}x{CHIP_SIZE}")
    layers: list[DlibLayer] = []
    for i, version in enumerate(reversed(versions)):
        if version == 1:  # tag / skip wrapper: nothing of its own
            layers.append(DlibLayer("wrap"))
            continue
        layers.append(_details(r, r.string()))
        r.bools(3)
        for _ in range(3):  # x_grad, cached_output, params_grad (empty in a trained file)
            r.tensor()
        if i == 0:
            r.int()  # the bottom add_layer's sample expansion factor
    layers.append(_details(r, r.string()))
    return means, layers


class _Affine(nn.Module):
    """dlib's affine_ (a folded batch norm): gamma * x + beta per channel."""

    def __init__(self, layer: DlibLayer):
        super().__init__()
        k = layer.shapes[0][1]
        gamma, beta = torch.from_numpy(layer.params[:k]), torch.from_numpy(layer.params[k : 2 * k])
        self.register_buffer("gamma", gamma.view(1, k, 1, 1))
        self.register_buffer("beta", beta.view(1, k, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma + self.beta


def _conv(layer: DlibLayer) -> nn.Conv2d:
    n, nr, nc, sy, sx, py, px = layer.fields
    k = layer.shapes[0][1]
    conv = nn.Conv2d(k, n, (nr, nc), stride=(sy, sx), padding=(py, px))
    w = n * k * nr * nc
    with torch.no_grad():
        conv.weight.copy_(torch.from_numpy(layer.params[:w]).view(n, k, nr, nc))
        conv.bias.copy_(torch.from_numpy(layer.params[w : w + n]))
    return conv


def _padded_add(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """dlib's add_prev_: the sum over the larger of the two shapes, each input zero outside itself."""
    shape = [max(x, y) for x, y in zip(a.shape, b.shape)]
    out = a.new_zeros(shape)
    out[: a.shape[0], : a.shape[1], : a.shape[2], : a.shape[3]] += a
    out[: b.shape[0], : b.shape[1], : b.shape[2], : b.shape[3]] += b
    return out


class _Residual(nn.Module):
    """relu(block(x) + shortcut(x)), the shortcut a 2x2 average pool in the downsampling blocks."""

    def __init__(self, layers: list[DlibLayer]):
        super().__init__()
        self.conv1, self.aff1 = _conv(layers[0]), _Affine(layers[1])
        self.conv2, self.aff2 = _conv(layers[3]), _Affine(layers[4])
        self.down = layers[5].kind == "avg_pool_2"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.aff2(self.conv2(torch.relu(self.aff1(self.conv1(x)))))
        shortcut = torch.nn.functional.avg_pool2d(x, 2, 2) if self.down else x
        return torch.relu(_padded_add(y, shortcut))


def _blocks(layers: list[DlibLayer], path: Path) -> tuple[list[DlibLayer], list[list[DlibLayer]], DlibLayer]:
    """Split the parsed layers into stem, residual blocks and the fc, checking anet_type's order."""
    seq = [layer for layer in layers if layer.kind != "wrap"]
    kinds = [layer.kind for layer in seq]
    if kinds[:4] != ["con_4", "affine_", "relu_", "max_pool_2"] or kinds[-2:] != ["avg_pool_2", "fc_2"]:
        raise WeightFileError(f"{path}: stem or head is not anet_type's ({kinds[:4]} ... {kinds[-2:]})")
    blocks, i = [], 4
    plain = ["con_4", "affine_", "relu_", "con_4", "affine_", "add_prev_", "relu_"]
    down = ["con_4", "affine_", "relu_", "con_4", "affine_", "avg_pool_2", "add_prev_", "relu_"]
    while i < len(seq) - 2:
        for pattern in (plain, down):
            if kinds[i : i + len(pattern)] == pattern:
                blocks.append(seq[i : i + len(pattern)])
                i += len(pattern)
                break
        else:
            raise WeightFileError(f"{path}: layer {i} ({kinds[i : i + 8]}) is not a residual block of anet_type")
    if len(blocks) != 14:
        raise WeightFileError(f"{path}: {len(blocks)} residual blocks, anet_type has 14")
    return seq[:4], blocks, seq[-1]


def facerec_dat(configured: Path | None = None) -> Path:
    """face-recognition-models' .dat (or the configured file)."""
    from tracking.landmarks.models import LandmarkModelError, models_folder

    if configured is not None:
        path = Path(configured)
    else:
        try:
            path = models_folder() / FACEREC_DAT
        except LandmarkModelError as exc:
            raise WeightFileError(f"{FACEREC_DAT}: {exc}") from exc
    if not path.is_file():
        raise WeightFileError(f"{path}: missing (dlib's face-recognition ResNet v1 weights)")
    return path


class FaceRecNet(nn.Module):
    """(B,3,150,150) RGB face chips in [0,1] (dlib.get_face_chip's alignment) -> (B,128) descriptors,
    dlib's compute_face_descriptor numbers; frozen, eval mode, differentiable in the input."""

    def __init__(self, weights: Path | None = None):
        super().__init__()
        self.path = facerec_dat(weights)
        means, layers = parse_dat(self.path)
        stem, blocks, fc = _blocks(layers, self.path)
        self.register_buffer("means", torch.tensor(means).view(1, 3, 1, 1) / 255.0)
        self.conv, self.aff = _conv(stem[0]), _Affine(stem[1])
        self.blocks = nn.ModuleList(_Residual(b) for b in blocks)
        outputs, inputs = fc.fields
        self.register_buffer("fc", torch.from_numpy(fc.params[: outputs * inputs]).view(inputs, outputs))
        self.requires_grad_(False)
        self.eval()

    def train(self, mode: bool = True) -> FaceRecNet:
        return super().train(False)

    def feature_maps(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The outputs of the five residual levels (on a 150x150 chip: 32x35x35, 64x17x17, 128x8x8,
        256x4x4, 256x2x2); any input size of at least 64 pixels works."""
        check_images(x, "FaceRecNet")
        z = (x - self.means.to(x.dtype)) * (255.0 / 256.0)  # dlib: (pixel - mean) / 256 on 0..255
        z = torch.nn.functional.max_pool2d(torch.relu(self.aff(self.conv(z))), 3, 2)
        maps = []
        for block in self.blocks:
            if block.down:  # a level ends where the next one downsamples
                maps.append(z)
            z = block(z)
        return [*maps, z]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = self.feature_maps(x)[-1]
        return z.mean(dim=(2, 3)) @ self.fc.to(z.dtype)


class FaceRecFeatures(nn.Module):
    """The global-loss backbone: `FaceRecNet.feature_maps` as the module's call."""

    def __init__(self, weights: Path | None = None):
        super().__init__()
        self.net = FaceRecNet(weights)
        self.path = self.net.path

    def train(self, mode: bool = True) -> FaceRecFeatures:
        return super().train(False)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        return self.net.feature_maps(x)
