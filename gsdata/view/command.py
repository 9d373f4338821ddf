"""The `gsdata view` command: serve one sequence in the browser until Ctrl-C."""

from __future__ import annotations

import argparse
import signal
from pathlib import Path

from gsdata import console
from gsdata.registry import Stage
from gsdata.view.config import ViewConfig


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", type=Path, nargs="?", metavar="ROOT", help="dataset root (or --root / $GSDATA_ROOT)")


def _command(args: argparse.Namespace, config: ViewConfig) -> int:
    from gsdata.cli import _csv
    from gsdata.dataset import open_root
    from gsdata.view.scene import load_scene, pick
    from gsdata.view.server import Viewer, _say

    layout = open_root(args.dataset or args.root)
    subject, sequence = pick(layout, _csv(args.subject), _csv(args.sequence))
    scene = load_scene(layout, subject, sequence)
    for note in scene.notes:
        console.say(f"gsdata view: {note}")
    # Ctrl-C must stop the server even when started where SIGINT was ignored (a background job).
    signal.signal(signal.SIGINT, signal.default_int_handler)
    viewer = Viewer(layout, scene, config)
    _say(viewer.summary())
    _say(f"open {viewer.url} (Ctrl-C stops)")
    try:
        viewer.run()
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()
    console.summary("gsdata view: stopped")
    return 0


STAGE = Stage(description="Serve a local web 3D viewer (viser) of one sequence: calibrated cameras with their "
              "frames, 3D landmarks, the tracked mesh over a timeline, a trained avatar's Gaussian splats.",
              config=ViewConfig, add_arguments=_arguments, command=_command)
