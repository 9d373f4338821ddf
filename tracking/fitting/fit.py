"""FLAME fitting in VHAP's stages: rigid from 3D landmarks, shape / joints / expression from multi-view
landmarks, silhouette + colour refinement with a per-vertex albedo and SH lighting (on a few frames per
subject: shape is then held fixed), sequential per-frame tracking from the previous frame, and a global
temporal refinement over every frame of a sequence."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from gsdata.geometry.pose import rigid_fit
from gsdata.geometry.rotation import rodrigues_torch as rodrigues
from tracking.fitting.appearance import initial_lighting, sample_albedo
from tracking.fitting.config import TrackConfig
from tracking.fitting.model import HeadModel
from tracking.fitting.objective import FrameRef, image_terms, landmark_terms
from tracking.fitting.params import PER_FRAME, FlameSequence
from tracking.flame import FlameLayer, FlameOutput

log = logging.getLogger(__name__)

ROTATION_KEYS = ("rotation", "neck_pose", "jaw_pose", "eyes_pose")
JOINT_KEYS = ("neck_pose", "jaw_pose", "eyes_pose")
INNER = slice(17, 68)
"""The 51 inner landmarks: the rigid stage ignores the jaw contour."""


@dataclass(frozen=True, eq=False)
class SubjectFit:
    """What the subject stage fixes for all its sequences."""

    shape: np.ndarray
    """(S,) float32."""
    albedo: np.ndarray
    """(V, 3) float32 linear albedo per vertex."""
    sh: np.ndarray
    """(9, 3) float32 SH lighting, world frame."""
    flame_version: str
    landmark_offsets: np.ndarray | None = None
    """(68, 3) float32 offsets, in the head's frame (metres), from the model's landmark embedding to where
    the 2D detector puts each point; None: none fitted (zeros)."""

    def save(self, path) -> None:
        extra = {} if self.landmark_offsets is None else {"landmark_offsets": self.landmark_offsets}
        with open(path, "wb") as handle:
            np.savez(handle, shape=self.shape, albedo=self.albedo, sh=self.sh,
                     flame_version=np.array(self.flame_version), **extra)

    @classmethod
    def load(cls, path) -> SubjectFit:
        with np.load(path) as data:
            missing = [k for k in ("shape", "albedo", "sh", "flame_version") if k not in data]
            if missing:
                raise ValueError(f"{path}: keys {missing} missing (written by the track-subject step)")
            offsets = data["landmark_offsets"] if "landmark_offsets" in data else None
            return cls(shape=data["shape"], albedo=data["albedo"], sh=data["sh"],
                       flame_version=str(data["flame_version"]), landmark_offsets=offsets)


class FrameParams(torch.nn.Module):
    """Per-frame FLAME parameters of B frames as trainable tensors."""

    def __init__(self, n_frames: int, n_expr: int) -> None:
        super().__init__()
        for key, width in PER_FRAME.items():
            setattr(self, key, torch.nn.Parameter(torch.zeros(n_frames, n_expr if width is None else width)))

    def values(self, index: slice | torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        return {key: getattr(self, key) if index is None else getattr(self, key)[index] for key in PER_FRAME}

    def load(self, rows: dict[str, np.ndarray | torch.Tensor], index: slice | int) -> None:
        with torch.no_grad():
            for key in PER_FRAME:
                getattr(self, key)[index] = torch.as_tensor(np.asarray(rows[key]), dtype=torch.float32)

    def numpy(self) -> dict[str, np.ndarray]:
        return {key: getattr(self, key).detach().numpy().copy() for key in PER_FRAME}


class Fitter:
    """FLAME fitting of one subject's frames with the terms of :mod:`tracking.fitting.objective`."""

    def __init__(self, model: HeadModel, config: TrackConfig,
                 progress: Callable[[str, int, int], None] | None = None) -> None:
        self.model = model
        self.config = config
        self.layer = FlameLayer(model.assets, n_shape=config.n_shape, n_expr=config.n_expr)
        self.faces = self.layer.faces
        self.progress = progress or (lambda stage, done, total: None)
        self.skipped_steps = 0
        """Optimiser steps skipped for a non-finite loss or gradient (reported by the steps)."""
        with torch.no_grad():
            neutral = self.flame(torch.zeros(self.layer.n_shape), FrameParams(1, self.layer.n_expr).values())
        self.neutral_landmarks = neutral.landmarks[0].numpy().astype(np.float64)
        self.root_joint = neutral.joints[0, 0].numpy().astype(np.float64)
        self.landmark_offsets = torch.zeros(neutral.landmarks.shape[1], 3)
        """(68, 3) detector-minus-embedding offsets in the head's frame: fitted by fit_subject, held while
        tracking (see TrackConfig.landmark_offsets)."""

    def detected_landmarks(self, out: FlameOutput, values: dict[str, torch.Tensor]) -> torch.Tensor:
        """(B, 68, 3) where the 2D detector is expected to see the landmarks: the embedding's points plus the
        subject's offsets, turned with the head."""
        turned = torch.einsum("bij,lj->bli", rodrigues(values["rotation"]), self.landmark_offsets)
        return out.landmarks + turned

    def flame(self, shape: torch.Tensor, values: dict[str, torch.Tensor]) -> FlameOutput:
        """FLAME of shape (S,) and per-frame values (B, width) by PER_FRAME key."""
        return self.layer(shape, values["expr"], values["rotation"], values["neck_pose"], values["jaw_pose"],
                          values["eyes_pose"], values["translation"])

    # -- initialisation ------------------------------------------------------------------------
    def rigid_init(self, ref: FrameRef) -> dict[str, np.ndarray] | None:
        """Rotation and translation putting the neutral head's inner landmarks on the frame's 3D landmarks."""
        target = ref.obs.lmk3d[ref.frame, INNER].astype(np.float64)
        ok = np.isfinite(target).all(1)
        if ok.sum() < 6:
            return None
        import cv2

        R, T = rigid_fit(self.neutral_landmarks[INNER][ok], target[ok])
        rows = {key: np.zeros((1, width or self.layer.n_expr), np.float32) for key, width in PER_FRAME.items()}
        rows["rotation"][0] = cv2.Rodrigues(R)[0].ravel()
        # FLAME rotates about the root joint J0: v' = R (v - J0) + J0 + t, so t = T + R J0 - J0
        rows["translation"][0] = T + R @ self.root_joint - self.root_joint
        return rows

    # -- optimisation --------------------------------------------------------------------------
    def _regulariser(self, shape: torch.Tensor, values: dict[str, torch.Tensor]) -> torch.Tensor:
        c = self.config
        joints = sum((values[k] ** 2).sum() for k in JOINT_KEYS)
        return (c.w_shape_reg * (shape ** 2).sum() + c.w_expr_reg * (values["expr"] ** 2).sum()
                + c.w_joint_reg * joints)

    def _loss(self, shape: torch.Tensor, values: dict[str, torch.Tensor], refs: Sequence[FrameRef],
              appearance: tuple[torch.Tensor, torch.Tensor] | None, *, images: bool, photo: bool,
              use_3d: bool, sigma_px: float | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        c = self.config
        out = self.flame(shape, values)
        landmarks = self.detected_landmarks(out, values)
        l2d, l3d = landmark_terms(landmarks, refs)
        loss = (c.w_landmark_photo if photo else c.w_landmark) * l2d + (c.w_landmark_3d * l3d if use_3d else 0.0)
        if images:
            albedo, sh = appearance if appearance is not None else (None, None)
            sil, col = image_terms(out.vertices, self.faces, refs, albedo, sh, photo=photo,
                                   sigma_px=sigma_px or c.sigma_px)
            loss = loss + (c.w_silhouette_photo if photo else c.w_silhouette) * sil + c.w_photo * col
        if self.landmark_offsets.requires_grad:
            loss = loss + c.w_landmark_offset * ((self.landmark_offsets * 1000.0) ** 2).sum(-1).mean()
        return loss + self._regulariser(shape, values), landmarks

    def fit_subject(self, refs: Sequence[FrameRef]) -> tuple[SubjectFit, dict[str, np.ndarray]]:
        """Shape, albedo and lighting from the frames ``refs`` (spread over the subject's sequences)."""
        c = self.config
        params = FrameParams(len(refs), self.layer.n_expr)
        for b, ref in enumerate(refs):
            rows = self.rigid_init(ref)
            if rows is not None:
                params.load(rows, slice(b, b + 1))
        shape = torch.nn.Parameter(torch.zeros(self.layer.n_shape))
        albedo = torch.nn.Parameter(torch.full((self.layer.n_vertices, 3), 0.5))
        sh = torch.nn.Parameter(initial_lighting())
        self._optimise("rigid", self._rigid_groups(params), c.rigid_steps, None,
                       lambda: self._loss(shape, params.values(), refs, None, images=False, photo=False,
                                          use_3d=True)[0])
        self._optimise("landmarks", self._groups(params, shape), c.landmark_steps, None,
                       lambda: self._loss(shape, params.values(), refs, None, images=False, photo=False,
                                          use_3d=True)[0])
        for sigma in c.silhouette_sigmas_px:
            self._optimise(f"silhouette {sigma:g}px", self._rigid_groups(params), c.silhouette_steps, None,
                           lambda sigma=sigma: self._loss(shape, params.values(), refs, None, images=True,
                                                          photo=False, use_3d=True, sigma_px=sigma)[0])
        # the detector's constant disagreement with the embedding, free only once the images pin the geometry
        offsets = torch.nn.Parameter(torch.zeros_like(self.landmark_offsets))
        offset_groups = []
        if c.landmark_offsets:
            self.landmark_offsets = offsets
            offset_groups = [{"params": [offsets], "lr": c.lr_landmark_offset * c.photo_lr_scale}]
        for round_ in range(c.photo_rounds):
            with torch.no_grad():
                albedo.copy_(sample_albedo(self.flame(shape, params.values()).vertices, self.faces, refs, sh))
            self._optimise(f"texture {round_ + 1}", [albedo, sh], c.texture_steps, c.lr_texture,
                           lambda: self._loss(shape.detach(), {k: v.detach() for k, v in params.values().items()},
                                              refs, (albedo, sh), images=True, photo=True, use_3d=False)[0])
            # the albedo is held while the geometry moves: free, it would absorb the misalignment the
            # geometry should remove; the next round re-samples it at the improved geometry
            self._optimise(f"colour {round_ + 1}", [*self._groups(params, shape, c.photo_lr_scale, c.lr_shape_photo),
                                                    {"params": [sh], "lr": c.lr_texture * c.photo_lr_scale},
                                                    *offset_groups],
                           c.photo_steps, None,
                           lambda: self._loss(shape, params.values(), refs, (albedo, sh), images=True, photo=True,
                                              use_3d=False)[0])
        self.landmark_offsets = offsets.detach().clone()
        fit = SubjectFit(shape=shape.detach().numpy().copy(), albedo=albedo.detach().clamp(0, 1).numpy().copy(),
                         sh=sh.detach().numpy().copy(), flame_version=self.model.version,
                         landmark_offsets=self.landmark_offsets.numpy().copy())
        return fit, params.numpy()

    def _groups(self, params: FrameParams, shape: torch.Tensor | None, scale: float = 1.0,
                shape_lr: float | None = None) -> list[dict]:
        c = self.config
        groups = [{"params": [getattr(params, k) for k in ROTATION_KEYS], "lr": c.lr_pose * scale},
                  {"params": [params.translation], "lr": c.lr_translation * scale},
                  {"params": [params.expr], "lr": c.lr_expr * scale}]
        if shape is not None:
            groups.append({"params": [shape], "lr": c.lr_shape if shape_lr is None else shape_lr})
        return groups

    def _rigid_groups(self, params: FrameParams) -> list[dict]:
        return [{"params": [params.rotation], "lr": self.config.lr_pose},
                {"params": [params.translation], "lr": self.config.lr_translation}]

    def _optimise(self, stage: str, groups: list, steps: int, lr: float | None,
                  closure: Callable[[], torch.Tensor]) -> float:
        if steps <= 0:
            return float("nan")
        if lr is not None:
            groups = [{"params": groups, "lr": lr}]
        optimiser = torch.optim.Adam(groups)
        schedule = self._schedule(optimiser, steps)
        loss = torch.zeros(())
        for step in range(steps):
            optimiser.zero_grad(set_to_none=True)
            loss = closure()
            loss.backward()
            if self._finite(loss, optimiser):
                optimiser.step()
                schedule.step()
            self.progress(stage, step + 1, steps)
        log.debug("%s: loss %.5f after %d steps", stage, float(loss.detach()), steps)
        return float(loss.detach())

    def _finite(self, loss: torch.Tensor, optimiser: torch.optim.Optimizer) -> bool:
        """False (and the step skipped, counted in skipped_steps) when the loss or a gradient is not finite.
        A guard: one NaN step would poison every later frame. The one cause seen (a collapsed face's plane in
        the rasterizer, 0 * inf in backward) is fixed there; a nonzero count in a report is a new bug."""
        ok = bool(torch.isfinite(loss))
        for group in optimiser.param_groups:
            for p in group["params"]:
                if p.grad is not None and not bool(torch.isfinite(p.grad).all()):
                    ok = False
        if not ok:
            self.skipped_steps += 1
        return ok

    def _schedule(self, optimiser: torch.optim.Optimizer, steps: int) -> torch.optim.lr_scheduler.LRScheduler:
        """Learning rates decaying exponentially to lr_final_scale of their start over ``steps``."""
        gamma = self.config.lr_final_scale ** (1.0 / max(steps - 1, 1))
        return torch.optim.lr_scheduler.ExponentialLR(optimiser, gamma)

    # -- sequences -----------------------------------------------------------------------------
    def track_sequence(self, refs: Sequence[FrameRef], subject: SubjectFit) -> FlameSequence:
        """Every frame of a sequence: sequential from the previous frame, then the global refinement."""
        c = self.config
        shape = torch.from_numpy(subject.shape)
        appearance = (torch.from_numpy(subject.albedo), torch.from_numpy(subject.sh))
        if subject.landmark_offsets is not None:
            self.landmark_offsets = torch.from_numpy(np.asarray(subject.landmark_offsets, np.float32))
        T = len(refs)
        params = FrameParams(T, self.layer.n_expr)
        previous: dict[str, torch.Tensor] | None = None
        for t, ref in enumerate(refs):
            frame = FrameParams(1, self.layer.n_expr)
            if previous is None:
                self._first_frame(frame, ref, shape)
            else:
                frame.load(previous, slice(0, 1))
            anchor = {k: v.detach().clone() for k, v in frame.values().items()} if previous is not None else None

            def closure(frame: FrameParams = frame, ref: FrameRef = ref, anchor=anchor) -> torch.Tensor:
                values = frame.values()
                loss, _ = self._loss(shape, values, [ref], appearance, images=True, photo=True, use_3d=False)
                if anchor is not None:
                    loss = loss + c.w_smooth * sum(((values[k] - anchor[k]) ** 2).sum() for k in PER_FRAME)
                return loss

            scale = c.sequence.frame_lr_scale if previous is not None else 1.0
            self._optimise(f"frame {t}", self._groups(frame, None, scale), c.sequence.frame_steps, None, closure)
            previous = {k: v.detach() for k, v in frame.values().items()}
            params.load(previous, slice(t, t + 1))
            self.progress("sequential", t + 1, T)
        if c.sequence.global_epochs > 0 and T > 2:
            self._global(params, refs, shape, appearance)
        values = params.numpy()
        return FlameSequence(shape=subject.shape, frames=np.array([r.frame for r in refs]),
                             flame_version=self.model.version, **values)

    def _first_frame(self, frame: FrameParams, ref: FrameRef, shape: torch.Tensor) -> None:
        """A sequence's first frame has no previous one: rigid from the 3D landmarks, then the landmark stage
        for joints and expression, as on the subject's frames."""
        c = self.config
        rows = self.rigid_init(ref)
        if rows is None:
            return
        frame.load(rows, slice(0, 1))
        self._optimise("rigid", self._rigid_groups(frame), c.rigid_steps, None,
                       lambda: self._loss(shape, frame.values(), [ref], None, images=False, photo=False,
                                          use_3d=True)[0])
        self._optimise("landmarks", self._groups(frame, None), c.landmark_steps, None,
                       lambda: self._loss(shape, frame.values(), [ref], None, images=False, photo=False,
                                          use_3d=True)[0])

    def _global(self, params: FrameParams, refs: Sequence[FrameRef], shape: torch.Tensor,
                appearance: tuple[torch.Tensor, torch.Tensor]) -> None:
        """Overlapping windows of consecutive frames, all terms plus the landmarks' acceleration, a few small
        steps per window and epoch (Adam's first steps are about one learning rate long whatever the gradient,
        so the rates are a small fraction of the per-frame ones)."""
        c = self.config
        T = len(refs)
        batch = max(3, min(c.sequence.global_batch, T))
        stride = max(1, batch // 2)
        starts = list(range(0, max(T - batch, 0) + 1, stride))
        if starts[-1] + batch < T:
            starts.append(T - batch)
        total = c.sequence.global_epochs * len(starts) * c.sequence.global_steps
        done = 0
        for _ in range(c.sequence.global_epochs):
            for s in starts:
                window = slice(s, s + batch)
                optimiser = torch.optim.Adam(self._groups(params, None, c.sequence.global_lr_scale))
                for _ in range(c.sequence.global_steps):
                    optimiser.zero_grad(set_to_none=True)
                    values = params.values(window)
                    loss, landmarks = self._loss(shape, values, refs[window], appearance, images=True, photo=True,
                                                 use_3d=False)
                    accel = landmarks[2:] - 2 * landmarks[1:-1] + landmarks[:-2]
                    loss = loss + c.w_smooth * ((accel * 1000.0) ** 2).sum(-1).mean()
                    loss.backward()
                    if not self._finite(loss, optimiser):
                        continue
                    for group in optimiser.param_groups:  # only this window's rows move
                        for p in group["params"]:
                            if p.grad is not None:
                                keep = torch.zeros_like(p.grad)
                                keep[window] = 1.0
                                p.grad.mul_(keep)
                    optimiser.step()
                    done += 1
                    self.progress("global", done, total)

    def posed(self, seq: FlameSequence) -> tuple[np.ndarray, np.ndarray]:
        """(T, V, 3) world vertices and (T, 68, 3) world landmarks of a fitted sequence, float32: the
        landmarks where the detector is expected to see them (with the subject's offsets)."""
        with torch.no_grad():
            values = {k: torch.from_numpy(getattr(seq, k)) for k in PER_FRAME}
            out = self.flame(torch.from_numpy(seq.shape), values)
            return out.vertices.numpy(), self.detected_landmarks(out, values).numpy()

    def vertices(self, seq: FlameSequence) -> np.ndarray:
        """(T, V, 3) float32 world vertices of a fitted sequence."""
        return self.posed(seq)[0]
