"""The avatar: Gaussians bound to FLAME faces, coloured by the paper's MLP (Eq. 2) or by SH.

Positions, log-scales and rotations are stored in the parent face's frame (`binding`). The colour MLP
takes the FLAME expression psi, the Gaussian's latent z_i and the view direction v (unit, from the Gaussian
to the camera, in the head's frame: the global FLAME rotation undone) and has two layers:
c_i = sigmoid(W2 relu(W1 [psi; z_i; v] + b1) + b2). W1 is stored split by input, so psi's part is computed
once per frame, not once per Gaussian (the same function).
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
import torch.nn.functional as F

from gsdata.geometry.rotation import rodrigues_torch
from training.avatar.binding import face_frames, to_world
from training.splat.gaussians import Gaussians
from training.splat.reference import SH_C0

GAUSSIAN_FIELDS = ("means", "log_scales", "quats", "opacity_logits")


class ColourMLP(torch.nn.Module):
    """Two-layer MLP (expression, latent, view direction) -> RGB in 0..1."""

    def __init__(self, n_expr: int, latent_dim: int, hidden: int) -> None:
        super().__init__()
        self.n_expr, self.latent_dim, self.hidden = n_expr, latent_dim, hidden
        self.expr_in = torch.nn.Linear(n_expr, hidden)
        self.latent_in = torch.nn.Linear(latent_dim, hidden, bias=False)
        self.view_in = torch.nn.Linear(3, hidden, bias=False)
        self.out = torch.nn.Linear(hidden, 3)

    def forward(self, expr: torch.Tensor, latents: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
        """expr (E,), latents (N,D), dirs (N,3) -> (N,3)."""
        hidden = self.expr_in(expr)[None] + self.latent_in(latents) + self.view_in(dirs)
        return torch.sigmoid(self.out(F.relu(hidden)))


class AvatarModel(torch.nn.Module):
    """N Gaussians bound to the faces of a FLAME mesh, with MLP or SH colour."""

    def __init__(self, faces: torch.Tensor, binding: torch.Tensor, n_expr: int, mode: str = "mlp",
                 latent_dim: int = 16, hidden: int = 64, sh_degree: int = 1) -> None:
        super().__init__()
        if mode not in ("mlp", "sh"):
            raise ValueError(f"AvatarModel: colour mode must be 'mlp' or 'sh', got {mode!r}")
        n = len(binding)
        self.mode, self.n_expr, self.sh_degree = mode, n_expr, sh_degree
        self.register_buffer("faces", faces.long())
        self.register_buffer("binding", binding.long())
        self.means = torch.nn.Parameter(torch.zeros(n, 3))
        self.log_scales = torch.nn.Parameter(torch.zeros(n, 3))
        self.quats = torch.nn.Parameter(torch.tensor([1.0, 0, 0, 0]).repeat(n, 1))
        self.opacity_logits = torch.nn.Parameter(torch.full((n,), math.log(0.1 / 0.9)))
        if mode == "mlp":
            self.latents = torch.nn.Parameter(torch.zeros(n, latent_dim))
            self.mlp = ColourMLP(n_expr, latent_dim, hidden)
        else:
            self.sh = torch.nn.Parameter(torch.zeros(n, (sh_degree + 1) ** 2, 3))

    def __len__(self) -> int:
        return len(self.binding)

    def per_gaussian(self) -> dict[str, torch.nn.Parameter]:
        """The per-Gaussian parameters (densification edits these), by name."""
        names = GAUSSIAN_FIELDS + (("latents",) if self.mode == "mlp" else ("sh",))
        return {name: getattr(self, name) for name in names}

    def gaussians(self, vertices: torch.Tensor, expr: torch.Tensor, rotation: torch.Tensor,
                  camera_centre: torch.Tensor) -> Gaussians:
        """World Gaussians on the posed mesh ``vertices`` (V,3) for expression ``expr`` (E,), global FLAME
        ``rotation`` (3,) axis-angle, seen from ``camera_centre`` (3,)."""
        frames = face_frames(vertices, self.faces)
        means, log_scales, quats = to_world(frames, self.binding, self.means, self.log_scales, self.quats)
        common = dict(means=means, log_scales=log_scales, quats=quats, opacity_logits=self.opacity_logits,
                      binding=self.binding.int())
        if self.mode == "sh":
            return Gaussians(sh=self.sh, **common)
        dirs = F.normalize(camera_centre[None] - means.detach(), dim=-1) @ rodrigues_torch(rotation[None])[0]
        expr = F.pad(expr, (0, self.n_expr - expr.shape[-1]))
        return Gaussians(rgb=self.mlp(expr, self.latents, dirs), **common)

    def neutral_frontal_rgb(self) -> torch.Tensor:
        """(N,3) colour at the neutral expression seen from the front (+z of the head): the PLY's f_dc."""
        with torch.no_grad():
            if self.mode == "sh":
                return (self.sh[:, 0] * SH_C0 + 0.5).clamp(0, 1)
            dirs = torch.tensor([0.0, 0.0, 1.0]).expand(len(self), 3)
            return self.mlp(torch.zeros(self.n_expr), self.latents, dirs)

    def replace_gaussians(self, tensors: dict[str, torch.Tensor], binding: torch.Tensor) -> None:
        """Swap every per-Gaussian tensor at once (after densification or pruning)."""
        for name, value in tensors.items():
            setattr(self, name, torch.nn.Parameter(value.detach().clone()))
        self.binding = binding.long().clone()

    def meta(self) -> dict[str, int | str]:
        """What `load` needs besides the tensors."""
        mlp = self.mlp if self.mode == "mlp" else None
        return {"mode": self.mode, "n_expr": self.n_expr, "sh_degree": self.sh_degree,
                "latent_dim": mlp.latent_dim if mlp else 0, "hidden": mlp.hidden if mlp else 0}

    def state(self) -> dict:
        """Plain tensors and numbers (loadable with weights_only=True)."""
        return {"meta": self.meta(), "tensors": {k: v.detach().clone() for k, v in self.state_dict().items()}}

    @classmethod
    def from_state(cls, state: dict) -> AvatarModel:
        meta, tensors = state["meta"], state["tensors"]
        model = cls(tensors["faces"], tensors["binding"], int(meta["n_expr"]), str(meta["mode"]),
                    latent_dim=int(meta["latent_dim"]) or 16, hidden=int(meta["hidden"]) or 64,
                    sh_degree=int(meta["sh_degree"]))
        model.load_state_dict(tensors)
        return model

    @classmethod
    def load(cls, path: Path) -> AvatarModel:
        """An avatar written by `save` (or a training checkpoint)."""
        state = torch.load(Path(path), map_location="cpu", weights_only=True)
        return cls.from_state(state["model"] if "model" in state else state)

    def save(self, path: Path) -> None:
        from training.avatar.checkpoint import save_torch

        save_torch(self.state(), path)


def initial_model(faces: torch.Tensor, initial_faces: torch.Tensor, n_expr: int, mode: str, latent_dim: int,
                  hidden: int, sh_degree: int, seed: int) -> AvatarModel:
    """One Gaussian per face in ``initial_faces`` at its centre, local scale 1 (the face's size), opacity 0.1
    (GaussianAvatars' start); random colours (SH) or small random latents (MLP)."""
    generator = torch.Generator().manual_seed(seed)
    model = AvatarModel(faces, initial_faces, n_expr, mode, latent_dim, hidden, sh_degree)
    with torch.no_grad():
        if mode == "sh":
            model.sh[:, 0] = (torch.rand(len(model), 3, generator=generator) - 0.5) / SH_C0
        else:
            model.latents.normal_(0.0, 0.1, generator=generator)
            for layer in (model.mlp.expr_in, model.mlp.latent_in, model.mlp.view_in, model.mlp.out):
                torch.nn.init.normal_(layer.weight, 0.0, 1.0 / math.sqrt(layer.weight.shape[1]), generator=generator)
                if layer.bias is not None:
                    layer.bias.zero_()
    return model
