"""The head model tracking fits: a FLAME-format folder the user configures.

The `flame-model` step copies the configured model (teeth added) into the dataset root once, so every
tracking item reads the same validated files and records which model it used. The folder is FLAME (2020
or 2023) as downloaded, or the synthetic rig's head (`gsdata synth-rig OUT` writes OUT/flame), read the
same way; a model whose pickle records the version 'synthetic' is marked so in model.json and every report.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracking.flame import FlameAssets, add_teeth, load_flame_dir, save_flame_dir, subdivide_region

MODEL_JSON = "model.json"
SYNTHETIC_NOTE = ("synthetic FLAME-format head model (the synthetic rig's): numbers measured with it "
                  "describe the tracker, not FLAME")
NO_MODEL = ("no FLAME folder configured: set flame_dir in the [track.model] section of the root's gsdata.toml, or "
            "$GSDATA_FLAME_DIR, to a FLAME download (generic_model.pkl or flame2023.pkl, FLAME_masks.pkl, "
            "landmark_embedding.npy) or to the synthetic rig's head model (gsdata synth-rig OUT writes OUT/flame)")


class ModelError(ValueError):
    """The head model cannot be used for tracking; the message names the file and what is missing."""


@dataclass(frozen=True, eq=False)
class HeadModel:
    """A FLAME-format model ready to fit: assets with teeth, and where they came from."""

    assets: FlameAssets
    version: str
    """'2020', '2023' or 'synthetic'."""
    source: str
    """The FLAME folder it was read from, or the synthetic note."""

    @property
    def synthetic(self) -> bool:
        return self.version == "synthetic"

    def region(self, name: str) -> np.ndarray:
        """(n,) vertex ids of a FLAME_masks region; clear error when the model has no such region."""
        if name not in self.assets.masks:
            raise ModelError(f"{self.source}: the model has no '{name}' region (FLAME_masks.pkl); "
                             f"it has {sorted(self.assets.masks)}")
        return np.asarray(self.assets.masks[name], dtype=np.int64)


def prepare_model(flame_dir: Path | None, teeth: bool) -> HeadModel:
    """Read the configured FLAME folder (teeth added when asked and absent)."""
    if flame_dir is None:
        raise ModelError(NO_MODEL)
    assets = load_flame_dir(flame_dir)
    if assets.landmarks is None:
        raise ModelError(f"{flame_dir}: landmark_embedding.npy is missing; tracking needs the 68-point embedding")
    if teeth and "teeth" not in assets.masks:
        assets = subdivide_region(add_teeth(assets), "teeth")
    source = f"{flame_dir}: {SYNTHETIC_NOTE}" if assets.version == "synthetic" else str(flame_dir)
    return HeadModel(assets=assets, version=assets.version, source=source)


def write_model(model: HeadModel, folder: Path) -> None:
    """The model's FLAME files plus model.json (version, source, counts) into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    save_flame_dir(model.assets, folder)
    info = {"version": model.version, "source": model.source, "synthetic": model.synthetic,
            "n_vertices": model.assets.n_vertices, "n_faces": model.assets.n_faces,
            "n_shape": model.assets.n_shape, "n_expr": model.assets.n_expr, "teeth": "teeth" in model.assets.masks}
    (folder / MODEL_JSON).write_text(json.dumps(info, indent=2) + "\n")


def read_model(folder: Path) -> HeadModel:
    """Read a folder written by :func:`write_model`."""
    info_path = folder / MODEL_JSON
    if not info_path.is_file():
        raise ModelError(f"{info_path}: missing; run `gsdata run flame-model` first")
    info = json.loads(info_path.read_text())
    assets = load_flame_dir(folder)
    if assets.landmarks is None:
        raise ModelError(f"{folder}: landmark_embedding.npy is missing")
    return HeadModel(assets=assets.replace(version=info["version"]), version=info["version"], source=info["source"])
