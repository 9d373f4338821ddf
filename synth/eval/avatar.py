"""`gsdata eval --stage avatar`: each subject's trained avatar re-rendered from its saved files.

No ground truth beyond the captured frames is needed (as the paper): the avatar (training/<s>/avatar/avatar.pt)
is drawn at the resolution it was trained at (its config.json) on the held-out camera over the avatar frames
(novel view, psnr_val / ssim_val) and on the test split's views, every camera (novel expression, psnr_test /
ssim_test), against the export's frames composited over white. Metrics are means over subjects' views.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gsdata.layout import Layout
from gsdata.step import ItemFilter


def evaluate(layout: Layout, gt: Path, flt: ItemFilter) -> dict[str, float]:
    from training.avatar.dataset import held_out_split, read_avatar_folder
    from training.avatar.evaluate import score_views
    from training.avatar.head import AvatarHead
    from training.avatar.model import AvatarModel
    from training.avatar.train import Frames
    from training.splat.settings import SplatSettings

    rows: dict[str, list[float]] = {"psnr_val": [], "ssim_val": [], "psnr_test": [], "ssim_test": [],
                                    "n_gaussians": []}
    for subject in layout.subjects():
        folder_out = layout.training_dir(subject, "avatar")
        if (flt.subjects and subject not in flt.subjects) or not (folder_out / "avatar.pt").is_file():
            continue
        config = json.loads((folder_out / "config.json").read_text())
        model = AvatarModel.load(folder_out / "avatar.pt")
        folder = read_avatar_folder(layout.export_dir(subject, "gaussianavatars"))
        head = AvatarHead.from_dir(layout.flame_model_dir, bool(config["teeth_subdivision"]))
        frames = Frames(folder, head, int(config["downscale"]))
        _, held_out = held_out_split(folder, config.get("val_camera"))
        settings = SplatSettings(**config["splat"])
        val = score_views(model, frames, held_out, "auto", settings)
        test = score_views(model, frames, folder.views("test"), "auto", settings)
        rows["psnr_val"].append(val.psnr)
        rows["ssim_val"].append(val.ssim)
        rows["psnr_test"].append(test.psnr)
        rows["ssim_test"].append(test.ssim)
        rows["n_gaussians"].append(float(len(model)))
    if not rows["n_gaussians"]:
        return {}
    return {name: float(np.nanmean(values)) for name, values in rows.items()}
