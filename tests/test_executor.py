"""scripts/executor.py's local pool when a worker dies: a clear stop, never a wait for ever."""
import os
import signal

import pytest

from scripts.executor import ExecutorError, LocalPool, run_writing


def square_or_die(job):
    """A job for the spawned workers (imported by name): job -1 kills its own worker, as the kernel's
    out-of-memory killer does."""
    if job == -1:
        os.kill(os.getpid(), signal.SIGKILL)
    return job * job


def test_a_killed_worker_stops_the_local_pool_with_an_error():
    got = []
    with pytest.raises(ExecutorError, match="ended while jobs were running"):
        for job, result in LocalPool(2).run(square_or_die, [1, 2, -1, 3, 4]):
            got.append((job, result))
    assert all(result == job * job for job, result in got)


def test_run_writing_keeps_what_was_written_and_says_how_to_resume():
    written = []
    with pytest.raises(SystemExit, match=r"jobs: worker process \d+ ended .* rerun the same command to resume"):
        run_writing(LocalPool(1), square_or_die, [5, 6, -1, 7], lambda job, r: written.append((job, r)), "jobs")
    # one worker: the jobs before the lost one, in order (the pool's replacement worker may run job 7 too)
    assert written[:2] == [(5, 25), (6, 36)] and written[2:] in ([], [(7, 49)])


def test_the_local_pool_runs_every_job_when_no_worker_dies():
    assert sorted(LocalPool(2).run(square_or_die, range(6))) == [(j, j * j) for j in range(6)]
