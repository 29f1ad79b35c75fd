"""brl_mujoco.parallel: the process pool gives a serial map's results, reports failures per job, spawns."""

from __future__ import annotations

import os
from concurrent.futures.process import BrokenProcessPool

import pytest

from brl_mujoco.parallel import THREAD_VARIABLES, JobResult, run_in_processes, threads_per_worker

# A module global the test changes in the parent: a forked worker would see the change, a spawned
# one imports this module afresh and sees the value written here.
MARK = "as imported"


def square(x: int) -> int:
    return x * x


def power(x: int, p: int) -> int:
    return x**p


def fail_on_three(x: int) -> int:
    if x == 3:
        raise ValueError(f"job {x} fails")
    return x


def die_on_one(x: int) -> int:
    if x == 1:
        os._exit(3)  # the worker process dies, as a segfault would take it
    return x


def read_mark(_: int) -> str:
    return MARK


def thread_settings(_: int) -> dict[str, str]:
    return {name: os.environ[name] for name in THREAD_VARIABLES}


def test_results_equal_a_serial_map_in_job_order():
    jobs = list(range(12))
    done: list[int] = []
    results = run_in_processes(square, jobs, 3, lambda r: done.append(r.index))
    assert [r.index for r in results] == jobs
    assert [r.get() for r in results] == [square(x) for x in jobs]
    assert all(r.ok and r.error is None for r in results)
    assert sorted(done) == jobs  # each delivered once, as it completed


def test_unpack_passes_each_job_as_positional_arguments():
    jobs = [(2, 3), (3, 2), (5, 0)]
    assert [r.get() for r in run_in_processes(power, jobs, 2, unpack=True)] == [8, 9, 1]


def test_a_job_that_raises_is_reported_for_that_job_and_the_others_finish():
    seen: dict[int, JobResult[int]] = {}
    results = run_in_processes(fail_on_three, range(6), 2, lambda r: seen.setdefault(r.index, r))
    assert [r.ok for r in results] == [True, True, True, False, True, True]
    assert [r.value for r in results if r.ok] == [0, 1, 2, 4, 5]
    failed = results[3]
    assert isinstance(failed.error, ValueError) and str(failed.error) == "job 3 fails" and failed.value is None
    assert seen[3].error is not None  # on_done saw the failure too
    with pytest.raises(ValueError, match="job 3 fails"):
        failed.get()


def test_a_dead_worker_fails_its_job_and_the_later_jobs_run_in_a_fresh_pool():
    results = run_in_processes(die_on_one, range(4), 1)  # one worker: job 1 is the only one in flight
    assert isinstance(results[1].error, BrokenProcessPool)
    assert [r.value for r in results] == [0, None, 2, 3]


def test_an_exception_from_on_done_stops_the_run():
    def stop(r: JobResult[int]) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_in_processes(square, range(50), 1, stop)


def test_workers_are_spawned_not_forked():
    global MARK
    MARK = "changed in the parent"
    try:
        assert [r.get() for r in run_in_processes(read_mark, range(2), 2)] == ["as imported"] * 2
    finally:
        MARK = "as imported"


def test_each_worker_limits_its_threads_to_its_share_of_the_cores():
    share = str(threads_per_worker(2))
    assert share == str(max(1, (os.cpu_count() or 1) // 2))
    assert run_in_processes(thread_settings, [0], 2)[0].get() == dict.fromkeys(THREAD_VARIABLES, share)
    assert run_in_processes(thread_settings, [0], 2, threads=1)[0].get() == dict.fromkeys(THREAD_VARIABLES, "1")


@pytest.mark.parametrize("bad", [{"workers": 0}, {"workers": 1.5}, {"workers": 2, "threads": 0}])
def test_bad_counts_are_refused(bad: dict[str, float]) -> None:
    workers = bad.pop("workers")
    with pytest.raises(ValueError, match="must be an integer >= 1"):
        run_in_processes(square, [1], workers, **bad)  # type: ignore[arg-type]
