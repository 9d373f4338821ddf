"""The train stage's config ([train] in gsdata.toml, --set train.avatar.KEY=VALUE): one group per model."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from training.speech.config import SpeechConfig
from training.splat.settings import SplatSettings


@dataclass(frozen=True)
class LossConfig:
    """Weights of the terms of the paper's Eq. 8 (App. B.1 values) and GaussianAvatars' regularisers."""

    ssim_weight: float = 0.2
    """Share of D-SSIM in the photometric loss, (1 - w) L1 + w (1 - SSIM) (0..1; 3DGS / GaussianAvatars 0.2)."""
    lambda_position: float = 0.01
    """lambda_pos: weight of mean(relu(|mu_local| - threshold_position)) (>= 0; paper 0.01)."""
    threshold_position: float = 1.0
    """Local distance from the face centre beyond which a Gaussian is pushed back, face units (> 0; GA 1)."""
    lambda_scaling: float = 1.0
    """lambda_s: weight of mean(relu(exp(s_local) - threshold_scaling)) (>= 0; paper 1)."""
    threshold_scaling: float = 0.6
    """Local scale above which a Gaussian is penalised, face units (> 0; GaussianAvatars 0.6)."""
    perceptual: bool = False
    """Use the global (Eq. 3-5), patch (Eq. 6) and wrinkle (Eq. 7) losses (training/perceptual). Off by
    default until their cost on the CI rig is measured against the 15-minute budget."""
    global_backbone: Literal["facerec", "vgg"] = "facerec"
    """Network of the global loss: dlib's face-recognition ResNet ported to torch, or VGG16 (the stand-in,
    used with a warning when the port is unavailable)."""
    global_downscale: int = 4
    """The global loss sees the image shrunk by this factor (>= 1; paper: 1604x1100 -> 401x275, i.e. 4)."""
    patches: int = 16
    """Random face patches per iteration for the patch loss (>= 1; paper 16)."""
    patch_fraction: float = 128 / 1604
    """Patch edge as a share of the image width (0..1; paper 128 px of 1604), at least 16 px."""
    wrinkle_detector: str | None = None
    """Path of a learned wrinkle detector (TorchScript or CreaseNet state dict); None: the Hessian ridge bank."""
    lambda_global: float = 1.0
    """lambda_g: global perceptual loss weight (>= 0; paper 1)."""
    lambda_patch: float = 0.001
    """lambda_p: patch perceptual loss weight (>= 0; paper 0.001)."""
    lambda_wrinkle: float = 10.0
    """lambda_w: wrinkle loss weight (>= 0; paper 10)."""


@dataclass(frozen=True)
class LearningRates:
    """Adam learning rates per attribute (GaussianAvatars' defaults; positions in face-local units)."""

    position_init: float = 5e-3
    """Initial learning rate of the local positions (> 0; paper 5e-3)."""
    position_final: float = 5e-5
    """Final learning rate of the local positions, reached by exponential decay at the last iteration (> 0)."""
    scaling: float = 0.017
    """Learning rate of the local log-scales (> 0; GaussianAvatars 0.017)."""
    rotation: float = 0.001
    """Learning rate of the local quaternions (> 0; GaussianAvatars 0.001)."""
    opacity: float = 0.05
    """Learning rate of the opacity logits (> 0; GaussianAvatars 0.05)."""
    sh: float = 0.0025
    """Learning rate of the SH DC coefficients (SH path; > 0; 3DGS 0.0025; higher bands get 1/20 of it)."""
    mlp: float = 1e-3
    """Learning rate of the colour MLP's weights (> 0)."""
    latent: float = 2.5e-3
    """Learning rate of the per-Gaussian latents z_i (> 0)."""


@dataclass(frozen=True)
class DensifyConfig:
    """Adaptive density control (3DGS / GaussianAvatars), scaled to our iteration counts."""

    interval: int = 100
    """Densify and prune every this many iterations (>= 1; paper 5000 of 100,000)."""
    start: int = 100
    """First iteration that densifies (>= 0)."""
    stop_fraction: float = 0.8
    """Densification stops after this share of the iterations (0..1), so the last ones only refine."""
    grad_threshold: float = 0.0002
    """Mean screen-space gradient norm (NDC units, as 3DGS) above which a Gaussian is cloned or split (> 0)."""
    percent_dense: float = 0.01
    """Gaussians whose largest world scale is below this share of the scene extent are cloned, others
    split (0..1; 3DGS 0.01)."""
    volume_pruning: bool = True
    """Keep the top K Gaussians by opacity x s_x s_y s_z at every pruning step (paper Eq. 1); False:
    GaussianAvatars' opacity threshold pruning."""
    max_gaussians: int = 25_000
    """K of the volume-based pruning (>= 1; paper 25,000)."""
    min_opacity: float = 0.005
    """Opacity below which a Gaussian is pruned (both recipes; 0..1; 3DGS 0.005)."""


@dataclass(frozen=True)
class ColourConfig:
    """How Gaussians get their colour."""

    mode: Literal["mlp", "sh"] = "mlp"
    """mlp: the paper's colour MLP of (expression, latent z_i, view direction) (Eq. 2); sh: per-Gaussian
    spherical harmonics (GaussianAvatars; the "w/o Color MLP" row)."""
    latent_dim: int = 16
    """Size of each Gaussian's latent z_i (>= 1)."""
    hidden: int = 64
    """Width of the colour MLP's hidden layer (>= 1)."""
    sh_degree: int = 1
    """SH degree of the SH path (0..3; GaussianAvatars 3)."""


@dataclass(frozen=True)
class AvatarConfig:
    """The Gaussian avatar (paper Sec. 4.1): FLAME-bound Gaussians trained on the GaussianAvatars export."""

    iterations: int = 3000
    """Training iterations, one view each (>= 1; paper 100,000 on a GPU)."""
    downscale: int = 2
    """Train and evaluate on the export's images shrunk by this integer factor (>= 1; CPU default: /2)."""
    seed: int = 0
    """Seed of the view order, the initial colours and the latents."""
    teeth_subdivision: bool = True
    """Four-way subdivide the teeth faces before initialisation (the paper's mouth subdivision), when the
    head model has a 'teeth' region and its teeth are not subdivided yet."""
    backend: Literal["auto", "cpu", "torch", "gsplat"] = "auto"
    """Splat renderer backend; auto: gsplat on a GPU, else the numba cpu one."""
    val_camera: str | None = None
    """Serial of the held-out camera when the export's transforms name cameras (camera_id); None: the
    export's val split, or, with no val split, the working camera nearest the mean viewing direction."""
    checkpoint_every: int = 250
    """Write a checkpoint every this many iterations (>= 1); a killed run resumes from the last one."""
    log_every: int = 25
    """Record loss / PSNR / Gaussian count every this many iterations (>= 1)."""
    threads: int = 0
    """torch and numba threads (0: the item's share of the cores)."""
    video_frames: int = 48
    """Frames of the report's orbit video of a test sequence (>= 2)."""
    lr: LearningRates = field(default_factory=LearningRates)
    """Adam learning rates."""
    loss: LossConfig = field(default_factory=LossConfig)
    """Loss weights."""
    densify: DensifyConfig = field(default_factory=DensifyConfig)
    """Densification and pruning."""
    colour: ColourConfig = field(default_factory=ColourConfig)
    """Colour model."""
    splat: SplatSettings = field(default_factory=SplatSettings)
    """Splatting maths settings."""

    def __post_init__(self) -> None:
        if self.iterations < 1 or self.downscale < 1 or self.checkpoint_every < 1 or self.log_every < 1:
            raise ValueError("AvatarConfig: iterations, downscale, checkpoint_every and log_every must be >= 1")
        if self.densify.max_gaussians < 1 or self.densify.interval < 1:
            raise ValueError("AvatarConfig: densify.max_gaussians and densify.interval must be >= 1")
        if not 0 <= self.colour.sh_degree <= 3:
            raise ValueError(f"AvatarConfig: colour.sh_degree must be 0..3, got {self.colour.sh_degree}")


@dataclass(frozen=True)
class TrainConfig:
    """The train stage: the Gaussian avatar and the speech model, each step keyed by its own group."""

    avatar: AvatarConfig = field(default_factory=AvatarConfig)
    """The Gaussian avatar (paper Sec. 4.1)."""
    speech: SpeechConfig = field(default_factory=SpeechConfig)
    """The audio-driven sequence model (paper Sec. 4.2)."""
