"""One runner per dataset root: an exclusive flock that dies with its holder."""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import stat
import sys
import time
from pathlib import Path

from gsdata.errors import GsdataError, RootLockedError


class RootLock:
    """Exclusive, non-blocking lock on a root's lock file.

    The kernel drops a flock when its process dies (even by SIGKILL), so a stale lock file
    never blocks a later run; the holder's pid and command are written into it for the
    message a refused runner gets.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self._fd: int | None = None

    def acquire(self) -> RootLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = self._open()
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise RootLockedError(
                f"{self.path.parent.parent} is in use by another gsdata runner ({holder}); "
                f"wait for it to finish or stop it, then run again"
            ) from None
        info = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.strftime("%Y-%m-%d %H:%M:%S"),
                "command": " ".join(["gsdata", *sys.argv[1:]])}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(info).encode(), 0)
        self._fd = fd
        return self

    def _open(self) -> int:
        """The lock file, opened without following a symlink; refused (GsdataError) when it is
        not a regular file with one link holding nothing or a holder record, so the runner
        never truncates a file that is not its own."""
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise GsdataError(f"{self.path}: the lock file is a symlink; remove it (gsdata makes its own)"
                                  ) from None
            raise GsdataError(f"{self.path}: cannot open the lock file: {exc.strerror}") from None
        st = os.fstat(fd)
        problem = None
        if not stat.S_ISREG(st.st_mode):
            problem = "is not a regular file"
        elif st.st_nlink != 1:
            problem = f"is a hard link ({st.st_nlink} names)"
        elif st.st_size and not _is_holder_record(os.pread(fd, 4096, 0)):
            problem = "holds something that is not a gsdata lock record"
        if problem:
            os.close(fd)
            raise GsdataError(f"{self.path}: the lock file {problem}; move it away (gsdata makes its own)")
        return fd

    def release(self) -> None:
        if self._fd is not None:
            os.ftruncate(self._fd, 0)
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> RootLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def _is_holder_record(data: bytes) -> bool:
    try:
        info = json.loads(data)
    except ValueError:
        return False
    return isinstance(info, dict) and {"pid", "host", "since", "command"} >= set(info) and "pid" in info


def _read_holder(fd: int) -> str:
    try:
        info = json.loads(os.pread(fd, 4096, 0) or b"{}")
    except (OSError, ValueError):
        return "holder unknown"
    if not info:
        return "holder unknown"
    return f"pid {info.get('pid')} on {info.get('host')} since {info.get('since')}: {info.get('command')}"
