"""One sequence's page: sync plot, words over the speech with its audio, matte and landmark contact
sheets, tracking overlays and per-frame QA, and every picture its steps drew."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from gsdata import schema
from gsdata.errors import GsdataError
from gsdata.layout import Layout
from gsdata.records.alignment import read_words
from gsdata.records.sequence import SequenceMeta, read_sequence_meta_file
from gsdata.report import html as H
from gsdata.report import plots
from gsdata.report.assets import Assets
from gsdata.report.config import ReportConfig
from gsdata.report.records import StageReport
from gsdata.report.sections import ReportSummary, pictures, step_tables
from gsdata.report.sheets import landmark_sheet, matte_sheet, sheet_frames
from gsdata.rig import read_rig

PROBLEMS = (GsdataError, OSError, ValueError, KeyError)


def sequence_page(layout: Layout, s: str, q: str, reports: list[StageReport], assets: Assets, config: ReportConfig,
                  summary: ReportSummary) -> str:
    key = f"{s}__{q}"
    body = [f"<p><a href=\"../{H.esc(summary.index.name)}\">index</a> / <a href=\"{H.esc(s)}.html\">{H.esc(s)}</a></p>",
            f"<h1>{H.esc(s)} / {H.esc(q)}</h1>"]

    def part(title: str, what: Path, draw: Callable[[], list[str]]) -> None:
        try:
            html = draw()
        except PROBLEMS as e:
            summary.problems.append(f"{s}/{q} {title}: {what}: {e}")
            html = [f"<p class=\"note\">not drawn: {H.esc(what)}: {H.esc(e)}</p>"]
        if html:
            body.extend([f"<h2>{H.esc(title)}</h2>", *html])

    meta_path = layout.sequence_meta(s, q)
    meta = None
    if meta_path.is_file():
        try:
            meta = read_sequence_meta_file(meta_path)
        except GsdataError as e:
            summary.problems.append(str(e))
    if meta is not None:
        body.append(f"<p>&ldquo;{H.esc(meta.text or '')}&rdquo; &middot; {meta.n_frames} frames at {meta.fps:g} fps, "
                    f"cameras {H.esc(', '.join(meta.cameras))}</p>")
        wav = layout.audio_original(s, q)
        if wav.is_file():
            part("Audio-video sync", wav, lambda: _sync(assets, meta, meta_path, wav, key))
        frames = sheet_frames(meta.n_frames, config.sheet_frames)
        mattes = [layout.mattes_dir(s, q, c) for c in meta.cameras]
        part("Mattes", layout.sequence_dir(s, q) / "mattes",
             lambda: _sheet(assets, lambda: matte_sheet(layout, s, q, meta.cameras, frames, config.sheet_tile_px),
                            f"{key}__mattes.png", f"mattes of frames {frames} (rows: {', '.join(meta.cameras)})",
                            [meta_path, *mattes]))
        widths = _widths(layout, s)
        marks = [layout.landmarks_2d(s, q, c) for c in meta.cameras]
        part("Landmarks", layout.sequence_dir(s, q) / "landmarks",
             lambda: _sheet(assets, lambda: landmark_sheet(layout, s, q, meta.cameras, frames, widths,
                                                           config.sheet_tile_px),
                            f"{key}__landmarks.png", f"2D landmarks of frames {frames}; red border: no detection",
                            [meta_path, *marks]))
    alignment, speech = layout.alignment_file(s, q), layout.audio_speech(s, q)
    if alignment.is_file() and speech.is_file():
        part("Words", alignment, lambda: _words(assets, alignment, speech, key))
    figures = [H.figure(f) for f in pictures(reports, layout, assets, summary)]
    if figures:
        body += ["<h2>Step pictures</h2>", *figures]
    track = [r for r in reports if r.step == "track"]
    if track and track[0].details.get("per_frame"):
        part("Tracking QA per frame", track[0].path, lambda: _qa(assets, layout, s, q, track[0], key))
    body += ["<h2>Steps</h2>"] + step_tables(reports, config)
    return H.page(f"gsdata report {s}/{q}", body, script=True)


def _fresh(out: Path, *inputs: Path) -> bool:
    """Whether a picture made earlier is newer than everything it was drawn from (a second report of an
    unchanged root redraws nothing)."""
    try:
        return out.is_file() and out.stat().st_mtime >= max(p.stat().st_mtime for p in inputs if p.exists())
    except ValueError:
        return False


def _widths(layout: Layout, s: str) -> dict[str, int]:
    rig = layout.rig_file(s)
    return {c.serial: c.width for c in read_rig(rig).cameras} if rig.is_file() else {}


def _sheet(assets: Assets, draw, name: str, caption: str, inputs: list[Path]) -> list[str]:
    """A contact sheet (drawn again only when one of `inputs` changed); none when nothing exists to draw."""
    if not any(p.exists() for p in inputs[1:]):
        return []
    made = assets.path(f"made/{name}")
    if _fresh(made, *inputs):
        return [H.figure(assets.picture(made, name, caption))]
    image = draw()
    return [] if image is None else [H.figure(assets.image(image, name, caption))]


def _sync(assets: Assets, meta: SequenceMeta, meta_path: Path, wav: Path, key: str) -> list[str]:
    path = assets.path(f"made/{key}__sync.png")
    if not _fresh(path, wav, meta_path):
        plots.sync_plot(path, meta, wav)
    issues = ", ".join(f"{c} frame {i.frame} {i.kind}" for c, i in meta.frame_issues) or "none"
    return [H.figure(assets.picture(path, f"{key}__sync.png", "speech and trigger channels; green: fitted video "
                                    "start and end; red: dropped frames, orange: corrupt frames")),
            f"<p>Frame issues: {H.esc(issues)}</p>"]


def _words(assets: Assets, alignment: Path, speech: Path, key: str) -> list[str]:
    words = read_words(alignment)
    path, audio = assets.path(f"made/{key}__words.png"), f"audio/{key}.wav"
    if _fresh(path, alignment, speech) and _fresh(assets.path(audio), speech):
        duration = plots.wav_seconds(speech)
    else:
        duration = plots.words_plot(path, speech, words)
        rate, samples = plots.read_wav(speech)
        assets.audio(rate, samples[:, 0], f"{key}.wav")
    fig = assets.picture(path, f"{key}__words.png", "words")
    return [H.word_player(fig.full, audio, duration, words, key),
            "<p class=\"note\">Play, or click a word to hear it; the word being spoken is highlighted.</p>"]


def _qa(assets: Assets, layout: Layout, s: str, q: str, track: StageReport, key: str) -> list[str]:
    flagged: list[int] = []
    manifest = layout.tracking_manifest(s, q)
    if manifest.is_file():
        flagged = list(schema.read(manifest, "tracking-manifest").get("qa", {}).get("flagged_frames", []))
    path = assets.path(f"made/{key}__qa.png")
    if not _fresh(path, track.path, manifest):
        plots.qa_plot(path, track.details["per_frame"], flagged)
    return [H.figure(assets.picture(path, f"{key}__qa.png", f"per-frame tracking QA; frames failing a threshold: "
                                    f"{flagged or 'none'}"))]
