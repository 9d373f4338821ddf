"""The speech model's config ([train.speech] in gsdata.toml, --set train.speech.GROUP.KEY=VALUE)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class SpeechModelConfig:
    """Sizes of the networks of Fig. 4 (the paper's values are the defaults)."""

    lip_dim: int = 64
    """Latent width of the Lip Transformer Encoder (features, >= 8)."""
    wrinkle_dim: int = 64
    """Latent width of the Wrinkle Transformer Encoder (features, >= 8)."""
    expr_dim: int = 128
    """Latent width of the Expression Encoder (features, >= 8)."""
    decoder_dim: int = 128
    """Width of the motion decoder; [lip; Expression2Latent] is projected to it (features, divisible by heads)."""
    heads: int = 4
    """Attention heads of every transformer layer (>= 1)."""
    feedforward: int = 1024
    """Feed-forward width of each decoder block (features)."""
    encoder_layers: int = 2
    """Transformer layers of each of the three encoders (>= 1)."""
    decoder_layers: int = 2
    """Transformer decoder blocks (>= 1)."""
    alignment_mask: bool = True
    """Cross-attention sees only the same frame (Eq. 13); False lets every frame attend to every frame
    (the Table 4 ablation)."""
    wrinkle_features: bool = True
    """Train the Wrinkle Encoder on image wrinkle features (Eq. 10); False feeds zeros in their place
    (the Table 4 ablation)."""
    pretrain_encoders: bool = True
    """Train the lip / wrinkle / expression encoders on their own targets first (App. B); False trains
    them only through L_vertices."""


@dataclass(frozen=True)
class SpeechAudioConfig:
    """The wav2vec 2.0 feature extractor and its input."""

    wav2vec2_dir: str | None = None
    """Local Hugging Face wav2vec2 folder (config.json + weights); None reads $GSDATA_WAV2VEC2_DIR; with
    neither the same conv stack is randomly initialised and trained with the rest."""
    train_encoder: bool | None = None
    """Train the conv feature extractor with the rest: None trains it when randomly initialised and
    freezes pretrained weights (the paper); False freezes it either way (the 'w/o audio fine-tuning'
    ablation, and the fast path: frozen features are computed once per sequence); True fine-tunes it."""
    sample_rate: int = 16_000
    """Rate the encoder reads (Hz); wav2vec2 was trained at 16 kHz."""


@dataclass(frozen=True)
class SpeechScheduleConfig:
    """App. B's schedule: encoders, then vertices only, then alternating vertices / photometric."""

    encoder_iterations: int = 100
    """Iterations training the three encoders on Eq. 9-11 (one sequence each; >= 0). CPU default; the paper
    trains 10K on a GPU."""
    vertex_iterations: int = 200
    """Iterations with L_vertices alone (Eq. 16; >= 0). CPU default; the paper: 2K."""
    alternating_iterations: int = 0
    """Iterations alternating (a) L_vertices and (b) L_photo (>= 0). CPU default 0; the paper's total is 100K."""
    learning_rate: float = 1e-4
    """Adam learning rate (the paper: 1e-4)."""
    photo_weight: float = 1.0
    """Weight of L_photo in step (b) (Eq. 18-21)."""
    photo_learning_rate: float = 1e-4
    """Adam learning rate of step (b)'s colour MLP and latents (the paper: 1e-4, as the rest)."""
    photo_frames: int = 4
    """Frames of the iteration's sequence crop rendered per step (b) iteration, drawn at random (>= 1); the
    paper renders every frame, a GPU budget."""
    photo_views: int = 1
    """Training-camera views rendered per chosen frame, drawn at random (>= 1)."""
    checkpoint_every: int = 500
    """Iterations between atomic checkpoints (>= 1)."""
    seed: int = 0
    """Seeds initialisation and the order sequences are drawn in."""


@dataclass(frozen=True)
class SpeechDataConfig:
    """What the model is trained on."""

    wrinkle_camera: str | None = None
    """Serial of the camera wrinkle features are taken from; None: the first camera of each sequence
    that has frames (a frontal one on the speech rig)."""
    wrinkle_downscale: int = 1
    """Image pyramid level the wrinkle features read (1, 2 or 4)."""
    wrinkle_grid: int = 4
    """Wrinkle features per frame are the ridge response pooled over a grid x grid tiling (cells per side)."""
    max_frames: int = 600
    """Longest stretch of a sequence used per iteration (frames); longer sequences are cropped at random."""


@dataclass(frozen=True)
class SpeechConfig:
    """The audio-driven sequence model of Sec. 4.2 and its training (App. B)."""

    model: SpeechModelConfig = field(default_factory=SpeechModelConfig)
    """Network sizes and the Table 4 switches."""
    audio: SpeechAudioConfig = field(default_factory=SpeechAudioConfig)
    """The wav2vec2 feature extractor."""
    schedule: SpeechScheduleConfig = field(default_factory=SpeechScheduleConfig)
    """App. B's iterations, optimiser and checkpoints."""
    data: SpeechDataConfig = field(default_factory=SpeechDataConfig)
    """Wrinkle features and sequence crops."""
