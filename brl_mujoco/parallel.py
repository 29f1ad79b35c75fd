"""The process pool: independent jobs (runs, grid points, benchmark seeds) in worker processes.

`run_in_processes` runs a function over jobs in a `concurrent.futures.ProcessPoolExecutor` with the
``spawn`` context: a fork would copy the driver's MuJoCo, GL, BLAS and torch threads and state
into every worker, and a forked BLAS or OpenMP runtime can deadlock. Results arrive as jobs
complete. A job that raises, or that a dying worker takes with it, is reported for that job
(`JobResult.error`) and the rest go on: a crash breaks only the pool it happened in, and the jobs
not yet started run in a fresh one.

Threads: each worker limits BLAS, OpenMP and torch to ``max(1, cores // workers)`` threads (or
`threads`), so that the workers together do not oversubscribe the cores. A job may set fewer for
itself (reproducibility across machines, say); that setting wins inside the job.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

__all__ = ["THREAD_VARIABLES", "JobResult", "run_in_processes", "threads_per_worker"]

R = TypeVar("R")

#: Environment variables read by the BLAS and OpenMP runtimes when they load.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@dataclass(frozen=True)
class JobResult(Generic[R]):
    """What one job gave: its return value, or the exception that ended it.

    Attributes:
        index: the job's position in the jobs given to `run_in_processes`.
        value: the function's return value (None when it failed).
        error: None, or the exception: the job's own, re-raised from the worker, or a
            `BrokenProcessPool` where its worker died.
    """

    index: int
    value: R | None = None
    error: BaseException | None = None

    @property
    def ok(self) -> bool:
        """Whether the job returned."""
        return self.error is None

    def get(self) -> R:
        """The job's return value.

        Raises:
            BaseException: the job's `error`, where it failed.
        """
        if self.error is not None:
            raise self.error
        return self.value  # type: ignore[return-value]


def threads_per_worker(workers: int) -> int:
    """The thread limit of each of `workers` processes that share this machine's cores."""
    return max(1, (os.cpu_count() or 1) // workers)


def _limit_threads(n: int) -> None:
    """Worker initializer: at most `n` BLAS, OpenMP and torch threads in this process."""
    for name in THREAD_VARIABLES:  # read by the runtimes when they load: before the job's imports
        os.environ[name] = str(n)
    # Spawn imports the driver's main module first; runtimes it loaded have read their settings.
    from threadpoolctl import threadpool_limits

    threadpool_limits(n)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(n)


def run_in_processes(
    fn: Callable[..., R],
    jobs: Iterable[Any],
    workers: int,
    on_done: Callable[[JobResult[R]], None] | None = None,
    *,
    unpack: bool = False,
    threads: int | None = None,
) -> list[JobResult[R]]:
    """Run ``fn(job)`` for every job in `workers` spawned processes; results as they complete.

    At most `workers` jobs are in flight: `jobs` is read one job at a time as a worker frees, so
    an iterator may decide at that moment whether to hand out a further job. An exception from
    `on_done` (or Ctrl-C) cancels the jobs not started and propagates; the running ones are not
    waited for.

    Args:
        fn: a module-level function (it is pickled by name), called in a worker.
        jobs: the jobs, each pickled to a worker (plain values travel best).
        workers: the most processes at once (>= 1).
        on_done: called in this process with each `JobResult`, in completion order.
        unpack: each job is a tuple of positional arguments: ``fn(*job)``.
        threads: the thread limit of each worker (default `threads_per_worker`).

    Returns:
        Every job's `JobResult`, in the jobs' order.

    Raises:
        ValueError: `workers` or `threads` is not an integer >= 1.
    """
    for name, value in (("workers", workers), ("threads", threads)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise ValueError(f"run_in_processes: {name} must be an integer >= 1, got {value!r}")
    context = multiprocessing.get_context("spawn")
    limit = threads or threads_per_worker(workers)
    pending = iter(enumerate(jobs))
    results: dict[int, JobResult[R]] = {}
    running: dict[Future[R], int] = {}
    pools: list[ProcessPoolExecutor] = []

    def new_pool() -> ProcessPoolExecutor:
        pools.append(ProcessPoolExecutor(workers, mp_context=context, initializer=_limit_threads, initargs=(limit,)))
        return pools[-1]

    def submit(job: Any) -> Future[R]:
        args = tuple(job) if unpack else (job,)
        try:
            return (pools[-1] if pools else new_pool()).submit(fn, *args)
        except BrokenProcessPool:  # a worker died (its jobs are reported failed): the rest in a fresh pool
            return new_pool().submit(fn, *args)

    try:
        while True:
            while len(running) < workers and (nxt := next(pending, None)) is not None:
                running[submit(nxt[1])] = nxt[0]
            if not running:
                break
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in sorted(done, key=running.__getitem__):
                i = running.pop(fut)
                try:
                    result = JobResult(i, value=fut.result())
                except Exception as e:  # noqa: BLE001  (the job's failure, or its worker's death: data, not the end)
                    result = JobResult(i, error=e)
                results[i] = result
                if on_done is not None:
                    on_done(result)
    except BaseException:
        for pool in pools:
            pool.shutdown(wait=False, cancel_futures=True)
        raise
    for pool in pools:
        pool.shutdown()
    return [results[i] for i in sorted(results)]
