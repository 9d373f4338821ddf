"""Learned matting backends: RobustVideoMatting and BackgroundMattingV2 TorchScript exports.

Both projects publish TorchScript files (RVM: ``rvm_mobilenetv3_fp32.torchscript``; BGMv2:
``torchscript_mobilenetv2_fp32.pth``). Weights are never downloaded here: the config names the
file, and a missing file is an error that says where to put what.

Calling conventions (from the projects' READMEs):
- RVM: ``fgr, pha, *rec = model(src, *rec, downsample_ratio)``, src (B, 3, H, W) RGB in [0, 1],
  the four recurrent states start as None.
- BGMv2: ``pha, fgr = model(src, bgr)[:2]``, src and bgr (B, 3, H, W) RGB in [0, 1].
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

RVM, BGMV2 = "robust-video-matting", "background-matting-v2"
SOURCES = {RVM: "https://github.com/PeterL1n/RobustVideoMatting (rvm_mobilenetv3_fp32.torchscript)",
           BGMV2: "https://github.com/PeterL1n/BackgroundMattingV2 (torchscript_mobilenetv2_fp32.pth)"}


class MattingWeightsError(ValueError):
    """The learned backend's weights are not configured, missing, or not a TorchScript model."""


def _tensor(image: np.ndarray, device: str):
    import torch

    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)[None])).float().div(255.0).to(device)


class LearnedMatting:
    """A learned matting model run frame by frame over one camera (RVM carries its recurrent
    state from frame to frame, which is its temporal stability)."""

    def __init__(self, backend: str, weights: Path | None, device: str = "cpu", downsample_ratio: float = 0.25):
        if backend not in SOURCES:
            raise MattingWeightsError(f"unknown learned matting backend {backend!r}; known: {', '.join(SOURCES)}")
        if weights is None:
            raise MattingWeightsError(f"matte.backend = {backend!r} needs matte.weights: the TorchScript file from "
                                      f"{SOURCES[backend]}, downloaded by hand (nothing is downloaded at run time)")
        path = Path(weights)
        if not path.is_file():
            raise MattingWeightsError(f"matte.weights {path}: no such file; {backend} needs the TorchScript file "
                                      f"from {SOURCES[backend]}")
        import torch

        try:
            self.model = torch.jit.load(str(path), map_location=device).eval()
        except RuntimeError as exc:
            raise MattingWeightsError(f"matte.weights {path}: not a TorchScript model torch can load: {exc}") from exc
        self.backend, self.device, self.downsample_ratio = backend, device, downsample_ratio
        self.state: list = [None] * 4

    def reset(self) -> None:
        """Forget the recurrent state (a new camera or a gap in the frames)."""
        self.state = [None] * 4

    def matte(self, frame: np.ndarray, plate: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 sRGB frame and plate -> (H, W) float32 alpha in [0, 1]."""
        import torch

        src = _tensor(frame, self.device)
        with torch.no_grad():
            if self.backend == RVM:
                _, pha, *self.state = self.model(src, *self.state, self.downsample_ratio)
            else:
                pha = self.model(src, _tensor(plate, self.device))[0]
        alpha = pha[0, 0].detach().cpu().numpy().astype(np.float32)
        if alpha.shape != frame.shape[:2]:
            raise MattingWeightsError(f"{self.backend}: the model returned alpha {alpha.shape} for a frame "
                                      f"{frame.shape[:2]}")
        return np.clip(alpha, 0.0, 1.0)
