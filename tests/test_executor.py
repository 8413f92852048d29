"""scripts/executor.py's local pool when a worker dies: a clear stop, never a wait for ever."""
import multiprocessing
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


def sha256_of_shared(shared):
    """A job for the spawned workers: the SHA-256 of the shared file as the worker reads it."""
    import hashlib
    from scripts.executor import local_copy
    return hashlib.sha256(local_copy(shared).read_bytes()).hexdigest()


def test_the_local_pool_shares_a_file_through_the_temp_folder_not_in_every_job(tmp_path):
    """A 21 MB checkpoint pickled into every job kept the pool's task pipe full, and Pool.terminate
    (Ctrl-C) hung on a task half-written to it: the jobs now carry no bytes."""
    import hashlib
    import pickle
    from scripts.executor import share_file
    data = os.urandom(3 << 20)
    (tmp_path / "model.pt").write_bytes(data)
    pool = LocalPool(2)
    shared = share_file(pool, tmp_path / "model.pt")
    assert shared["data"] is None and len(pickle.dumps(shared)) < 1024
    digest = hashlib.sha256(data).hexdigest()
    try:
        assert [r for _, r in pool.run(sha256_of_shared, [shared] * 3)] == [digest] * 3
    finally:
        _remove_copy(shared)


def _remove_copy(shared):
    from scripts.executor import _copy_path
    _copy_path(shared).unlink(missing_ok=True)


class _RemoteWorkers:
    """What share_file sees of a Dask cluster: workers with temp folders of their own."""
    workers_share_temp_folder = False

    def share(self, value):
        return value


def test_a_file_sent_to_remote_workers_is_written_once_and_checked(tmp_path):
    import hashlib
    from scripts.executor import _copy_path, local_copy, share_file
    data = os.urandom(4096)
    (tmp_path / "policy.pt").write_bytes(data)
    shared = share_file(_RemoteWorkers(), tmp_path / "policy.pt")
    assert shared["data"] == data and not _copy_path(shared).exists()
    try:
        assert local_copy(shared).read_bytes() == data
        assert local_copy(shared) == _copy_path(shared)          # the second job finds it there
        _remove_copy(shared)
        forged = shared | {"data": data[:-1] + bytes([data[-1] ^ 1])}
        with pytest.raises(ExecutorError, match="do not match their SHA-256"):
            local_copy(forged)
        assert not _copy_path(shared).exists()
        gone = shared | {"data": None, "sha256": hashlib.sha256(b"elsewhere").hexdigest()}
        with pytest.raises(ExecutorError, match="gone or changed since the run wrote it"):
            local_copy(gone)
    finally:
        _remove_copy(shared)


def _pool_threads():
    import threading
    return [t for t in threading.enumerate() if "_handle_" in t.name]


class CtrlCOnStart(multiprocessing.get_context("spawn").Process):
    """A pool worker whose start is followed by a Ctrl-C, as if it came while Pool() starts them."""
    def start(self):
        super().start()
        signal.raise_signal(signal.SIGINT)


def test_ctrl_c_while_the_pool_is_built_stops_the_pool(monkeypatch):
    """A Ctrl-C whose handler ran inside Pool() left a half-built pool whose thread went on starting
    workers (one printed EOFError after the sweep had exited): it is held until the pool can be
    stopped."""
    import scripts.executor as executor
    real = multiprocessing.get_context("spawn")

    class Interrupted:
        def __getattr__(self, name):
            return getattr(real, name)

        def Pool(self, *args, **kwargs):
            from multiprocessing.pool import Pool
            return Pool(*args, context=self, **kwargs)

        def Process(self, *args, **kwargs):
            return CtrlCOnStart(*args, **kwargs)

    monkeypatch.setattr(executor, "get_context", lambda method: Interrupted())
    before = set(_pool_threads())
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)     # whatever earlier tests left
    try:
        with pytest.raises(KeyboardInterrupt):
            list(LocalPool(2).run(square_or_die, range(4)))
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler if previous is None else previous)
    assert set(_pool_threads()) - before == set()
    assert multiprocessing.active_children() == []
