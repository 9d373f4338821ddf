"""Content fingerprints of step inputs and outputs, with a size + mtime fast path.

A file's fingerprint is the SHA-256 of its bytes. Hashing is skipped when the file's size,
mtime (ns) and inode equal those recorded with a known hash; a directory's fingerprint hashes
the sorted (relative path, file hash) pairs of every file below it.
"""

from __future__ import annotations

import hashlib
import os
import stat as statmod
from collections.abc import Callable

_CHUNK = 1 << 20


Stat = tuple[int, int, int]
"""(size, mtime_ns, inode): what the fast path compares; changes when a file is rewritten."""


def stat_of(st: os.stat_result) -> Stat:
    return (st.st_size, st.st_mtime_ns, st.st_ino)


def sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


class Fingerprinter:
    """Hashes files, remembering (stat -> hash) so unchanged files are never read twice.

    `known` maps an absolute path to (Stat, sha256); new hashes are collected in `fresh` so the
    caller can persist them in one transaction.
    """

    def __init__(self, known: dict[str, tuple[Stat, str]] | Callable[[], dict[str, tuple[Stat, str]]] | None = None):
        # A callable is loaded on the first hash needed: no-op runs never need one.
        self._known = known if known is not None else {}
        self.fresh: dict[str, tuple[Stat, str]] = {}

    @property
    def known(self) -> dict[str, tuple[Stat, str]]:
        if callable(self._known):
            self._known = self._known()
        return self._known

    def file(self, path: str, st: os.stat_result | None = None) -> str:
        st = st or os.stat(path)
        stat = stat_of(st)
        hit = self.known.get(path)
        if hit is not None and hit[0] == stat:
            return hit[1]
        digest = sha256_file(path)
        self.known[path] = self.fresh[path] = (stat, digest)
        return digest

    def path(self, path: str) -> str | None:
        """Fingerprint of a file or a directory tree; None when the path does not exist."""
        try:
            st = os.stat(path)
        except FileNotFoundError:
            return None
        if not statmod.S_ISDIR(st.st_mode):
            return self.file(path, st)
        h = hashlib.sha256(b"dir\0")
        for rel, full, fst in walk_files(path):
            h.update(os.fsencode(rel) + b"\0" + self.file(full, fst).encode() + b"\n")
        return "d" + h.hexdigest()[1:]



def stat_text(path: str) -> str:
    """Size, mtime and inode of every file a path covers, as text ('-' when missing)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return "-"
    if not statmod.S_ISDIR(st.st_mode):
        return f"{st.st_size}:{st.st_mtime_ns}:{st.st_ino}"
    return "|".join(f"{rel}:{s.st_size}:{s.st_mtime_ns}:{s.st_ino}" for rel, _, s in walk_files(path))


def walk_files(root: str) -> list[tuple[str, str, os.stat_result]]:
    """(relative path, absolute path, stat) of every regular file below `root`, sorted."""
    out: list[tuple[str, str, os.stat_result]] = []
    stack = [("", root)]
    while stack:
        rel, full = stack.pop()
        with os.scandir(full) as it:
            for entry in it:
                erel = f"{rel}/{entry.name}" if rel else entry.name
                if entry.is_dir(follow_symlinks=False):
                    stack.append((erel, entry.path))
                elif entry.is_file():
                    out.append((erel, entry.path, entry.stat()))
    out.sort(key=lambda t: t[0])
    return out
