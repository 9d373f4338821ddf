"""Durable cache state of a dataset root: sqlite in WAL mode.

One row per (step, item) says which key its published outputs were made with. A row is
written only after the outputs were renamed into place, and removed before they are
replaced, so a row never vouches for outputs it did not see (see `Scheduler`).
Only the process holding the root lock writes; any process may read.
"""

from __future__ import annotations

import json
import os
import re
import sqlite3
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from gsdata.errors import GsdataError
from gsdata.fingerprint import Stat

STATE_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS items (
    step TEXT NOT NULL,
    item TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('ok', 'failed')),
    key TEXT NOT NULL,
    code_version TEXT NOT NULL,
    params_hash TEXT NOT NULL,
    params TEXT NOT NULL,
    inputs TEXT NOT NULL,
    outputs TEXT NOT NULL,
    outputs_sig TEXT NOT NULL,
    inputs_sig TEXT NOT NULL,
    error TEXT,
    run_id TEXT NOT NULL,
    finished REAL NOT NULL,
    duration_s REAL NOT NULL,
    PRIMARY KEY (step, item)
);
CREATE TABLE IF NOT EXISTS files (
    path TEXT PRIMARY KEY,
    size INTEGER NOT NULL,
    mtime_ns INTEGER NOT NULL,
    ino INTEGER NOT NULL,
    sha256 TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS runs (
    run_id TEXT PRIMARY KEY,
    started REAL NOT NULL,
    finished REAL,
    command TEXT NOT NULL,
    status TEXT NOT NULL
);
"""

_TABLES = tuple(re.findall(r"CREATE TABLE IF NOT EXISTS (\w+)", _SCHEMA))
"""The tables a complete state has."""


def state_error(path: Path, exc: sqlite3.Error) -> GsdataError:
    """A sqlite failure as an error for people, naming the state file and what to do."""
    text = str(exc)
    if "malformed" in text or "not a database" in text:
        return GsdataError(f"{path}: the cache state is damaged ({text}); move it away and run again "
                           f"(published outputs are kept; every item then runs once more)")
    if "disk is full" in text or "disk I/O error" in text:
        return GsdataError(f"{path}: the disk is full or failing ({text}); free space and run again "
                           f"(outputs published so far are kept)")
    return GsdataError(f"{path}: cache state error: {text}")


class _Connection(sqlite3.Connection):
    """A sqlite connection whose failures are GsdataErrors naming the database file."""

    db_path = Path()

    def execute(self, *args):
        try:
            return super().execute(*args)
        except sqlite3.Error as exc:
            raise state_error(self.db_path, exc) from exc

    def executemany(self, *args):
        try:
            return super().executemany(*args)
        except sqlite3.Error as exc:
            raise state_error(self.db_path, exc) from exc

    def executescript(self, *args):
        try:
            return super().executescript(*args)
        except sqlite3.Error as exc:
            raise state_error(self.db_path, exc) from exc

    def __exit__(self, *exc: object):
        try:
            return super().__exit__(*exc)
        except sqlite3.Error as error:
            raise state_error(self.db_path, error) from error


def _connect(path: Path, target: str, **kwargs: object) -> _Connection:
    try:
        conn = sqlite3.connect(target, factory=_Connection, **kwargs)
    except sqlite3.Error as exc:
        raise state_error(path, exc) from exc
    conn.db_path = path
    return conn


@dataclass(frozen=True)
class RecordRow:
    """A record to write: 'ok' with the published outputs' fingerprints, or 'failed' with the error."""

    step: str
    item: str
    status: str
    key: str
    code_version: str
    params_hash: str
    params: dict
    inputs: dict[str, str]
    run_id: str
    duration_s: float
    outputs: dict[str, str | None] = field(default_factory=dict)
    outputs_sig: str = ""
    inputs_sig: str = ""
    error: str | None = None


class State:
    """The sqlite state of one root. Use as a context manager, or call close()."""

    def __init__(self, db: Path, readonly: bool = False):
        self.path = Path(db)
        self.readonly = readonly
        if readonly:
            if not self.path.exists():
                self.conn = sqlite3.connect(":memory:")
                self.conn.executescript(_SCHEMA)
                return
            self.conn = _connect(self.path, f"file:{self.path}?mode=ro", uri=True, timeout=30)
            present = {r[0] for r in self.conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            if not set(_TABLES) <= present:
                # made, then killed before its schema was complete (each CREATE commits alone): nothing
                # was recorded in it yet, so it reads as an empty state
                self.conn.close()
                self.conn = sqlite3.connect(":memory:")
                self.conn.executescript(_SCHEMA)
            return
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.conn = _connect(self.path, str(self.path), timeout=30)
            self.conn.execute("PRAGMA journal_mode=WAL")
            self.conn.execute("PRAGMA synchronous=FULL")
            version = self.conn.execute("PRAGMA user_version").fetchone()[0]
            tables = self.conn.execute("SELECT count(*) FROM sqlite_master WHERE type = 'table'").fetchone()[0]
            if tables and version != STATE_VERSION:
                self.conn.close()
                raise GsdataError(
                    f"{self.path}: cache state version {version}, this gsdata uses {STATE_VERSION}; "
                    f"move the file away (every item will then run once more)")
            self.conn.executescript(_SCHEMA)
            self.conn.execute(f"PRAGMA user_version = {STATE_VERSION}")

    def __enter__(self) -> State:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.conn.close()

    # -- items -------------------------------------------------------------------------------
    def records(self, step: str) -> dict[str, ItemRecord]:
        """All records of a step, keyed by item label (the cheap columns parsed lazily)."""
        rows = self.conn.execute(
            "SELECT item, status, key, code_version, params, inputs, outputs, outputs_sig, error, "
            "run_id, finished, duration_s, params_hash, inputs_sig FROM items WHERE step = ?",
            (step,),
        )
        return {row[0]: ItemRecord(row) for row in rows}

    def fresh_candidates(self, step: str, code_version: str,
                         params_hash: str) -> dict[str, tuple[str, str, str, str, str]]:
        """Items of a step whose last attempt succeeded with this code version and params:
        label -> (key, inputs, outputs, inputs_sig, outputs_sig), the encoded columns unparsed.
        The no-op fast path reads only these (40k items: 0.08 s against 0.27 s for full records)."""
        rows = self.conn.execute(
            "SELECT item, key, inputs, outputs, inputs_sig, outputs_sig FROM items "
            "WHERE step = ? AND status = 'ok' AND code_version = ? AND params_hash = ?",
            (step, code_version, params_hash),
        )
        return {row[0]: row[1:] for row in rows}

    def record(self, rows: list[RecordRow]) -> None:
        """Write item records in one transaction (after their outputs were published)."""
        now = time.time()
        with self.conn:
            self.conn.executemany(
                "INSERT OR REPLACE INTO items VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
                [(r.step, r.item, r.status, r.key, r.code_version, r.params_hash,
                  json.dumps(r.params, sort_keys=True), encode_map(r.inputs), encode_map(r.outputs),
                  r.outputs_sig, r.inputs_sig, r.error, r.run_id, now, r.duration_s) for r in rows],
            )

    def refresh_signatures(self, step: str, item: str, inputs_sig: str, outputs_sig: str) -> None:
        """Inputs or outputs were touched but not changed: remember their new stats."""
        with self.conn:
            self.conn.execute("UPDATE items SET inputs_sig = ?, outputs_sig = ? WHERE step = ? AND item = ?",
                              (inputs_sig, outputs_sig, step, item))

    def forget(self, step: str, items: Iterable[str]) -> None:
        """Drop records (before their outputs are replaced or removed). Committed on return."""
        with self.conn:
            self.conn.executemany("DELETE FROM items WHERE step = ? AND item = ?",
                                  [(step, i) for i in items])

    def steps(self) -> list[str]:
        return [r[0] for r in self.conn.execute("SELECT DISTINCT step FROM items ORDER BY step")]

    # -- fingerprint cache -------------------------------------------------------------------
    def known_files(self) -> dict[str, tuple[Stat, str]]:
        return {_path_of(path): ((size, mtime, ino), sha) for path, size, mtime, ino, sha in self.conn.execute(
            "SELECT path, size, mtime_ns, ino, sha256 FROM files")}

    def remember_files(self, files: dict[str, tuple[Stat, str]]) -> None:
        if not files or self.readonly:
            return
        with self.conn:
            self.conn.executemany(
                "INSERT OR REPLACE INTO files VALUES (?,?,?,?,?)",
                [(_db_path(p), *stat, sha) for p, (stat, sha) in files.items()],
            )

    # -- runs --------------------------------------------------------------------------------
    def start_run(self, run_id: str, command: list[str]) -> None:
        with self.conn:
            self.conn.execute("INSERT INTO runs VALUES (?,?,?,?,?)",
                              (run_id, time.time(), None, json.dumps(command), "running"))

    def finish_run(self, run_id: str, status: str) -> None:
        with self.conn:
            self.conn.execute("UPDATE runs SET finished = ?, status = ? WHERE run_id = ?",
                              (time.time(), status, run_id))


class ItemRecord:
    """What the state remembers of one step item's last attempt.

    JSON columns are parsed only when read: a no-op run over a large root touches 1e5 rows.
    """

    __slots__ = ("_row", "_cache")

    def __init__(self, row: tuple):
        self._row = row
        self._cache: dict[int, object] | None = None

    status = property(lambda self: self._row[1])
    key = property(lambda self: self._row[2])
    code_version = property(lambda self: self._row[3])
    outputs_sig = property(lambda self: self._row[7])
    error = property(lambda self: self._row[8])
    run_id = property(lambda self: self._row[9])
    finished = property(lambda self: self._row[10])
    duration_s = property(lambda self: self._row[11])

    params_hash = property(lambda self: self._row[12])
    inputs_sig = property(lambda self: self._row[13])

    def _parsed(self, index: int, parse) -> dict:
        if self._cache is None:
            self._cache = {}
        if index not in self._cache:
            self._cache[index] = parse(self._row[index])
        return self._cache[index]  # type: ignore[return-value]

    def _map(self, index: int) -> dict[str, str]:
        return self._parsed(index, decode_map)

    @property
    def params(self) -> dict:
        return self._parsed(4, json.loads)

    @property
    def inputs(self) -> dict[str, str]:
        """Root-relative input path -> fingerprint, sorted by path."""
        return self._map(5)

    @property
    def outputs(self) -> dict[str, str]:
        """Root-relative output path -> fingerprint, sorted by path."""
        return self._map(6)


def _db_path(path: str) -> str | bytes:
    """A path as sqlite can hold it: text, or its raw bytes (a BLOB) when the file name is not
    UTF-8 (os.fsdecode gives such names lone surrogates, which sqlite refuses)."""
    try:
        path.encode("utf-8")
    except UnicodeEncodeError:
        return os.fsencode(path)
    return path


def _path_of(value: str | bytes) -> str:
    return os.fsdecode(value) if isinstance(value, bytes) else value


def encode_map(mapping: dict[str, str | None]) -> str:
    """path<TAB>fingerprint lines, sorted: cheaper to read back than JSON for 1e5 records."""
    return "\n".join(f"{k}\t{'' if v is None else v}" for k, v in sorted(mapping.items()))


def decode_map(text: str) -> dict[str, str]:
    if not text:
        return {}
    return dict(line.split("\t", 1) for line in text.split("\n"))
