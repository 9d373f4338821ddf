"""Executors: run WorkChunks and hand back results as they complete."""

from __future__ import annotations

import time
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass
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
        return [_Deferred(c) for c in chunks]

    def wait_any(self, handles: list[Handle], timeout: float) -> list[Handle]:
        done = [h for h in handles if h.done()]
        if done:
            return done
        first = handles[0]
        assert isinstance(first, _Deferred)
        first.run()
        return [first]


class PoolExecutor(Executor):
    """A local pool of `jobs` worker processes (spawned: no state leaks from the parent)."""

    name = "local"

    def __init__(self, jobs: int):
        import multiprocessing  # on use: a no-op run needs no pool (multiprocessing costs 60 ms)
        from concurrent.futures import ProcessPoolExecutor

        self.pool = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"))

    def submit(self, step_name: str, chunks: list[WorkChunk]) -> list[Handle]:
        return [self.pool.submit(execute_chunk, c) for c in chunks]

    def shutdown(self) -> None:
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
