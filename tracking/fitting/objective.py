"""The terms FLAME fitting minimises, for a batch of (sequence, frame) observations.

Units are chosen so the default weights balance: landmark residuals in full-resolution pixels (robust,
/100), 3D landmarks in millimetres (robust, /10), silhouette as squared alpha error per foreground pixel
of the matte, colour as the mean Charbonnier error of linear RGB over pixels both the render and the matte cover.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from tracking.fitting.appearance import shade
from tracking.fitting.observations import SequenceObservations
from tracking.render import vertex_normals
from tracking.render.differentiable import render

LANDMARK_SCALE_PX = 4.0
"""Geman-McClure scale of the 2D landmark term: residuals beyond a few pixels count less and less."""
LANDMARK_SCALE_MM = 3.0
"""Geman-McClure scale of the 3D landmark term."""
CHARBONNIER_EPS = 0.01
"""The colour term is Charbonnier's sqrt(r^2 + eps^2) - eps: L1 for residuals well above eps (robust to
specularities and wrinkles the albedo lacks), quadratic below it, so the minimum is smooth for the optimiser."""
PHOTO_MATTE_MIN = 0.9
"""Matte alpha a pixel needs to join the colour term (keeps background-mixed boundary pixels out)."""


@dataclass(frozen=True)
class FrameRef:
    """One frame of one sequence's observations."""

    obs: SequenceObservations
    frame: int


def _robust(sq: torch.Tensor, scale: float) -> torch.Tensor:
    """Geman-McClure on squared residuals: scale^2 * sq / (sq + scale^2)."""
    s2 = scale * scale
    return s2 * sq / (sq + s2)


def landmark_terms(landmarks: torch.Tensor, refs: Sequence[FrameRef]) -> tuple[torch.Tensor, torch.Tensor]:
    """2D reprojection and 3D terms of (B, 68, 3) world landmarks, each averaged over its weighted points."""
    zero = landmarks.new_zeros(())
    l2d, l3d = zero, zero
    for b, ref in enumerate(refs):
        obs, t = ref.obs, ref.frame
        points = landmarks[b]
        num, den = zero, zero
        for c, view in enumerate(obs.views):
            w = torch.from_numpy(obs.lmk2d_weight[c, t]).to(points.dtype)
            if float(w.sum()) <= 0:
                continue
            target = torch.from_numpy(obs.lmk2d[c, t]).to(points.dtype).nan_to_num(0.0)
            sq = ((view.project(points) - target) ** 2).sum(-1)
            num = num + (w * _robust(sq, LANDMARK_SCALE_PX)).sum()
            den = den + w.sum()
        if float(den) > 0:
            l2d = l2d + num / den / 100.0
        target3 = torch.from_numpy(obs.lmk3d[t]).to(points.dtype)
        ok = torch.isfinite(target3).all(-1)
        ok[:17] = False  # the jaw contour is where dlib's points and the embedding disagree most
        if bool(ok.any()):
            sq = (((points[ok] - target3[ok]) * 1000.0) ** 2).sum(-1)
            l3d = l3d + _robust(sq, LANDMARK_SCALE_MM).mean() / 10.0
    return l2d, l3d


def image_terms(vertices: torch.Tensor, faces: torch.Tensor, refs: Sequence[FrameRef], albedo: torch.Tensor,
                sh: torch.Tensor, *, photo: bool, sigma_px: float = 0.7) -> tuple[torch.Tensor, torch.Tensor]:
    """Silhouette and colour terms of (B, V, 3) world vertices in every available view of each frame."""
    zero = vertices.new_zeros(())
    sil, col = zero, zero
    for b, ref in enumerate(refs):
        obs, t = ref.obs, ref.frame
        normals = vertex_normals(vertices[b], faces) if photo else None
        for c, view in enumerate(obs.views):
            matte_np = obs.matte(c, t)
            if matte_np is None:
                continue
            matte = torch.from_numpy(matte_np)
            attributes = torch.cat((albedo, normals), dim=1) if photo else None
            out = render(view.to_camera(vertices[b]), faces, view.K_image, view.height, view.width,
                         attributes=attributes, sigma_px=sigma_px, band_px=max(3.0, 4.0 * sigma_px))
            fg = matte.sum().clamp(min=1.0)
            sil = sil + ((out.alpha - matte) ** 2).sum() / fg * 100.0
            if photo:
                image_np = obs.image(c, t)
                if image_np is None:
                    continue
                keep = out.mask & (matte > PHOTO_MATTE_MIN)
                if bool(keep.any()):
                    pix = out.attributes[keep]
                    colour = shade(pix[:, :3], pix[:, 3:], sh)
                    residual = colour - torch.from_numpy(image_np)[keep]
                    col = col + (torch.sqrt(residual * residual + CHARBONNIER_EPS ** 2) - CHARBONNIER_EPS).mean()
    return sil, col
