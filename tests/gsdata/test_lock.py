"""The root lock file: refused when it is not the plain file gsdata keeps there."""

from __future__ import annotations

import json
import os

import pytest

from gsdata.errors import GsdataError
from gsdata.lock import RootLock


def test_a_symlinked_lock_never_touches_its_target(tmp_path) -> None:
    precious = tmp_path / "thesis.tex"
    precious.write_text("years of work")
    lock = tmp_path / "root" / ".gsdata" / "lock"
    lock.parent.mkdir(parents=True)
    lock.symlink_to(precious)
    with pytest.raises(GsdataError, match=r"lock.*symlink"):
        RootLock(lock).acquire()
    assert precious.read_text() == "years of work"


def test_a_non_regular_or_foreign_lock_file_is_refused(tmp_path) -> None:
    lock = tmp_path / "lock"
    os.mkfifo(lock)
    with pytest.raises(GsdataError, match=r"lock.*not a regular file"):
        RootLock(lock).acquire()
    lock.unlink()
    lock.write_text("a user's notes")
    with pytest.raises(GsdataError, match=r"lock.*not a gsdata lock"):
        RootLock(lock).acquire()
    assert lock.read_text() == "a user's notes"
    other = tmp_path / "other"
    other.write_text("")
    lock.unlink()
    os.link(other, lock)
    other.write_text("shared")
    with pytest.raises(GsdataError, match=r"lock.*hard link"):
        RootLock(lock).acquire()
    assert other.read_text() == "shared"


def test_the_lock_is_taken_released_and_retaken(tmp_path) -> None:
    lock = tmp_path / "lock"
    with RootLock(lock):
        assert json.loads(lock.read_text())["pid"] == os.getpid()
    with RootLock(lock):
        pass
