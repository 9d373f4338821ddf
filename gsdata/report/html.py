"""HTML of the report pages: escaped text, tables, figures. No script or style is fetched: the
page's CSS and its few lines of JS are inline."""

from __future__ import annotations

import html
import math
from collections.abc import Callable
from dataclasses import dataclass

from gsdata.records.alignment import Word
from gsdata.report.records import EvalReport, StageReport

CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:1.5em auto;max-width:1200px;padding:0 1em;color:#222}
h1,h2,h3{font-weight:600} table{border-collapse:collapse;margin:.5em 0 1.2em;font-size:13px}
td,th{border:1px solid #ccc;padding:2px 6px;text-align:right} th{background:#eee}
table{display:block;overflow-x:auto;max-width:100%}
td.l,th.l{text-align:left} .fresh{background:#dff0d8} .stale{background:#fcf8e3}
.missing{background:#eee} .failed,.st-failed{background:#f2dede} .st-warning{background:#fcf8e3}
figure{display:inline-block;margin:.4em;vertical-align:top} figcaption{font-size:12px;color:#555;max-width:640px}
img{max-width:100%;height:auto;border:1px solid #ddd} .note{color:#555}
.wordplot{position:relative;width:100%;max-width:1000px} .wordplot img{display:block;width:100%}
.wordplot .w{position:absolute;top:0;height:100%;box-sizing:border-box;border-left:1px solid #888;
font-size:11px;overflow:hidden;cursor:pointer} .wordplot .w:hover,.wordplot .w.on{background:rgba(204,0,0,.25)}
.wordplot .playhead{position:absolute;top:0;height:100%;width:2px;background:#c00;left:0}
pre.err{white-space:pre-wrap;font-size:12px;background:#f8f8f8;padding:4px}
"""

WORDS_JS = """
document.querySelectorAll('.wordplot').forEach(function(box){
  var a=document.getElementById(box.dataset.audio), d=+box.dataset.duration;
  var ws=box.querySelectorAll('.w'), ph=box.querySelector('.playhead');
  a.addEventListener('timeupdate',function(){var t=a.currentTime; ph.style.left=(100*t/d)+'%';
    ws.forEach(function(w){w.classList.toggle('on',t>=+w.dataset.start&&t<+w.dataset.end);});});
  ws.forEach(function(w){w.addEventListener('click',function(){a.currentTime=+w.dataset.start;a.play();});});
});
"""


def esc(x: object) -> str:
    return html.escape(str(x), quote=True)


def format_value(v: object) -> str:
    """How a metric is printed in a table cell (4 significant digits for floats)."""
    if isinstance(v, bool) or v is None:
        return "-" if v is None else str(v).lower()
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def page(title: str, body: list[str], script: bool = False) -> str:
    js = f"<script>{WORDS_JS}</script>" if script else ""
    return (f"<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{esc(title)}</title>"
            f"<style>{CSS}</style></head><body>\n" + "\n".join(body) + f"\n{js}</body></html>\n")


def table(header: list[str], rows: list[list[str]], left: int = 1) -> str:
    """Cells are HTML already (escape with esc); the first `left` columns are left-aligned."""
    head = "".join(f"<th class=\"{'l' if i < left else ''}\">{h}</th>" for i, h in enumerate(header))
    body = "".join("<tr>" + "".join(c if c.startswith("<td") else f"<td class=\"{'l' if i < left else ''}\">{c}</td>"
                                    for i, c in enumerate(r)) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def metric_table(reports: list[StageReport], max_rows: int, link: Callable[[StageReport],
                                                                           str | None] | None = None) -> str:
    """One row per item (its label linked to `link(report)` when given): status, seconds, every metric
    (a cell carries its raw value in data-value)."""
    names: list[str] = list(dict.fromkeys(k for r in reports for k in r.metrics))
    rows = []
    for r in reports[:max_rows]:
        label = esc(r.label)
        href = link(r) if link is not None else None
        cells = [f"<a href=\"{esc(href)}\">{label}</a>" if href else label,
                 f"<td class=\"st-{esc(r.status)}\">{esc(r.status)}</td>", f"{r.duration_s:.1f}"]
        cells += [f"<td data-metric=\"{esc(k)}\" data-value=\"{esc(r.metrics.get(k))}\">"
                  f"{esc(format_value(r.metrics.get(k)))}</td>" for k in names]
        cells.append(esc(len(r.warnings)))
        rows.append(cells)
    out = table(["item", "status", "seconds", *map(esc, names), "warnings"], rows)
    if len(reports) > max_rows:
        out += f"<p class=\"note\">{len(reports) - max_rows} more items not shown (max_rows = {max_rows}).</p>"
    return out


def eval_tables(report: EvalReport) -> str:
    """One `gsdata eval` stage: its metrics as name / value rows (a cell carries its raw value in data-value),
    then each table it printed (the ablations), as printed."""
    rows = [[esc(k), f"<td data-metric=\"{esc(k)}\" data-value=\"{esc(v)}\">{esc(format_value(v))}</td>"]
            for k, v in report.metrics.items()]
    out = [table(["metric", "value"], rows)]
    for t in report.tables:
        out += [f"<h4>{esc(t.title)}</h4>",
                table([esc(c) for c in t.columns], [[esc(format_value(v)) for v in r] for r in t.rows])]
    return "".join(out)


def warnings_list(reports: list[StageReport], limit: int = 50) -> str:
    items = [(r, w) for r in reports for w in r.warnings]
    if not items:
        return ""
    lis = "".join(f"<li><b>{esc(r.step)} {esc(r.label)}</b>: {esc(w)}</li>" for r, w in items[:limit])
    more = f"<li>{len(items) - limit} more</li>" if len(items) > limit else ""
    return f"<details><summary>{len(items)} warnings</summary><ul>{lis}{more}</ul></details>"


@dataclass(frozen=True)
class Figure:
    thumb: str
    full: str
    caption: str
    video: bool = False


def figure(f: Figure) -> str:
    if f.video:
        media = f"<video controls preload=\"metadata\" width=\"480\" src=\"{esc(f.full)}\"></video>"
    else:
        media = (f"<a href=\"{esc(f.full)}\"><img src=\"{esc(f.thumb)}\" loading=\"lazy\" "
                 f"alt=\"{esc(f.caption)}\"></a>")
    return f"<figure>{media}<figcaption>{esc(f.caption)}</figcaption></figure>"


def word_player(image: str, audio: str, duration: float, words: list[Word], key: str) -> str:
    """The speech waveform with a box per aligned word over it, an <audio> element, and a playhead."""
    spans = "".join(
        f"<span class=\"w\" style=\"left:{100 * w.start_s / duration:.3f}%;"
        f"width:{100 * (w.end_s - w.start_s) / duration:.3f}%\" "
        f"data-start=\"{w.start_s:.3f}\" data-end=\"{w.end_s:.3f}\" title=\"{esc(w.label)} "
        f"{w.start_s:.2f}-{w.end_s:.2f} s\">{esc(w.label)}</span>" for w in words if duration > 0)
    return (f"<div class=\"wordplot\" data-audio=\"audio-{esc(key)}\" data-duration=\"{duration:.4f}\">"
            f"<img src=\"{esc(image)}\" alt=\"speech waveform with words\">{spans}<div class=\"playhead\"></div></div>"
            f"<audio id=\"audio-{esc(key)}\" controls preload=\"metadata\" src=\"{esc(audio)}\"></audio>")
