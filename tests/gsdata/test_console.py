"""The console: plain lines off a terminal (no rich import), rich on one."""

from __future__ import annotations

import logging
import subprocess
import sys

import pytest

from gsdata import console


@pytest.fixture(autouse=True)
def _fresh_console():
    saved = dict(console._state)
    console._state.pop("console", None)
    yield
    console._state.clear()
    console._state.update(saved)


def test_off_a_terminal_lines_and_log_records_are_plain(capsys):
    console.setup(0)
    log = logging.getLogger("gsdata.test")
    log.info("ingested %d frames", 3)
    log.warning("camera %s dropped a frame", "cam02")
    console.say("a line")
    console.summary("gsdata run: 1 ran")
    console.fatal("bad file")
    err = capsys.readouterr().err.splitlines()
    assert err == ["INFO     ingested 3 frames", "WARNING  camera cam02 dropped a frame", "a line",
                   "gsdata run: 1 ran", "error: bad file"]


def test_quiet_keeps_warnings_and_summaries_only(capsys):
    console.setup(-1)
    logging.getLogger("gsdata.test").info("hidden")
    logging.getLogger("gsdata.test").warning("shown")
    console.say("hidden too")
    console.summary("summary")
    assert capsys.readouterr().err.splitlines() == ["WARNING  shown", "summary"]


def test_a_logged_exception_keeps_its_traceback(capsys):
    console.setup(0)
    try:
        raise ValueError("boom")
    except ValueError:
        logging.getLogger("gsdata.test").exception("step failed")
    err = capsys.readouterr().err
    assert "ERROR    step failed" in err and "ValueError: boom" in err and "Traceback" in err


def test_a_no_op_run_off_a_terminal_does_not_import_rich(tmp_path):
    from gsdata.dataset import init_root

    init_root(tmp_path / "root")
    code = ("import sys; from gsdata.cli import main; rc = main(['run', 'calibrate', '--root', sys.argv[1], '-q']); "
            "print('rich' in sys.modules, rc)")
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path / "root")], capture_output=True, text=True)
    assert proc.stdout.split()[-2:] == ["False", "0"], proc.stdout + proc.stderr
