"""The `gsdata animate` command: drive a subject's trained speech model with any audio file."""

from __future__ import annotations

import argparse
from pathlib import Path

from gsdata import console
from gsdata.registry import Stage
from gsdata.step import NoParams


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--audio", type=Path, required=True, help="a WAV file: any rate, mono or stereo")
    parser.add_argument("-o", "--output", type=Path, required=True, help="the video to write (.mp4); the mesh "
                        "sequence goes beside it as .npz")
    parser.add_argument("--orbit", action="store_true", help="a virtual camera swinging around the head "
                        "(default: a fixed frontal one; --camera SERIAL renders from that calibrated camera)")
    parser.add_argument("--ply", action="store_true", help="also write one PLY mesh per frame (trimesh)")
    parser.add_argument("--strip", type=Path, default=None, metavar="PNG",
                        help="also write a strip of frames spread over the video, side by side, as a PNG")


def _command(args: argparse.Namespace, config: NoParams) -> int:
    from gsdata.cli import item_filter
    from gsdata.dataset import open_root
    from gsdata.errors import GsdataError
    from gsdata.media.image import write_png
    from training.speech import animate
    from training.speech.artifact import load_trained
    from training.speech.audio import load_waveform
    from training.speech.paths import trained_model_file

    layout = open_root(args.root)
    flt = item_filter(args)
    if len(flt.subjects or ()) != 1 or len(flt.cameras or ()) > 1:
        raise GsdataError("gsdata animate: name one subject with --subject (and at most one --camera)")
    if flt.cameras and args.orbit:
        raise GsdataError("gsdata animate: --camera and --orbit exclude each other")
    s = next(iter(flt.subjects))
    trained = load_trained(trained_model_file(layout, s))
    rate = trained.config.audio.sample_rate
    wave = load_waveform(args.audio, rate)
    verts, expr = trained.motion(wave)
    files = animate.write_meshes(args.output, verts, trained.subject.faces, trained.fps, args.ply)
    if flt.cameras:
        view = animate.rig_view(layout, s, next(iter(flt.cameras)), verts[0], len(verts))
    else:
        view = animate.virtual_view(trained.subject.template.mean(0), len(verts), args.orbit)
    rig, look = _avatar(layout, s, len(verts[0]))
    frames = animate.shaded_frames(verts, trained.subject.faces, view) if rig is None else \
        animate.avatar_frames(rig, verts, expr, view)
    animate.write_video(args.output, frames, trained.fps, wave, rate)
    if args.strip is not None:
        write_png(args.strip, animate.frame_strip(frames))
    console.summary(f"gsdata animate: {len(verts)} frames at {trained.fps:g} fps -> {args.output} "
                    f"({look}), meshes in {files[0]}")
    return 0


def _avatar(layout, subject: str, n_vertices: int):
    """(the subject's photometric.AvatarRig or None, how the video looks)."""
    from training.speech.photometric import AvatarRig, has_avatar

    if not has_avatar(layout, subject):
        return None, "shaded mesh: no trained Gaussian avatar"
    rig = AvatarRig.of(layout, subject)
    rig.check_mesh(n_vertices, str(layout.flame_model_dir))
    return rig, "the Gaussian avatar, " + ("colour MLP and latents refined by the speech model" if rig.refined
                                           else "its own colour MLP and latents")


STAGE = Stage(description="Turn an audio file into the subject's mesh animation (npz, optional PLY) and a "
              "video with the audio muxed in, at the rig's frame rate.",
              config=NoParams, add_arguments=_arguments, command=_command)
