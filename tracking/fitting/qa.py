"""Per-frame quality of a fit against the observations (never against ground truth), and the overlay
picture a person checks it with."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from gsdata.media.srgb import linear_to_srgb
from tracking.fitting.appearance import shade
from tracking.fitting.config import TrackConfig
from tracking.fitting.objective import FrameRef
from tracking.render import vertex_normals
from tracking.render.differentiable import render


@dataclass(frozen=True)
class FrameQA:
    """Per-frame numbers of a fitted sequence; NaN where a frame has nothing to compare with."""

    lmk_reproj_px: np.ndarray
    """(T,) mean distance of the fitted landmarks' projections to the detector's inlier points, full-res pixels."""
    silhouette_iou: np.ndarray
    """(T,) mean over views of the IoU of the rendered silhouette with the matte (alpha > 0.5)."""
    photometric: np.ndarray
    """(T,) mean absolute linear-RGB error over pixels both the render and the matte cover."""

    def flagged(self, config: TrackConfig) -> list[int]:
        """Frame positions failing a threshold, or with no observation at all."""
        qa = config.sequence
        bad = ((self.lmk_reproj_px > qa.qa_lmk_px) | (self.silhouette_iou < qa.qa_silhouette_iou)
               | (self.photometric > qa.qa_photo) | ~np.isfinite(self.silhouette_iou))
        return [int(i) for i in np.flatnonzero(bad)]

    def summary(self) -> dict[str, float | None]:
        def mean(x: np.ndarray) -> float | None:
            return float(np.nanmean(x)) if np.isfinite(x).any() else None
        return {"lmk_reproj_px_mean": mean(self.lmk_reproj_px), "silhouette_iou_mean": mean(self.silhouette_iou),
                "photometric_mean": mean(self.photometric)}


@torch.no_grad()
def frame_qa(vertices: np.ndarray, landmarks: np.ndarray, faces: torch.Tensor, refs: Sequence[FrameRef],
             albedo: np.ndarray, sh: np.ndarray) -> FrameQA:
    """vertices (T, V, 3), landmarks (T, 68, 3) world, one FrameRef per row."""
    T = len(refs)
    lmk, iou, photo = np.full(T, np.nan), np.full(T, np.nan), np.full(T, np.nan)
    albedo_t, sh_t = torch.from_numpy(albedo), torch.from_numpy(sh)
    for t, ref in enumerate(refs):
        obs, f = ref.obs, ref.frame
        verts = torch.from_numpy(vertices[t])
        normals = vertex_normals(verts, faces)
        dists, ious, errs = [], [], []
        for c, view in enumerate(obs.views):
            w = obs.lmk2d_weight[c, f] > 0
            if w.any():
                proj = view.project(torch.from_numpy(landmarks[t])).numpy()
                dists.append(np.linalg.norm(proj[w] - obs.lmk2d[c, f][w], axis=1))
            matte = obs.matte(c, f)
            if matte is None:
                continue
            out = render(view.to_camera(verts), faces, view.K_image, view.height, view.width,
                         attributes=torch.cat((albedo_t, normals), dim=1))
            fg = matte > 0.5
            mask = out.mask.numpy()
            union = (mask | fg).sum()
            ious.append((mask & fg).sum() / union if union else np.nan)
            image = obs.image(c, f)
            keep = mask & (matte > 0.9)
            if image is not None and keep.any():
                pix = out.attributes[torch.from_numpy(keep)]
                colour = shade(pix[:, :3], pix[:, 3:], sh_t).numpy()
                errs.append(np.abs(colour - image[keep]).mean())
        lmk[t] = np.concatenate(dists).mean() if dists else np.nan
        iou[t] = np.mean(ious) if ious else np.nan
        photo[t] = np.mean(errs) if errs else np.nan
    return FrameQA(lmk_reproj_px=lmk, silhouette_iou=iou, photometric=photo)


@torch.no_grad()
def overlay_tile(image_linear: np.ndarray, matte: np.ndarray | None, vertices: np.ndarray, faces: torch.Tensor,
                 view, label: str) -> np.ndarray:
    """(h, w, 3) uint8 sRGB tile: the frame with the fitted mesh's grey shading blended over it and the
    matte's outline in white, labelled."""
    import cv2

    verts = torch.from_numpy(vertices)
    normals = vertex_normals(verts, faces)
    out = render(view.to_camera(verts), faces, view.K_image, view.height, view.width, attributes=normals)
    tile = linear_to_srgb(image_linear) * 255.0
    mask = out.mask.numpy()
    if mask.any():
        n = torch.nn.functional.normalize(out.attributes[out.mask], dim=-1).numpy()
        grey = 60.0 + 180.0 * np.clip(np.abs(n @ view.R.numpy().T[:, 2]), 0, 1)
        tile[mask] = 0.45 * tile[mask] + 0.55 * np.stack([grey * 0.8, grey, grey * 0.8], axis=1)
    tile = np.clip(tile, 0, 255).astype(np.uint8)
    if matte is not None:
        tile[cv2.Canny((matte * 255).astype(np.uint8), 60, 180) > 0] = 255
    cv2.putText(tile, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return tile
