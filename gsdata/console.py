"""The one facility through which gsdata talks to people: logging, progress and summaries.

Machine-readable output goes to stdout (JSON) or to report files; everything for people goes
to stderr, so `gsdata eval --json > metrics.json` stays clean.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

_state = {"verbosity": 0}


def setup(verbosity: int) -> None:
    """-q gives -1 (warnings and summaries only), -v 1 (debug), default 0 (info)."""
    _state["verbosity"] = verbosity
    level = logging.WARNING if verbosity < 0 else logging.DEBUG if verbosity > 0 else logging.INFO
    root = logging.getLogger("gsdata")
    root.handlers[:] = [_Handler(verbosity)]
    root.setLevel(level)
    root.propagate = False


def rich_output() -> bool:
    """Whether people read stderr on a terminal. Rich renders there; pipes, CI logs and Slurm
    files get the same lines plain (and gsdata spares rich's 0.1 s import on every command)."""
    return "console" in _state or sys.stderr.isatty()


class _Handler(logging.Handler):
    """Log records through rich on a terminal, as plain 'LEVEL message' lines elsewhere."""

    def __init__(self, verbosity: int):
        super().__init__()
        self.verbosity = verbosity
        self._rich: logging.Handler | None = None
        fmt = "%(asctime)s %(levelname)-8s %(message)s (%(name)s)" if verbosity > 0 else "%(levelname)-8s %(message)s"
        self.setFormatter(logging.Formatter(fmt))

    def emit(self, record: logging.LogRecord) -> None:
        if not rich_output():
            try:
                sys.stderr.write(self.format(record) + "\n")
                sys.stderr.flush()
            except Exception:
                self.handleError(record)
            return
        if self._rich is None:
            from rich.logging import RichHandler

            self._rich = RichHandler(console=stderr(), show_time=self.verbosity > 0, show_path=self.verbosity > 0,
                                     markup=False, rich_tracebacks=self.verbosity > 0)
        self._rich.handle(record)


def stderr():
    from rich.console import Console

    if "console" not in _state:
        _state["console"] = Console(stderr=True, highlight=False, soft_wrap=True)
    return _state["console"]


def quiet() -> bool:
    return _state["verbosity"] < 0


def _line(text: str, style: str | None = None) -> None:
    if rich_output():
        stderr().print(text, markup=False, style=style)
    else:
        sys.stderr.write(text + "\n")
        sys.stderr.flush()


def say(text: str) -> None:
    """A line for people (suppressed by -q)."""
    if not quiet():
        _line(text)


def summary(text: str) -> None:
    """The one-line summary that ends a long piece of work (always shown)."""
    _line(text)


class Progress:
    """Per-task progress bars on a terminal; quiet lines elsewhere (CI logs)."""

    def __init__(self) -> None:
        self._bar = None
        self._tasks: dict[str, int] = {}
        self._counts: dict[str, list[float]] = {}
        """Without a bar: step -> [done, total, start time], for the lines with an ETA."""
        if not quiet() and rich_output() and stderr().is_terminal:
            from rich.progress import BarColumn, MofNCompleteColumn, TimeElapsedColumn
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress("[bold]{task.description}", BarColumn(), MofNCompleteColumn(),
                                     TimeElapsedColumn(), console=stderr(), transient=False)

    def add(self, name: str, total: int) -> None:
        if self._bar is not None:
            self._tasks[name] = self._bar.add_task(name, total=total)
        elif not quiet() and total:
            self._counts[name] = [0, total, time.monotonic()]
            _line(f"{name}: {total} item(s) to run")

    def advance(self, name: str, n: int = 1) -> None:
        if self._bar is not None and name in self._tasks:
            self._bar.advance(self._tasks[name], n)
        elif name in self._counts:
            # A log or a pipe (make demo) sees one line per finished batch: done / total and an ETA.
            count = self._counts[name]
            count[0] += n
            done, total, start = int(count[0]), int(count[1]), count[2]
            elapsed = time.monotonic() - start
            eta = elapsed / done * (total - done)
            _line(f"{name}: {done}/{total} done in {elapsed:.0f} s" + (f", ETA {eta:.0f} s" if done < total else ""))

    @contextmanager
    def shown(self) -> Iterator[Progress]:
        if self._bar is None:
            yield self
            return
        with self._bar:
            yield self


def fatal(message: str) -> None:
    _line(f"error: {message}", style="bold red")
    sys.stderr.flush()
