"""`gsdata report`: the pages open in headless Chromium with every picture, audio and link intact,
and their tables hold the stage reports' metrics; on a root where only ingest ran and on the demo's."""

from __future__ import annotations

import json
import time
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest
from browser import chrome, screenshot
from conftest import DEMO_SUBJECT, run_cli

from gsdata.dataset import init_root
from gsdata.layout import Layout
from gsdata.report.build import build_report
from gsdata.report.config import ReportConfig

WAIT_S = 20


def _local(url: str) -> Path:
    return Path(unquote(urlparse(url).path))


def check_page(driver, url: str) -> dict:
    """Open `url`; every <img> decoded (lazy ones scrolled into view), every <audio>/<video> has its
    metadata, every href and src names an existing file. Returns the page's metric cells."""
    driver.get(url)
    deadline = time.monotonic() + WAIT_S
    for img in driver.find_elements("tag name", "img"):
        driver.execute_script("arguments[0].scrollIntoView()", img)
        while not driver.execute_script("return arguments[0].complete", img) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert driver.execute_script("return arguments[0].naturalWidth", img) > 0, img.get_attribute("src")
    for media in driver.find_elements("css selector", "audio, video"):
        while driver.execute_script("return arguments[0].readyState", media) < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert driver.execute_script("return arguments[0].readyState", media) >= 1, media.get_attribute("src")
        assert driver.execute_script("return arguments[0].duration", media) > 0
    links = driver.execute_script(
        "return [...document.querySelectorAll('[href],[src]')].map(e => e.href || e.src)")
    for link in links:
        assert link.startswith("file://"), f"{url}: {link} is not a local file"
        assert _local(link.split("#")[0]).is_file(), f"{url}: broken link {link}"
    cells = driver.execute_script(
        "return [...document.querySelectorAll('td[data-metric]')].map(c => [c.closest('table').previousElementSibling"
        ".textContent, c.parentElement.cells[0].textContent, c.dataset.metric, c.dataset.value])")
    return {(step, item, name): value for step, item, name, value in cells}


def reported(root: Path, step: str, item: str, name: str) -> str:
    """A metric as its stage report holds it (the cell's data-value)."""
    doc = json.loads(Layout(root).report(step, *item.split("/")).read_text())
    return str(doc["metrics"][name])


def _report(root: Path) -> Path:
    rc, out, err = run_cli("report", str(root))
    assert rc == 0, err
    index = Path(out.strip().splitlines()[-1])
    assert index == root / "reports" / "index.html" and index.is_file()
    return index


def _pages(index: Path) -> list[Path]:
    return [index, *sorted((index.parent / "index_files").glob("*.html"))]


@pytest.mark.slow
def test_report_of_a_root_where_only_ingest_ran(ci_root: Path, tmp_path: Path):
    index = _report(ci_root)
    driver = chrome()
    try:
        cells: dict = {}
        for page in _pages(index):
            cells.update(check_page(driver, page.as_uri()))
        driver.get(index.as_uri())
        screenshot(driver, tmp_path / "report_ingest_only.png")
        status = driver.execute_script("return document.body.textContent")
    finally:
        driver.quit()
    assert cells[("ingest-sequence", "S1/SA1", "frames")] == reported(ci_root, "ingest-sequence", "S1/SA1", "frames")
    assert "DAG status" in status and "calibrate" in status  # the steps not run yet are listed as missing


@pytest.mark.slow
def test_report_of_the_demo_root(demo_run: Path, tmp_path: Path):
    root, S = demo_run / "data", DEMO_SUBJECT
    index = _report(root)
    driver = chrome()
    try:
        cells: dict = {}
        for page in _pages(index):
            cells.update(check_page(driver, page.as_uri()))
        driver.get((index.parent / "index_files" / f"{S}__SA1.html").as_uri())
        n_audio = len(driver.find_elements("tag name", "audio"))
        screenshot(driver, tmp_path / "report_demo_sequence.png")
        driver.get(index.as_uri())
        screenshot(driver, tmp_path / "report_demo_index.png")
    finally:
        driver.quit()
    assert n_audio == 1
    for step, name in (("calibrate", "reproj_rms_px"), ("track", "frames"), ("align", "words")):
        item = S if step == "calibrate" else f"{S}/SA1"
        assert cells[(step, item, name)] == reported(root, step, item, name), (step, name)
    made = {p.name for p in (index.parent / "index_files" / "full").iterdir()}
    assert {f"{S}__SA1__{name}.png" for name in ("sync", "words", "mattes", "landmarks", "qa")} <= made, made
    for stage, name in (("track", "vertex_err_mm_mean"), ("calibration", "reproj_rms_px")):  # gsdata eval's numbers
        doc = json.loads(Layout(root).eval_report(stage).read_text())
        assert cells[(f"eval {stage}", name, name)] == str(doc["metrics"][name]), (stage, name)


def test_a_broken_stage_report_is_named_and_the_rest_is_written(tmp_path: Path):
    layout: Layout = init_root(tmp_path / "root")
    good = layout.report("ingest-sequence", "S1", "SA1")
    good.parent.mkdir(parents=True)
    good.write_text(json.dumps({
        "schema": "gsdata/stage-report@1", "step": "ingest-sequence",
        "item": {"subject": "S1", "sequence": "SA1", "camera": None}, "code_version": "1", "status": "ok",
        "started": "2026-12-17T00:00:00+00:00", "duration_s": 1.0, "metrics": {"frames": 12345},
        "warnings": [], "pictures": ["reports/ingest-sequence/gone.png"]}))
    bad = layout.report("ingest-sequence", "S1", "SA2")
    bad.write_text('{"schema": "gsdata/stage-report@1", "step": 3}')
    summary = build_report(layout, ReportConfig(), layout.reports_dir / "index.html", None)
    text = summary.index.read_text()
    assert "12345" in text and str(bad) in text and "Unreadable reports" in text
    assert any("gone.png does not exist" in p for p in summary.problems)
    assert (summary.index.parent / "index_files" / "S1.html").is_file()


def test_gsdata_eval_reports_are_shown_with_their_tables_and_a_broken_one_is_named(tmp_path: Path):
    layout: Layout = init_root(tmp_path / "root")
    layout.eval_reports_dir.mkdir(parents=True)
    layout.eval_report("avatar").write_text(json.dumps({
        "schema": "gsdata/eval-report@1", "stage": "avatar", "metrics": {"psnr_val": 31.25, "n_gaussians": 24000},
        "details": {}, "tables": [{"title": "Table 2 ablation", "columns": ["row", "psnr_val"],
                                   "rows": [["full", 31.25], ["w/o colour MLP", 30.5]], "text": "..."}]}))
    layout.eval_report("track").write_text('{"schema": "gsdata/eval-report@1", "stage": "track"}')
    text = build_report(layout, ReportConfig(), layout.reports_dir / "index.html", None).index.read_text()
    assert "eval avatar" in text and 'data-metric="psnr_val" data-value="31.25"' in text
    assert "Table 2 ablation" in text and "w/o colour MLP" in text and "30.5" in text
    assert str(layout.eval_report("track")) in text and "Unreadable reports" in text  # named, the rest shown
    assert "No stage has written a report yet" in text  # an eval report is not a stage report


def test_the_matte_sheet_keeps_the_foreground_and_tints_the_background(tmp_path: Path):
    import numpy as np
    from PIL import Image

    from gsdata.report.sheets import matte_sheet

    layout = init_root(tmp_path / "root")
    image, matte = layout.image("S1", "SA1", "cam0", 0, downscale=4), layout.matte("S1", "SA1", "cam0", 0)
    for path in (image, matte):
        path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.full((40, 60, 3), 200, np.uint8)).save(image)
    alpha = np.zeros((80, 120), np.uint8)  # mattes at full resolution, frames at /4: resized to the frame
    alpha[:, 60:] = 255
    Image.fromarray(alpha).save(matte)
    sheet = np.asarray(matte_sheet(layout, "S1", "SA1", ["cam0"], [0], tile=60), np.float32)
    assert np.allclose(sheet[20, 50], 200, atol=2)  # foreground as filmed
    assert sheet[20, 5, 0] < 80 and sheet[20, 5, 1] > sheet[20, 5, 0]  # background dimmed, green


def test_report_of_an_empty_root_through_root_flag_and_output(tmp_path: Path):
    layout = init_root(tmp_path / "root")
    rc, out, err = run_cli("report", "--root", str(layout.root), "-o", str(tmp_path / "elsewhere" / "r.html"))
    assert rc == 0, err
    text = (tmp_path / "elsewhere" / "r.html").read_text()
    assert "DAG status" in text and "No stage has written a report yet" in text
    rc, out, err = run_cli("report", str(tmp_path / "not-a-root"))
    assert rc != 0 and "not a gsdata dataset root" in err


def test_the_qa_plot_draws_every_per_frame_measure_with_gaps(tmp_path: Path):
    from PIL import Image

    from gsdata.report.plots import qa_plot

    qa_plot(tmp_path / "qa.png", {"lmk_reproj_px": [1.0, None, 3.0, 2.0], "silhouette_iou": [0.9, 0.95, None, 0.2],
                                  "photometric": []}, flagged=[3])
    with Image.open(tmp_path / "qa.png") as im:
        assert im.width > 400 and im.height > 150
