"""Where the speech model's files live in a root (under training/<subject>/)."""

from __future__ import annotations

from pathlib import Path

from gsdata.layout import Layout

MODEL_DIR = "speech"
"""The speech step's output folder (model.pt)."""
RESUME_DIR = "speech-resume"
"""Checkpoints live outside the step's outputs, so a killed run resumes where it stopped."""
MODEL_FILE = "model.pt"


def trained_model_file(layout: Layout, subject: str) -> Path:
    return layout.training_dir(subject, MODEL_DIR) / MODEL_FILE


def resume_checkpoint(layout: Layout, subject: str, params_key: str) -> Path:
    """One checkpoint per config: a changed config trains afresh instead of resuming another's weights."""
    return layout.training_dir(subject, RESUME_DIR) / f"{params_key[:16]}.pt"


REFINED_COLOUR_FILE = "colour_mlp.pt"
"""Step (b)'s colour MLP and latents, in the avatar's colour_mlp.pt format, beside the speech model."""


def refined_colour_file(layout: Layout, subject: str) -> Path:
    return layout.training_dir(subject, MODEL_DIR) / REFINED_COLOUR_FILE


AVATAR_FILES = ("avatar.pt", "config.json", "report.json")
"""What the speech step reads of a trained avatar (training/<subject>/avatar/)."""


def avatar_dir(layout: Layout, subject: str) -> Path:
    """The avatar step's outputs (training/avatar)."""
    return layout.training_dir(subject, "avatar")


def export_folder(layout: Layout, subject: str) -> Path:
    """The GaussianAvatars export the avatar was trained on."""
    return layout.export_dir(subject, "gaussianavatars")
