"""A damaged cache state and a full disk give clear errors naming the state file."""

from __future__ import annotations

import pytest

from gsdata.cli import main
from gsdata.errors import GsdataError
from gsdata.state import State


def test_a_malformed_state_is_a_clear_error_naming_it(toy_root, capsys) -> None:
    assert main(["run", "toy-sum", "--root", str(toy_root.root), "-j", "1", "-q"]) == 0
    db = toy_root.state_db
    data = bytearray(db.read_bytes())
    data[100:] = b"\xa5" * (len(data) - 100)  # keep the SQLite header, break every page
    db.write_bytes(bytes(data))
    for wal in db.parent.glob(db.name + "-*"):
        wal.unlink()
    capsys.readouterr()
    for command in (["status", "toy-sum"], ["run", "toy-sum", "-j", "1"]):
        assert main([*command, "--root", str(toy_root.root)]) != 0
        err = capsys.readouterr().err
        assert str(db) in err and "damaged" in err and "Traceback" not in err


def test_a_full_disk_while_recording_is_a_clear_error(tmp_path) -> None:
    path = tmp_path / "state.sqlite"
    with State(path) as state:
        pages = state.conn.execute("PRAGMA page_count").fetchone()[0]
        state.conn.execute(f"PRAGMA max_page_count = {pages}")
        files = {f"/data/file{i:06d}": ((i, i, i), "0" * 64) for i in range(5000)}
        with pytest.raises(GsdataError, match=rf"{path}.*disk is full"):
            state.remember_files(files)


def test_a_state_killed_before_its_schema_was_written_reads_as_empty(tmp_path) -> None:
    import sqlite3

    path = tmp_path / "state.sqlite"
    sqlite3.connect(path).execute("CREATE TABLE IF NOT EXISTS files (path TEXT)").connection.commit()
    with State(path, readonly=True) as state:  # 'items' and 'runs' were never made: nothing is recorded
        assert state.known_files() == {}
