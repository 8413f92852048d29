"""One way to run many independent jobs: a local process pool (the default) or a Dask cluster.

    with make_executor(workers=2, scheduler=None) as ex:     # or scheduler="tcp://HOST:PORT"
        model = share_file(ex, "robot_node/models/lpac_cpu.pt")
        for job, result in ex.run(fn, jobs):                 # in the order they finish
            write(job, result)

`fn` is a module-level function of the installed project (workers import it by name), takes one
job and returns a picklable result.  The caller writes the results, so workers need no shared file
system; a file the jobs need (an LPAC checkpoint) travels once per worker with ``share_file`` (the
local pool writes it once to the temp folder) and is read back on the worker with ``local_copy``.
scripts/evaluate.py, scripts/generate_dataset.py and scripts/sweep.py run their jobs through this
module.

``run_writing`` is that loop with a progress bar; on Ctrl-C it stops the local workers and exits
with one line and status 130, keeping what was written.  On Dask a job whose worker dies is run
again on another one (the scheduler reschedules it), so a killed worker loses no job; on the local
pool a killed worker (out of memory) stops the run with one line, keeping what was written, instead
of waiting for its lost job for ever.  A job that raises stops the run with that error, on both.
"""
from __future__ import annotations

import functools
import hashlib
import os
import re
import signal
import sys
import tempfile
import threading
from multiprocessing import TimeoutError as PoolTimeout, get_context
from pathlib import Path
from typing import Callable, Iterable, Iterator

SCHEDULER_RE = re.compile(r"tcp://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):([0-9]{1,5})")
CONNECT_TIMEOUT_S = 20.0        # a scheduler that has not answered by then is not there
WORKER_CHECK_S = 1.0            # how often the local pool looks for a worker that died
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)      # Ctrl-C, and `kill PID` of a background run


class ExecutorError(RuntimeError):
    """A scheduler address that is malformed or does not answer."""


def check_scheduler(address: str) -> str:
    m = SCHEDULER_RE.fullmatch(address or "")
    if not m or not 0 < int(m.group(2)) < 65536:
        raise ExecutorError(f"--scheduler: expected tcp://HOST:PORT, got {address!r}")
    return address


def _ignore_sigint():
    """Workers leave Ctrl-C to the parent, which stops them: one message, not a traceback each."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _hold_stop_signals(caught: list) -> Callable[[], None]:
    """Hold Ctrl-C and SIGTERM while the pool is built; returns what undoes it.  A handler that
    raised inside Pool() (run_writing's) would leave a half-built pool whose thread goes on starting
    workers.  SIGINT is also blocked, and the workers, born of this thread or of the pool's threads
    started now, inherit that mask through fork and exec until their initializer ignores SIGINT: a
    Ctrl-C that reaches the group while one still imports would raise KeyboardInterrupt there and
    print its traceback."""
    held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    previous = _set_handlers(dict.fromkeys(STOP_SIGNALS, lambda signum, frame: caught.append(signum)))

    def restore():
        _set_handlers(previous)
        signal.pthread_sigmask(signal.SIG_SETMASK, held)
    return restore


def _set_handlers(handlers: dict) -> dict:
    """Install ``{signal: handler}``; returns the handlers those signals had.  Off the main thread
    nothing changes: handlers run in the main thread only."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {s: signal.signal(s, handler) for s, handler in handlers.items()}


def _start_worker(started):
    _ignore_sigint()
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})   # a Ctrl-C held since birth is dropped now
    started.put(os.getpid())


def _ended(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        pass
    return False


def _call(fn: Callable, item):
    index, job = item
    return index, fn(job)


class LocalPool:
    """``workers`` spawned processes (spawn: no inherited state, as on a cluster)."""
    workers_share_temp_folder = True

    def __init__(self, workers: int):
        if workers < 1:
            raise ExecutorError(f"--workers must be >= 1, got {workers}")
        self.workers = workers

    def run(self, fn: Callable, jobs: Iterable) -> Iterator[tuple]:
        """A worker that dies (SIGKILL, the kernel's out-of-memory killer) takes its job with it and
        the pool replaces it without a word, so waiting for that job would never end: every worker
        reports its PID, and one that has ended while jobs remain stops the run with ExecutorError."""
        jobs = list(jobs)
        if not jobs:
            return
        ctx = get_context("spawn")
        started = ctx.SimpleQueue()
        caught = []
        restore = _hold_stop_signals(caught)
        try:
            pool = ctx.Pool(min(self.workers, len(jobs)), initializer=_start_worker, initargs=(started,))
        except BaseException:
            restore()
            raise
        with pool:
            restore()                    # a signal held meanwhile acts now, where the pool is stopped
            for signum in caught[:1]:
                signal.raise_signal(signum)
            yield from self._results(pool, fn, jobs, started)

    @staticmethod
    def _results(pool, fn: Callable, jobs: list, started) -> Iterator[tuple]:
        workers = set()
        results = pool.imap_unordered(functools.partial(_call, fn), enumerate(jobs))
        for _ in jobs:
            while True:
                try:
                    index, result = results.next(timeout=WORKER_CHECK_S)
                    break
                except PoolTimeout:          # no result for a while: is every worker still there?
                    while not started.empty():
                        workers.add(started.get())
                    lost = sorted(pid for pid in workers if _ended(pid))
                    if lost:
                        raise ExecutorError(f"worker process {lost[0]} ended while jobs were running (killed "
                                            f"by a signal: out of memory? see dmesg), and its job with it")
            yield jobs[index], result

    def describe(self) -> str:
        return f"local pool, {self.workers} worker(s)"

    def close(self):
        pass


class DaskCluster:
    """A running Dask distributed scheduler (``dask scheduler``) and its workers (``dask worker``)."""
    workers_share_temp_folder = False       # they may run on other machines

    def __init__(self, address: str, timeout_s: float = CONNECT_TIMEOUT_S):
        check_scheduler(address)
        from distributed import Client
        try:
            self.client = Client(address, timeout=f"{timeout_s}s", set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise ExecutorError(f"--scheduler {address}: no Dask scheduler answered within {timeout_s:g} s "
                                f"({type(exc).__name__})") from None
        self.address = address

    def share(self, value):
        """Send ``value`` to every worker once; jobs carry the returned future (resolved on the worker)."""
        return self.client.scatter(value, broadcast=True, hash=False)

    def run(self, fn: Callable, jobs: Iterable) -> Iterator[tuple]:
        from distributed import as_completed
        if fn.__module__ == "__main__":
            raise ExecutorError(f"{fn.__name__} comes from __main__: import it from its module for Dask workers")
        jobs = list(jobs)
        if not jobs:
            return
        futures = self.client.map(fn, jobs, pure=False)     # pure=False: every job runs, none is deduplicated
        index = {f.key: i for i, f in enumerate(futures)}
        for future in as_completed(futures, loop=self.client.loop):
            result = future.result()
            future.release()                                 # the worker may drop it: we hold the result now
            yield jobs[index[future.key]], result

    def describe(self) -> str:
        n = len(self.client.scheduler_info().get("workers", {}))
        return f"Dask scheduler {self.address}, {n} worker(s) now"

    def close(self):
        self.client.close()


class _Closing:
    def __init__(self, ex):
        self.ex = ex

    def __enter__(self):
        return self.ex

    def __exit__(self, *exc):
        self.ex.close()


class _Stopped(KeyboardInterrupt):
    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _stop(signum, frame):
    raise _Stopped(signum)


def run_writing(ex, fn: Callable, jobs: list, write: Callable, desc: str, unit: str = "it") -> int:
    """Run ``jobs`` on ``ex`` and ``write(job, result)`` each as it finishes, under a tqdm bar;
    returns how many were written.  Ctrl-C or SIGTERM: one line, exit status 130 or 143, what was
    written kept, the pool's workers stopped.  Both signals are caught here even when the process
    started with them ignored (``nohup ... &`` from a script ignores SIGINT), so ``kill -INT`` and
    ``kill`` of a background sweep stop it cleanly."""
    from tqdm import tqdm
    done = 0
    previous = _set_handlers(dict.fromkeys(STOP_SIGNALS, _stop))
    try:
        with tqdm(total=len(jobs), desc=desc, unit=unit, file=sys.stderr) as bar:
            for job, result in ex.run(fn, jobs):
                write(job, result)
                done += 1
                bar.update(1)
    except ExecutorError as exc:
        raise SystemExit(f"{desc}: {exc}; the {done} written are kept: rerun the same command to resume") from None
    except KeyboardInterrupt as exc:
        signum = getattr(exc, "signum", signal.SIGINT)
        print(f"\ninterrupted ({signal.Signals(signum).name}): {done} of {len(jobs)} jobs finished and kept; "
              f"rerun the same command to resume", file=sys.stderr)
        raise SystemExit(128 + signum) from None
    finally:
        _set_handlers(previous)
    return done


def make_executor(workers: int, scheduler: str | None = None, connect_timeout_s: float = CONNECT_TIMEOUT_S):
    """The local pool, or the Dask cluster at ``scheduler``; use as a context manager.  The job
    function must come from its module (``from scripts.x import fn``), not from ``__main__``: Dask
    workers import it by name."""
    return _Closing(DaskCluster(scheduler, connect_timeout_s) if scheduler else LocalPool(workers))


# -- files the jobs need, sent with them (no shared file system) ---------------------------------
def share_file(ex, path: str | Path) -> dict:
    """{"sha256", "suffix", "size", "data"}: the file's bytes, sent once per worker (a future on Dask).
    The local pool's workers use this machine's temp folder, so the file is written there now and the
    jobs carry no bytes ("data" None): a 21 MB checkpoint in every job kept the pool's task pipe full,
    and Pool.terminate (Ctrl-C) can hang for ever on a task half-written to that pipe."""
    data = Path(path).read_bytes()
    shared = {"sha256": hashlib.sha256(data).hexdigest(), "suffix": Path(path).suffix, "size": len(data)}
    if ex.workers_share_temp_folder:
        _write_copy(shared, data)
        return shared | {"data": None}
    return shared | {"data": ex.share(data)}


def _copy_path(shared: dict) -> Path:
    return Path(tempfile.gettempdir()) / "coverage-shared-files" / (shared["sha256"] + shared["suffix"])


def _write_copy(shared: dict, data: bytes) -> Path:
    if hashlib.sha256(data).hexdigest() != shared["sha256"]:
        raise ExecutorError(f"shared file {shared['sha256'][:12]}: bytes do not match their SHA-256")
    path = _copy_path(shared)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)
    return path


def local_copy(shared: dict) -> Path:
    """On the worker: the shared file, written once per machine under the temp folder, named by content."""
    path = _copy_path(shared)
    if path.is_file() and path.stat().st_size == shared["size"]:
        return path
    if shared["data"] is None:
        raise ExecutorError(f"shared file {path}: gone or changed since the run wrote it (a temp folder cleaned?)")
    return _write_copy(shared, shared["data"])
