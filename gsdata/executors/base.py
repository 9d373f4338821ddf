"""Executors: run WorkChunks and hand back results as they complete.

Each executor also decides how many cores an item may use (WorkChunk.cores, RunContext.cores): the
inline executor runs one item at a time on every core; the local pool starts a chunk only when one of
its `jobs` workers is free and gives it the machine's cores shared by the items running at that moment
(so items of different steps running side by side never ask for more threads than there are cores); a
Slurm task has its own cpus_per_task.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal, Protocol

from gsdata.executors.work import ItemResult, WorkChunk, execute_chunk

ExecutorKind = Literal["local", "slurm", "submitit-local"]


@dataclass(frozen=True)
class ExecutorConfig:
    """How step items are dispatched (the ``[executor]`` section of a config file)."""

    max_chunk: int = 64
    """Most items one task runs in a row: bounds what a kill or a crashed task loses."""
    slurm_partition: str | None = None
    """Slurm partition to submit to; none uses the cluster's default partition."""
    timeout_min: int = 240
    """Wall-clock limit of one Slurm task, in minutes."""
    cpus_per_task: int = 2
    """CPU cores per Slurm task."""
    mem_gb: float = 8.0
    """Memory per Slurm task, in GB."""
    gpus_per_node: int = 0
    """GPUs per Slurm task (training steps want 1)."""
    array_parallelism: int = 64
    """Most tasks of one job array running at once."""
    poll_s: float = 1.0
    """Seconds between checks on submitted Slurm jobs."""


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


class Handle(Protocol):
    def done(self) -> bool: ...
    def result(self) -> list[ItemResult]: ...


class Executor:
    """Base: submit chunks, get one handle per chunk."""

    name = "base"

    def submit(self, step_name: str, chunks: list[WorkChunk]) -> list[Handle]:
        raise NotImplementedError

    def wait_any(self, handles: list[Handle], timeout: float) -> list[Handle]:
        futures = [h for h in handles if isinstance(h, Future)]
        if futures and len(futures) == len(handles):
            wait(futures, timeout=timeout, return_when=FIRST_COMPLETED)
        else:
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline and not any(h.done() for h in handles):
                time.sleep(min(0.2, timeout))
        return [h for h in handles if h.done()]

    def shutdown(self) -> None:
        pass


class _Deferred:
    """A chunk the inline executor runs when the scheduler first waits for it."""

    def __init__(self, chunk: WorkChunk):
        self.chunk = chunk
        self._result: list[ItemResult] | None = None

    def done(self) -> bool:
        return self._result is not None

    def run(self) -> None:
        self._result = execute_chunk(self.chunk)

    def cancel(self) -> bool:
        """Drop the chunk before it runs (after a failure without --keep-going)."""
        return self._result is None

    def result(self) -> list[ItemResult]:
        if self._result is None:
            self.run()
        return self._result  # type: ignore[return-value]


class InlineExecutor(Executor):
    """Runs chunks one at a time in this process (--jobs 1), so each is published at once."""

    name = "inline"

    def submit(self, step_name: str, chunks: list[WorkChunk]) -> list[Handle]:
        cores = available_cores()
        return [_Deferred(replace(c, cores=cores)) for c in chunks]

    def wait_any(self, handles: list[Handle], timeout: float) -> list[Handle]:
        done = [h for h in handles if h.done()]
        if done:
            return done
        first = handles[0]
        assert isinstance(first, _Deferred)
        first.run()
        return [first]


def _die_with_parent(parent: int) -> None:
    """Pool worker initialiser: the worker is killed when the run that started it dies (Linux), so a
    killed `gsdata run` leaves no worker computing for nobody; elsewhere it only checks the parent is alive."""
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:  # the run died before the worker got here
        os._exit(1)


class _PoolHandle:
    """A chunk queued for the local pool; it gets a future when a worker is free for it."""

    def __init__(self, chunk: WorkChunk):
        self.chunk = chunk
        self.future: Future | None = None
        self.cancelled = False
        self.alone = False
        """Runs with no other chunk beside it (a retry after a dead worker broke the pool)."""

    def done(self) -> bool:
        return self.future is not None and self.future.done()

    def broke(self) -> bool:
        """The chunk ended because a worker of the pool died (this chunk's or another's)."""
        from concurrent.futures.process import BrokenProcessPool

        return self.done() and not self.future.cancelled() and isinstance(self.future.exception(), BrokenProcessPool)

    def cancel(self) -> bool:
        """Drop the chunk if it has not started (after a failure without --keep-going)."""
        if self.future is None:
            self.cancelled = True
            return True
        return self.future.cancel()

    def result(self) -> list[ItemResult]:
        from concurrent.futures.process import BrokenProcessPool

        if self.future is None:
            raise RuntimeError(f"chunk of {self.chunk.step_name} was never started")
        try:
            return self.future.result()
        except BrokenProcessPool as exc:
            # As a dead Slurm task: its items fail, the run goes on (--keep-going) on a new pool.
            error = f"worker process died (killed, out of memory or crashed) while running this chunk: {exc}"
            return [ItemResult(i.label, False, "", 0.0, error) for i in self.chunk.items]


class PoolExecutor(Executor):
    """A local pool of `jobs` worker processes (spawned: no state leaks from the parent).

    Chunks wait here, not in the pool, until a worker is free, and are started when the scheduler waits:
    the chunks started together and those still running share the cores, so every item knows its share
    when it starts (a lone item gets them all). A worker that dies (SIGKILL, out of memory, a crash in
    native code) breaks the whole pool: the pool is rebuilt and the chunks that were running are rerun
    one at a time, so only the chunk that kills its worker when alone fails.
    """

    name = "local"

    def __init__(self, jobs: int, cores: int | None = None):
        import multiprocessing  # on use: a no-op run needs no pool (multiprocessing costs 60 ms)
        from concurrent.futures import ProcessPoolExecutor

        self.jobs = max(1, jobs)
        self.cores = cores or available_cores()
        self._new_pool = lambda: ProcessPoolExecutor(
            max_workers=self.jobs, mp_context=multiprocessing.get_context("spawn"),
            initializer=_die_with_parent, initargs=(os.getpid(),))
        self.pool = self._new_pool()
        self.queue: deque[_PoolHandle] = deque()
        self.running: list[_PoolHandle] = []

    def submit(self, step_name: str, chunks: list[WorkChunk]) -> list[Handle]:
        handles = [_PoolHandle(c) for c in chunks]
        self.queue.extend(handles)
        return handles

    def _start(self) -> None:
        """Start queued chunks on the free workers, each with its share of the cores; a chunk to
        rerun alone waits until nothing else runs, and nothing starts beside it."""
        self.running = [h for h in self.running if h.future is not None and not h.future.done()]
        if any(h.alone for h in self.running):
            return
        batch: list[_PoolHandle] = []
        while self.queue and len(self.running) + len(batch) < self.jobs:
            handle = self.queue[0]
            if handle.alone and (self.running or batch):
                break
            self.queue.popleft()
            if not handle.cancelled:
                batch.append(handle)
            if handle.alone:
                break
        if not batch:
            return
        share = max(1, self.cores // (len(self.running) + len(batch)))
        for handle in batch:
            handle.future = self._submit(replace(handle.chunk, cores=share))
            self.running.append(handle)

    def _submit(self, chunk: WorkChunk) -> Future:
        """Submit to the pool, replacing it first when a dead worker broke it."""
        from concurrent.futures.process import BrokenProcessPool

        try:
            return self.pool.submit(execute_chunk, chunk)
        except BrokenProcessPool:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = self._new_pool()
            return self.pool.submit(execute_chunk, chunk)

    def wait_any(self, handles: list[Handle], timeout: float) -> list[Handle]:
        self._start()
        futures = [h.future for h in handles if isinstance(h, _PoolHandle) and h.future is not None]
        if futures:
            wait(futures, timeout=timeout, return_when=FIRST_COMPLETED)
        finished = [h for h in handles if h.done()]
        done = [h for h in finished if h.alone or not h.broke()]
        for handle in reversed([h for h in finished if h not in done]):
            handle.future, handle.alone = None, True
            self.queue.appendleft(handle)
        if finished:
            self._start()
        return done

    def shutdown(self) -> None:
        self.queue.clear()
        self.pool.shutdown(wait=True, cancel_futures=True)


class _JobHandle:
    def __init__(self, job: Any, chunk: WorkChunk):
        self.job = job
        self.chunk = chunk

    def done(self) -> bool:
        return self.job.done()

    def result(self) -> list[ItemResult]:
        try:
            return self.job.result()
        except Exception as exc:  # the task died (killed, out of memory, node failure)
            error = f"{self.job.job_id}: task did not finish: {type(exc).__name__}: {exc}"
            return [ItemResult(i.label, False, "", 0.0, error) for i in self.chunk.items]


class SubmititExecutor(Executor):
    """Slurm through submitit, one job array per batch of a step; or submitit's local executor."""

    def __init__(self, cluster: Literal["slurm", "local"], logs: Path, config: ExecutorConfig, jobs: int):
        import submitit

        self.name = "slurm" if cluster == "slurm" else "submitit-local"
        self.logs = logs
        self.config = config
        self.jobs = jobs
        self._submitit = submitit
        self._cluster = cluster

    def submit(self, step_name: str, chunks: list[WorkChunk]) -> list[Handle]:
        ex = self._submitit.AutoExecutor(folder=self.logs / step_name / "%j", cluster=self._cluster)
        params: dict[str, Any] = {
            "name": f"gsdata-{step_name}",
            "timeout_min": self.config.timeout_min,
            "cpus_per_task": self.config.cpus_per_task,
            "mem_gb": self.config.mem_gb,
        }
        if self._cluster == "slurm":
            params["slurm_array_parallelism"] = min(self.config.array_parallelism, max(self.jobs, 1))
            if self.config.gpus_per_node:
                params["gpus_per_node"] = self.config.gpus_per_node
            if self.config.slurm_partition:
                params["slurm_partition"] = self.config.slurm_partition
        ex.update_parameters(**params)
        if self._cluster == "slurm":
            cores = max(1, self.config.cpus_per_task)
        else:  # submitit's local executor starts every task of the batch at once
            cores = max(1, available_cores() // max(1, min(self.jobs, len(chunks))))
        chunks = [replace(c, cores=cores) for c in chunks]
        jobs = ex.map_array(execute_chunk, chunks)
        return [_JobHandle(j, c) for j, c in zip(jobs, chunks)]

    def wait_any(self, handles: list[Handle], timeout: float) -> list[Handle]:
        return super().wait_any(handles, max(timeout, self.config.poll_s))


def make_executor(kind: ExecutorKind, jobs: int, config: ExecutorConfig, logs: Path) -> Executor:
    if kind == "local":
        return InlineExecutor() if jobs <= 1 else PoolExecutor(jobs)
    if kind == "slurm":
        return SubmititExecutor("slurm", logs, config, jobs)
    if kind == "submitit-local":
        return SubmititExecutor("local", logs, config, jobs)
    raise ValueError(f"unknown executor {kind!r}")
