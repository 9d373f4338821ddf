"""The trained Gaussian avatar driven by the speech model's meshes: step (b) of App. B (Eq. 18-21) and the
rendered animation that `gsdata animate` and the speech evaluation show.

A predicted canonical mesh (no head pose) is placed on a captured frame as the tracked mesh plus the
prediction's offset from the tracked canonical mesh, turned by the frame's head rotation (the least-squares
rotation of the tracked canonical mesh onto the tracked posed one): a perfect prediction lands exactly on
the tracked head. The avatar's own code binds the Gaussians to it and colours them with its colour MLP of
the predicted expression, the latents and the view direction (Eq. 18); the splat renderer draws them
(Eq. 19). L_photo (Eq. 20) is the avatar's L_rgb, (1 - w) L1 + w D-SSIM, plus its global and patch
perceptual terms when the avatar was trained with them; step (b) refines only the colour MLP and the
per-Gaussian latents (Eq. 21). The refined ones go beside the speech model (colour_mlp.pt, the avatar's
own format), never over the avatar's files.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from gsdata.config import from_mapping
from gsdata.layout import Layout
from training.avatar.checkpoint import save_torch
from training.avatar.dataset import SPLITS, AvatarFolder, AvatarView, held_out_split, read_avatar_folder
from training.avatar.head import AvatarHead
from training.avatar.losses import ssim
from training.avatar.model import AvatarModel
from training.avatar.train import BACKGROUND, Frames
from training.config import AvatarConfig
from training.speech.paths import avatar_dir, export_folder, refined_colour_file
from training.splat.dispatch import render


class AvatarRigError(ValueError):
    """A trained avatar or its export that the speech model cannot drive; the message names the file."""


def has_avatar(layout: Layout, subject: str) -> bool:
    """A trained avatar with a colour MLP (what step (b) refines) and its export are there."""
    folder = avatar_dir(layout, subject)
    if not all((folder / name).is_file() for name in ("avatar.pt", "config.json")):
        return False
    if not (export_folder(layout, subject) / "transforms_train.json").is_file():
        return False
    return json.loads((folder / "config.json").read_text()).get("colour", {}).get("mode", "mlp") == "mlp"


def _timestep_ids(export: Path) -> dict[tuple[str, int], int]:
    """(sequence, frame) -> timestep, from the transforms' timestep_id "<sequence>/<frame:05d>"."""
    out = {}
    for split in SPLITS:
        path = export / f"transforms_{split}.json"
        if not path.is_file():
            continue
        for i, frame in enumerate(json.loads(path.read_text())["frames"]):
            name = frame.get("timestep_id")
            if not isinstance(name, str) or "/" not in name:
                raise AvatarRigError(f"{path}: frame {i} has no timestep_id '<sequence>/<frame>' (got {name!r}); "
                                     "the speech model needs it to find a sequence's frames")
            sequence, number = name.rsplit("/", 1)
            out[(sequence, int(number))] = int(frame["timestep_index"])
    return out


def _rotation(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """Least-squares rotation taking the centred src (V,3) onto the centred dst (Kabsch)."""
    a, b = (src - src.mean(0)).double(), (dst - dst.mean(0)).double()
    u, _, vt = torch.linalg.svd(a.T @ b)
    d = torch.sign(torch.linalg.det(vt.T @ u.T))
    return (vt.T @ torch.diag(torch.tensor([1.0, 1.0, float(d)], dtype=torch.float64)) @ u.T).float()


@dataclass(eq=False)
class AvatarRig:
    """A trained avatar with the capture it was trained on: who is posed where, and from which cameras."""

    model: AvatarModel
    config: AvatarConfig
    folder: AvatarFolder
    head: AvatarHead
    frames: Frames
    timesteps: dict[tuple[str, int], int]
    held_out_camera: str
    identity: str = ""
    """SHA-256 of avatar.pt: which trained avatar this is (a retrained one refines afresh)."""
    refined: bool = False
    """The colour MLP and latents are the speech model's refined ones (colour_mlp.pt beside it)."""
    _by_timestep: dict = field(default_factory=dict)
    """timestep -> its views in every split, indexed once."""
    _placements: dict = field(default_factory=dict)
    """timestep -> (tracked mesh, tracked canonical mesh, head rotation), computed once."""

    @classmethod
    def from_folders(cls, avatar: Path, export: Path, flame_dir: Path) -> AvatarRig:
        config_path = avatar / "config.json"
        config = from_mapping(AvatarConfig, json.loads(config_path.read_text()), str(config_path))
        model = AvatarModel.load(avatar / "avatar.pt")
        if model.mode != "mlp":
            raise AvatarRigError(f"{avatar / 'avatar.pt'}: an SH avatar has no colour MLP or latents to drive")
        folder = read_avatar_folder(export)
        head = AvatarHead.from_dir(flame_dir, config.teeth_subdivision)
        report = avatar / "report.json"
        held = json.loads(report.read_text()).get("held_out_camera") if report.is_file() else None
        if held is None:
            views = held_out_split(folder, config.val_camera)[1]
            held = views[0].camera_id if views else ""
        identity = hashlib.sha256((avatar / "avatar.pt").read_bytes()).hexdigest()
        return cls(model, config, folder, head, Frames(folder, head, config.downscale), _timestep_ids(export), held,
                   identity)

    @classmethod
    def of(cls, layout: Layout, subject: str, refined: bool = True) -> AvatarRig:
        """Subject's avatar, with the speech model's refined colour MLP and latents when there are some."""
        rig = cls.from_folders(avatar_dir(layout, subject), export_folder(layout, subject), layout.flame_model_dir)
        path = refined_colour_file(layout, subject)
        if refined and path.is_file():
            rig.load_colour(path)
        return rig

    def check_mesh(self, n_vertices: int, where: str) -> None:
        if int(self.model.faces.max()) >= n_vertices:
            raise AvatarRigError(f"{where}: the speech model's meshes have {n_vertices} vertices, the avatar's faces "
                                 f"index {int(self.model.faces.max()) + 1}; train both on the same head model")

    def views(self, sequence: str, frame: int, held_out: bool) -> list[AvatarView]:
        """The captured views of one frame: the held-out camera's (held_out) or the training cameras'."""
        if not self._by_timestep:
            for v in (v for split in SPLITS for v in self.folder.views(split)):
                self._by_timestep.setdefault(v.timestep, []).append(v)
        t = self.timesteps.get((sequence, int(frame)))
        return [v for v in self._by_timestep.get(t, []) if (v.camera_id == self.held_out_camera) == held_out]

    def posed(self, canonical: torch.Tensor, timestep: int) -> torch.Tensor:
        """(V,3) world vertices of a canonical mesh placed where the frame's tracked head is."""
        if timestep not in self._placements:
            tracked, rest = self.frames.vertices(timestep), self._canonical(timestep)
            self._placements[timestep] = (tracked, rest, _rotation(rest, tracked))
        tracked, rest, R = self._placements[timestep]
        return tracked + (canonical - rest) @ R.T

    def _canonical(self, timestep: int) -> torch.Tensor:
        """The tracked mesh of a timestep without head rotation, neck or translation."""
        flame = self.folder.flame.frame(timestep)
        layer, zero = self.head.layer, torch.zeros(1, 3)
        expr = torch.nn.functional.pad(flame["expr"], (0, layer.n_expr - flame["expr"].shape[-1]))
        shape = torch.nn.functional.pad(flame["shape"][None], (0, layer.n_shape - flame["shape"].shape[-1]))
        offset = flame["static_offset"]
        if offset is not None and offset.shape[1] < layer.n_vertices:
            offset = torch.cat([offset, offset.new_zeros(1, layer.n_vertices - offset.shape[1], 3)], 1)
        with torch.no_grad():
            out = layer(shape=shape, expr=expr, rotation=zero, neck_pose=zero, jaw_pose=flame["jaw_pose"],
                        eyes_pose=flame["eyes_pose"], translation=zero, static_offset=offset)
        return out.vertices[0]

    def draw(self, vertices: torch.Tensor, expr: torch.Tensor, rotation: torch.Tensor, camera, centre: torch.Tensor):
        """The avatar on world ``vertices`` (V,3) with colour of expression ``expr`` and head ``rotation``
        (3,) axis-angle, from ``camera`` (a SplatCamera) whose centre is ``centre`` (3,)."""
        gaussians = self.model.gaussians(vertices, expr, rotation, centre)
        return render(gaussians, camera, torch.full((3,), BACKGROUND), backend="auto", settings=self.config.splat)

    def draw_view(self, canonical: torch.Tensor, expr: torch.Tensor, view: AvatarView):
        """(H,W,3) render of a canonical mesh placed on ``view``'s frame, seen from its camera."""
        rotation = self.folder.flame.frame(view.timestep)["rotation"][0]
        centre = torch.as_tensor(view.centre, dtype=torch.float32)
        out = self.draw(self.posed(canonical, view.timestep), expr, rotation, view.camera(self.config.downscale),
                        centre)
        return out.rgb

    def colour_parameters(self) -> list[torch.nn.Parameter]:
        return [self.model.latents, *self.model.mlp.parameters()]

    def colour_state(self) -> dict:
        """The colour MLP and latents in the avatar's colour_mlp.pt format."""
        m = self.model
        return {"meta": m.meta(), "mlp": {k: v.detach().clone() for k, v in m.mlp.state_dict().items()},
                "latents": m.latents.detach().clone(), "binding": m.binding.clone()}

    def load_colour(self, path: Path) -> None:
        """Take the colour MLP and latents of ``path`` (refused when written for other Gaussians)."""
        state = torch.load(path, map_location="cpu", weights_only=True)
        if not torch.equal(state["binding"], self.model.binding):
            raise AvatarRigError(f"{path}: refined for other Gaussians ({len(state['binding'])} of them) than the "
                                 f"trained avatar's {len(self.model)}; retrain the speech step")
        self.model.mlp.load_state_dict(state["mlp"])
        with torch.no_grad():
            self.model.latents.copy_(state["latents"])
        self.refined = True


def save_colour(rig: AvatarRig, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    save_torch(rig.colour_state(), path)


class AvatarRefiner:
    """Step (b) (train.PhotometricRefiner): L_photo of the speech model's meshes rendered through ``rig`` on
    the training cameras; only the colour MLP and the latents take gradients."""

    def __init__(self, rig: AvatarRig, frames_per_step: int, views_per_frame: int, seed: int) -> None:
        from training.avatar.model import GAUSSIAN_FIELDS

        self.rig, self.frames_per_step, self.views_per_frame = rig, frames_per_step, views_per_frame
        for name in GAUSSIAN_FIELDS:  # the paper refines neither position, scale, rotation nor opacity
            getattr(rig.model, name).requires_grad_(False)
        self.generator = torch.Generator().manual_seed(seed)
        self.steps = 0
        """Losses computed (step (b) iterations run), this run and the runs it resumed."""
        self.perceptual = None
        if rig.config.loss.perceptual:
            from training.avatar.perceptual_terms import PerceptualTerms

            # Eq. 20 has the global and patch terms; the wrinkle term is the avatar's alone
            self.perceptual = PerceptualTerms.build(replace(rig.config.loss, lambda_wrinkle=0.0))

    def parameters(self) -> list[torch.nn.Parameter]:
        return self.rig.colour_parameters()

    def covers(self, sequence: str) -> bool:
        """The avatar's export has training-camera views of some frame of ``sequence``."""
        return any(q == sequence for q, _ in self.rig.timesteps)

    def _pick(self, n: int, k: int) -> list[int]:
        return sorted(torch.randperm(n, generator=self.generator)[:k].tolist()) if n > k else list(range(n))

    def loss(self, vertices: torch.Tensor, expr: torch.Tensor, sequence: str, frames: np.ndarray) -> torch.Tensor:
        """Mean over up to frames_per_step frames x views_per_frame training views of L_rgb (+ the global and
        patch terms); ``vertices`` (T,V,3) canonical, ``expr`` (T,E) FLAME expressions of video ``frames``."""
        shown = [(i, self.rig.views(sequence, f, held_out=False)) for i, f in enumerate(frames)]
        shown = [(i, views) for i, views in shown if views]
        if not shown:
            raise AvatarRigError(f"{self.rig.folder.root}: no training view of sequence {sequence} frames "
                                 f"{int(frames[0])}..{int(frames[-1])}")
        w = self.rig.config.loss.ssim_weight
        terms = []
        for row in self._pick(len(shown), self.frames_per_step):
            i, views = shown[row]
            for k in self._pick(len(views), self.views_per_frame):
                rendered = self.rig.draw_view(vertices[i], expr[i], views[k])
                target, mask = self.rig.frames.image(views[k])
                term = (1 - w) * (rendered - target).abs().mean() + w * (1 - ssim(rendered, target))
                if self.perceptual is not None:
                    term = term + sum(self.perceptual(rendered, target, mask, self.generator).values())
                terms.append(term)
        self.steps += 1
        return torch.stack(terms).mean()

    def state_dict(self) -> dict:
        return {"colour": self.rig.colour_state(), "generator": self.generator.get_state(), "steps": self.steps}

    def load_state_dict(self, state: dict) -> None:
        colour = state["colour"]
        self.rig.model.mlp.load_state_dict(colour["mlp"])
        with torch.no_grad():
            self.rig.model.latents.copy_(colour["latents"])
        self.generator.set_state(state["generator"])
        self.steps = int(state["steps"])
