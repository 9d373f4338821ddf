"""Build the report: the index page (DAG status, per-step metric tables, `gsdata eval`'s metrics and tables,
subject links), one page
per subject (its calibration, subject-level steps, sequences) and one per sequence (sync, words
with audio, mattes, landmarks, tracking overlays and QA, every picture its steps drew)."""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path

from gsdata import atomic, console, schema
from gsdata.dataset import now_iso
from gsdata.errors import GsdataError
from gsdata.layout import Layout
from gsdata.report import html as H
from gsdata.report.assets import Assets
from gsdata.report.config import ReportConfig
from gsdata.report.records import EvalReport, StageReport, Unreadable, eval_reports, stage_reports
from gsdata.report.sections import ReportSummary, pictures, step_tables
from gsdata.report.sequence import sequence_page
from gsdata.status import STATES, StatusTable


def page_name(subject: str, sequence: str | None = None) -> str:
    return f"{subject}__{sequence}.html" if sequence else f"{subject}.html"


def build_report(layout: Layout, config: ReportConfig, out: Path, status: StatusTable | None) -> ReportSummary:
    out = Path(out).absolute()
    folder = out.parent / f"{out.stem}_files"
    assets = Assets(folder, config.thumb_px)
    reports, unreadable = stage_reports(layout)
    evaluations, bad_evaluations = eval_reports(layout)
    unreadable = unreadable + bad_evaluations
    summary = ReportSummary(out)
    by_subject: dict[str, list[StageReport]] = defaultdict(list)
    for r in reports:
        if r.subject:
            by_subject[r.subject].append(r)
    subjects = sorted(set(layout.subjects()) | set(by_subject))
    for s in subjects:
        _write(folder / page_name(s), _subject_page(layout, s, by_subject[s], assets, config, summary), summary)
    rel = os.path.relpath(folder, out.parent)
    _write(out, _index_page(layout, reports, evaluations, unreadable, status, subjects, rel, assets, config,
                            summary), summary)
    return summary


def _write(path: Path, text: str, summary: ReportSummary) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic.write_text(path, text, fsync=False)
    summary.pages.append(path)


def _status_html(status: StatusTable | None) -> list[str]:
    if status is None:
        return ["<p class=\"note\">No DAG status (no steps are known to this root).</p>"]
    rows = []
    for step, per in status.counts.items():
        if not per:
            rows.append([H.esc(step), "(no items)", *["0"] * len(STATES)])
        for subject, counts in sorted(per.items()):
            rows.append([H.esc(step), H.esc(subject)] + [f"<td class=\"{s if counts[s] else ''}\">{counts[s]}</td>"
                                                        for s in STATES])
    body = ["<h2>DAG status</h2>", H.table(["step", "subject", *STATES], rows, left=2)]
    if status.failures:
        body += ["<h3>Failures</h3>", H.table(["step", "item", "error"], [
            [H.esc(s), H.esc(i), f"<td class=\"l\"><pre class=\"err\">{H.esc(e.strip())}</pre></td>"]
            for s, i, e in status.failures[:200]], left=3)]
    return body


def _eval_html(evaluations: list[EvalReport]) -> list[str]:
    if not evaluations:
        return []
    body = ["<h2>Evaluation against the ground truth</h2>",
            "<p class=\"note\">What <code>gsdata eval</code> measured (reports/eval/): on a synthetic rig, each stage "
            "against the rig's ground truth; the avatar against the captured frames.</p>"]
    for e in evaluations:
        body += [f"<h3 id=\"eval-{H.esc(e.stage)}\">eval {H.esc(e.stage)}</h3>", H.eval_tables(e)]
    return body


def _index_page(layout: Layout, reports: list[StageReport], evaluations: list[EvalReport],
                unreadable: list[Unreadable], status: StatusTable | None, subjects: list[str], rel: str,
                assets: Assets, config: ReportConfig, summary: ReportSummary) -> str:
    body = [f"<h1>gsdata report: {H.esc(layout.root.name)}</h1>",
            f"<p class=\"note\">Root <code>{H.esc(layout.root)}</code>, written {H.esc(now_iso())} by "
            "<code>gsdata report</code> from the stage reports under reports/.</p>"]
    body += ["<h2>Subjects</h2><ul>"] + [f"<li><a href=\"{H.esc(rel)}/{H.esc(page_name(s))}\">{H.esc(s)}</a></li>"
                                         for s in subjects] + ["</ul>"]
    body += _status_html(status)
    if unreadable:
        body += ["<h2>Unreadable reports</h2><ul>"] + [f"<li>{H.esc(u.path)}: {H.esc(u.error)}</li>"
                                                       for u in unreadable] + ["</ul>"]
    body.append("<h2>Stage metrics</h2>")
    if reports:
        body += step_tables(reports, config,
                            lambda r: f"{rel}/{page_name(r.subject, r.sequence)}" if r.subject else None)
    else:
        body.append("<p class=\"note\">No stage has written a report yet.</p>")
    body += _eval_html(evaluations)
    figures = [H.Figure(f"{rel}/{f.thumb}", f"{rel}/{f.full}", f.caption, f.video)
               for f in pictures([r for r in reports if not r.subject], layout, assets, summary)]
    if figures:
        body += ["<h2>Pictures</h2>"] + [H.figure(f) for f in figures]
    if summary.problems:
        body += ["<h2>Not drawn</h2><ul>"] + [f"<li>{H.esc(p)}</li>" for p in summary.problems] + ["</ul>"]
    return H.page(f"gsdata report {layout.root.name}", body)


def _subject_page(layout: Layout, s: str, reports: list[StageReport], assets: Assets, config: ReportConfig,
                  summary: ReportSummary) -> str:
    own = [r for r in reports if not r.sequence]
    sequences = sorted(set(layout.sequences(s)) | {r.sequence for r in reports if r.sequence})
    for q in sequences:
        page = sequence_page(layout, s, q, [r for r in reports if r.sequence == q], assets, config, summary)
        _write(assets.folder / page_name(s, q), page, summary)
    body = [f"<p><a href=\"../{H.esc(summary.index.name)}\">index</a></p>", f"<h1>Subject {H.esc(s)}</h1>"]
    rig = layout.rig_file(s)
    if rig.is_file():
        try:
            doc = schema.read(rig, "rig")
            body.append(f"<p>Rig <b>{H.esc(doc['name'])}</b>: {len(doc['cameras'])} cameras at {doc['fps']} fps.</p>")
        except GsdataError as e:
            summary.problems.append(str(e))
    body += [H.figure(f) for f in pictures(own, layout, assets, summary)]
    body += ["<h2>Sequences</h2>", H.table(["sequence", "steps reported", "warnings"], [
        [f"<a href=\"{H.esc(page_name(s, q))}\">{H.esc(q)}</a>",
         H.esc(len({r.step for r in reports if r.sequence == q})),
         H.esc(sum(len(r.warnings) for r in reports if r.sequence == q))] for q in sequences])]
    body += ["<h2>Subject steps</h2>"] + step_tables(own, config)
    body += ["<h2>Sequence steps</h2>"] + step_tables([r for r in reports if r.sequence], config,
                                                       lambda r: page_name(s, r.sequence))
    console.say(f"gsdata report: subject {s}: {len(sequences)} sequences")
    return H.page(f"gsdata report {s}", body)
