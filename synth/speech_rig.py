"""The speech rig's tracking: the synthetic performance written as FLAME tracking outputs of a root.

A speech model needs more sentences than tracking can afford here (seconds of CPU per frame), so the speech
rig's root gets the tracking files `gsdata track` would write (NeRSemble tracking.npz, GaussianAvatars
flame_param, the tracked mesh and the manifest), made from the rig's own FLAME parameters and marked
``source: synthetic-ground-truth`` in the manifest.
"""

from __future__ import annotations

import numpy as np

from gsdata import schema
from gsdata.layout import Layout
from gsdata.records.sequence import read_sequence_meta
from synth.truth import TruthLayout

SOURCE = "synthetic-ground-truth"


def performance_sequence(truth: TruthLayout, take: str, n_frames: int):
    """The take's true FLAME parameters for its first n_frames frames, as tracking's FlameSequence."""
    from tracking.fitting.params import FlameSequence

    with np.load(truth.flame(take)) as d:
        n = min(n_frames, len(d["expr"]))
        return FlameSequence(shape=d["shape"], expr=d["expr"][:n], rotation=d["rotation"][:n],
                             neck_pose=d["neck_pose"][:n], jaw_pose=d["jaw_pose"][:n], eyes_pose=d["eyes_pose"][:n],
                             translation=d["translation"][:n], frames=np.arange(n), flame_version="synthetic")


def install_tracking(layout: Layout, truth: TruthLayout) -> list[str]:
    """Write every sequence's tracking outputs from the truth (the root's head model, models/flame, must
    exist: `gsdata run flame-model`); returns the sequences written."""
    from tracking.fitting.formats import write_flame_param, write_tracking_npz
    from tracking.fitting.model import read_model

    assets = read_model(layout.flame_model_dir).assets

    written = []
    for s in layout.subjects():
        for q in layout.sequences(s):
            meta = read_sequence_meta(layout, s, q)
            if not meta.take or not truth.flame(meta.take).is_file():
                continue
            seq = performance_sequence(truth, meta.take, meta.n_frames)
            layout.tracking_dir(s, q).mkdir(parents=True, exist_ok=True)
            write_tracking_npz(layout.tracking_npz(s, q), seq)
            verts = np.load(truth.vertices(meta.take), mmap_mode="r")[: seq.n_frames]
            np.savez_compressed(layout.tracking_mesh(s, q), vertices=np.asarray(verts, np.float32),
                                faces=np.asarray(assets.f, np.int32), frames=seq.frames.astype(np.int32))
            files = [layout.relative(layout.tracking_npz(s, q))]
            for i in range(seq.n_frames):
                write_flame_param(layout.flame_param(s, q, i), seq, i, n_vertices=assets.n_vertices, fsync=False)
                files.append(layout.relative(layout.flame_param(s, q, i)))
            schema.write(layout.tracking_manifest(s, q), "tracking-manifest", {
                "subject": s, "sequence": q, "flame_version": "synthetic", "source": SOURCE,
                "n_frames": seq.n_frames, "n_shape": int(seq.shape.shape[0]), "n_expr": seq.n_expr,
                "files": files})
            written.append(q)
    return written


def main(argv: list[str] | None = None) -> int:
    """`python -m synth.speech_rig ROOT GT`: write the speech rig root's tracking from its ground truth."""
    import argparse
    from pathlib import Path

    parser = argparse.ArgumentParser(prog="python -m synth.speech_rig", description=main.__doc__)
    parser.add_argument("root", type=Path, help="the dataset root (after ingest, split and flame-model)")
    parser.add_argument("gt", type=Path, help="the rig's ground_truth folder")
    args = parser.parse_args(argv)
    written = install_tracking(Layout(args.root.absolute()), TruthLayout(args.gt.absolute()))
    print(f"speech rig: tracking of {len(written)} sequence(s) written from the performance ({SOURCE})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
