"""Wrinkle (crease) features: multi-scale Hessian ridge filters in torch, or a learned detector from a file.

No wrinkle detector ships anywhere, so the default backbone is the Sato tubeness and Frangi vesselness
filters (the family scikit-image implements), written as differentiable torch ops that reproduce
`skimage.filters.sato` / `frangi` numerically: the Hessian is two successive first-order Gaussian
derivative filters at sigma / sqrt(2) (skimage's `use_gaussian_derivatives=True`), scipy's kernels and
truncation, and scipy's "reflect" border (half-sample symmetric), so borders agree too.
A crease is a dark ridge: "black" ridges respond to lines darker than their surroundings, "white" to lighter.
"""

from __future__ import annotations

import math
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
import torch
from torch import nn

from training.perceptual.vgg import check_images
from training.perceptual.weights import WeightFileError

GREY = (0.2125, 0.7154, 0.0721)
"""skimage.color.rgb2gray's weights (Rec. 709 luma)."""
TINY = 1e-10
"""skimage's clip of the larger eigenvalue in Frangi; also keeps sqrt's gradient finite at 0."""


@runtime_checkable
class WrinkleBackbone(Protocol):
    """(B,3,H,W) RGB in [0,1] -> (B,C,h,w) wrinkle features; differentiable in the input."""

    def __call__(self, images: torch.Tensor) -> torch.Tensor: ...


def _kernel(sigma: float, order: int, truncate: float) -> np.ndarray:
    """scipy.ndimage's 1-D Gaussian (order 0) or first-derivative (order 1) kernel, as correlation weights."""
    radius = int(truncate * sigma + 0.5)
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    phi = np.exp(-0.5 / sigma**2 * x**2)
    phi /= phi.sum()
    kernel = phi if order == 0 else -x / sigma**2 * phi
    return kernel[::-1].copy()


def _reflect_index(n: int, radius: int) -> torch.Tensor:
    """Indices of an axis padded by `radius` in scipy's "reflect" mode (d c b a | a b c d | d c b a)."""
    i = torch.arange(-radius, n + radius) % (2 * n)
    return torch.where(i < n, i, 2 * n - 1 - i)


def gaussian_filter1d(x: torch.Tensor, sigma: float, order: int, dim: int, truncate: float) -> torch.Tensor:
    """Gaussian (derivative) filter of (..., H, W) along `dim` (-2 rows, -1 columns), scipy's border."""
    weights = torch.from_numpy(_kernel(sigma, order, truncate)).to(x.dtype)
    radius = (weights.numel() - 1) // 2
    moved = x.movedim(dim, -1)
    padded = moved.index_select(-1, _reflect_index(moved.shape[-1], radius))
    n = moved.shape[-1]
    if x.dtype == torch.float64:  # torch's float64 conv1d on CPU is a slow path (~60 ms even on 8x8)
        out = sum(w * padded[..., k : k + n] for k, w in enumerate(weights.tolist()))
    else:
        flat = padded.reshape(-1, 1, padded.shape[-1])
        out = torch.nn.functional.conv1d(flat, weights.view(1, 1, -1)).reshape(moved.shape)
    return out.movedim(-1, dim)


def hessian(image: torch.Tensor, sigma: float, truncate: float | None = None
            ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(Hrr, Hrc, Hcc) of (..., H, W) at scale sigma, as skimage.feature.hessian_matrix(...,
    use_gaussian_derivatives=True, mode="reflect"). truncate: kernel radius in sigmas; None is skimage's
    choice (8, or 100 for sigma <= 1, against aliasing; 143 taps at sigma 1)."""
    if truncate is None:
        truncate = 8.0 if sigma > 1 else 100.0
    s = sigma / math.sqrt(2)

    def d(x: torch.Tensor, axis: int) -> torch.Tensor:
        """First derivative along `axis` (-2 or -1) with smoothing along the other."""
        other = -1 if axis == -2 else -2
        return gaussian_filter1d(gaussian_filter1d(x, s, 1, axis, truncate), s, 0, other, truncate)

    grad_r, grad_c = d(image, -2), d(image, -1)
    return d(grad_r, -2), d(grad_r, -1), d(grad_c, -1)


def hessian_eigvals(hrr: torch.Tensor, hrc: torch.Tensor, hcc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The two eigenvalues of the symmetric 2x2 Hessian, larger first."""
    mean = (hrr + hcc) / 2
    half = torch.sqrt((hrc**2 + ((hrr - hcc) / 2) ** 2).clamp_min(TINY**2))
    return mean + half, mean - half


def _as_grey_batch(image: torch.Tensor, black_ridges: bool) -> torch.Tensor:
    if image.ndim < 2 or not image.is_floating_point():
        raise ValueError(f"ridge filter: expected a float (..., H, W) grey image, got {tuple(image.shape)}")
    return image if black_ridges else -image


def _sato_response(big: torch.Tensor, sigma: float) -> torch.Tensor:
    return sigma**2 * big.clamp_min(0)


def _frangi_norm2(e0: torch.Tensor, e1: torch.Tensor) -> torch.Tensor:
    return e0**2 + e1**2


def _frangi_gamma(norm2: torch.Tensor) -> torch.Tensor:
    """skimage's default: half the largest Hessian norm of each image (1 where that is 0)."""
    g = torch.sqrt(norm2.flatten(-2).amax(-1)) / 2
    return torch.where(g == 0, torch.ones_like(g), g)[..., None, None]


def _frangi_response(e0: torch.Tensor, e1: torch.Tensor, gamma: torch.Tensor, beta: float) -> torch.Tensor:
    swap = e1.abs() < e0.abs()
    small, large = torch.where(swap, e1, e0), torch.where(swap, e0, e1)
    blob = torch.exp(-((small.abs() / large.clamp_min(TINY)) ** 2) / (2 * beta**2))
    return blob * (1 - torch.exp(-_frangi_norm2(e0, e1) / (2 * gamma**2)))


def _eigvals_at(x: torch.Tensor, sigma: float, truncate: float | None) -> tuple[torch.Tensor, torch.Tensor]:
    return hessian_eigvals(*hessian(x, float(sigma), truncate))


def sato(image: torch.Tensor, sigmas: Sequence[float] = (1, 3, 5, 7, 9), black_ridges: bool = True,
         truncate: float | None = None) -> torch.Tensor:
    """Sato tubeness of (..., H, W): per pixel the max over scales of sigma^2 * max(lambda_1, 0)."""
    x = _as_grey_batch(image, black_ridges)
    best = torch.zeros_like(x)
    for sigma in sigmas:
        best = torch.maximum(best, _sato_response(_eigvals_at(x, sigma, truncate)[0], sigma))
    return best


def frangi(image: torch.Tensor, sigmas: Sequence[float] = (1, 3, 5, 7, 9), alpha: float = 0.5, beta: float = 0.5,
           gamma: float | None = None, black_ridges: bool = True, truncate: float | None = None) -> torch.Tensor:
    """Frangi vesselness of (..., H, W) (2-D, so alpha has no effect), max over scales. gamma None: half
    the largest Hessian norm of each image at the first scale, used at every scale (as skimage does)."""
    del alpha  # 2-D: the plate term is 1 (r_a is infinite), kept for skimage's signature
    x = _as_grey_batch(image, black_ridges)
    best = torch.zeros_like(x)
    g = None if gamma is None else torch.as_tensor(gamma, dtype=x.dtype)
    for sigma in sigmas:
        e0, e1 = _eigvals_at(x, sigma, truncate)
        if g is None:
            g = _frangi_gamma(_frangi_norm2(e0, e1))
        best = torch.maximum(best, _frangi_response(e0, e1, g, beta))
    return best


class HessianRidgeBank(nn.Module):
    """The default wrinkle backbone: (B,3,H,W) -> (B,C,H,W), one channel per (filter, ridge polarity),
    each the multi-scale maximum over `sigmas` (pixels of the input image), equal to `sato` / `frangi`
    of the grey image. One Hessian per scale serves every channel (white ridges are the black ridges of the
    negated image, whose eigenvalues are the negated ones swapped). truncate 4 (kernel radius in sigmas)
    instead of skimage's 8 / 100 keeps a training step cheap; None reproduces skimage."""

    def __init__(self, sigmas: Sequence[float] = (1.0, 2.0, 3.0), filters: Sequence[str] = ("sato", "frangi"),
                 ridges: Sequence[str] = ("black", "white"), gamma: float | None = None,
                 truncate: float | None = 4.0, beta: float = 0.5):
        super().__init__()
        unknown = [f for f in filters if f not in ("sato", "frangi")]
        unknown += [r for r in ridges if r not in ("black", "white")]
        if unknown or not sigmas or not filters or not ridges:
            raise ValueError(f"HessianRidgeBank: filters from (sato, frangi), ridges from (black, white) and at "
                             f"least one sigma; got filters={filters} ridges={ridges} sigmas={sigmas}")
        self.sigmas = tuple(float(s) for s in sigmas)
        self.channels = tuple((f, r) for f in filters for r in ridges)
        self.gamma, self.truncate, self.beta = gamma, truncate, beta
        self.register_buffer("grey", torch.tensor(GREY).view(1, 3, 1, 1), persistent=False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        check_images(images, "HessianRidgeBank")
        grey = (images * self.grey.to(images.dtype)).sum(1)
        best = [torch.zeros_like(grey) for _ in self.channels]
        gamma = None if self.gamma is None else torch.as_tensor(self.gamma, dtype=grey.dtype)
        for sigma in self.sigmas:
            e0, e1 = _eigvals_at(grey, sigma, self.truncate)
            if gamma is None:
                gamma = _frangi_gamma(_frangi_norm2(e0, e1))
            for c, (name, ridge) in enumerate(self.channels):
                big, small = (e0, e1) if ridge == "black" else (-e1, -e0)
                response = _sato_response(big, sigma) if name == "sato" else \
                    _frangi_response(big, small, gamma, self.beta)
                best[c] = torch.maximum(best[c], response)
        return torch.stack(best, 1)


class CreaseNet(nn.Module):
    """A small fully convolutional crease detector, for weights trained elsewhere and saved as a state dict
    (`save_crease_net`): strided 3x3 conv + ReLU blocks, features at 1/2**len(widths) resolution."""

    def __init__(self, widths: Sequence[int] = (16, 32, 64)):
        super().__init__()
        layers: list[nn.Module] = []
        channels = 3
        for w in widths:
            layers += [nn.Conv2d(channels, w, 3, stride=2, padding=1), nn.ReLU()]
            channels = w
        self.widths = tuple(int(w) for w in widths)
        self.body = nn.Sequential(*layers)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.body(images)


CREASE_NET_FORMAT = "gsdata.crease_net/1"


def save_crease_net(net: CreaseNet, path: Path) -> None:
    torch.save({"format": CREASE_NET_FORMAT, "widths": list(net.widths), "state_dict": net.state_dict()}, path)


def _load_state_dict_detector(path: Path) -> nn.Module:
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for a foreign or corrupt file
        raise WeightFileError(f"{path}: neither a TorchScript archive nor a torch checkpoint ({exc})") from exc
    if not isinstance(blob, dict) or blob.get("format") != CREASE_NET_FORMAT:
        raise WeightFileError(f"{path}: a torch checkpoint but not a {CREASE_NET_FORMAT} state dict "
                              "(expected keys format, widths, state_dict; or save a TorchScript module)")
    net = CreaseNet(blob["widths"])
    try:
        net.load_state_dict(blob["state_dict"])
    except (RuntimeError, KeyError) as exc:
        raise WeightFileError(f"{path}: state dict does not fit CreaseNet{tuple(blob['widths'])}: {exc}") from exc
    return net


def load_wrinkle_backbone(path: Path | None, sigmas: Sequence[float] = (1.0, 2.0, 3.0)) -> nn.Module:
    """The Hessian filter bank when `path` is None, else the learned detector saved there (a TorchScript
    archive, or a CreaseNet state dict), frozen and checked to map (1,3,32,32) to (1,C,h,w)."""
    if path is None:
        return HessianRidgeBank(sigmas)
    path = Path(path)
    if not path.is_file():
        raise WeightFileError(f"{path}: missing (configured learned wrinkle detector)")
    is_script = zipfile.is_zipfile(path) and any("/code/" in n for n in zipfile.ZipFile(path).namelist())
    if is_script:
        try:
            net = torch.jit.load(str(path), map_location="cpu")
        except RuntimeError as exc:
            raise WeightFileError(f"{path}: TorchScript archive cannot be loaded: {exc}") from exc
    else:
        net = _load_state_dict_detector(path)
    for param in net.parameters():  # ScriptModules lack requires_grad_()
        param.requires_grad_(False)
    net.eval()
    with torch.no_grad():
        probe = net(torch.zeros(1, 3, 32, 32))
    if not isinstance(probe, torch.Tensor) or probe.ndim != 4 or probe.shape[0] != 1:
        got = tuple(probe.shape) if isinstance(probe, torch.Tensor) else type(probe).__name__
        raise WeightFileError(f"{path}: the detector maps (1,3,32,32) to {got}, expected (1,C,h,w) features")
    return net
