"""Shared by the ROS stack tests: the small test world, launching a run in its own domain, and the
process-hygiene and trace checks."""
import json
import os
import signal
import subprocess
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

from scripts import ros_env  # noqa: E402
from scripts.swarm import shm  # noqa: E402
from scripts.swarm.spec import LaunchSpec  # noqa: E402

SMALL = """
[world]
size_m = 256.0
[sensing]
local_map_px = 128
cnn_map_px = 16
[comm]
comm_radius_m = 96.0
[dual]
period_steps = 10
[episode]
seed = {seed}
"""
N, STEPS = 6, 30


def _shm():
    return shm.snapshot()


def _leaked_shm(before: set, settle_s: float = 3.0) -> set:
    """Fast DDS segments created since ``before`` that no live process maps: left by a dead process.

    Other runs may use DDS on this host at the same time, so a new file alone proves nothing: a live
    owner maps its segment (scripts/swarm/shm.py).  Polled a little: a concurrent launcher cleans its own.
    """
    deadline = time.monotonic() + settle_s
    while True:
        leaked = shm.unmapped_new(before)
        if not leaked or time.monotonic() > deadline:
            return leaked
        time.sleep(0.5)


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is dead for our purpose (its parent reaps it); read its state
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def _launch(out: Path, config: Path, controller: str, steps: int, extra=(), timeout=240, background=False, robots=N,
            domain=None):
    """Run scripts/launch_swarm.py in a domain of its own (claimed here unless given, held for the run)."""
    domain = ros_env.free_domain_id() if domain is None else domain
    env = ros_env.ros_environment(domain)
    cmd = LaunchSpec(robots, steps, controller, "fair", str(out), config=str(config), no_progress=True).command() + \
        list(extra)
    if background:
        return subprocess.Popen(cmd, env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True), domain
    try:
        r = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=timeout)
    finally:
        domain.release()
    assert r.returncode == 0, f"launcher failed ({r.returncode}):\n{r.stdout}\n{r.stderr}\n" + "".join(
        f"--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted((out / "logs").glob("*.log")))
    return r


def _check_hygiene(out: Path, shm_before: set, robots=N, processes=None, sigkilled=()):
    """Every process the run ever started is gone (``processes``: how many besides the recorder, default
    N + 2), none was SIGKILLed by the launcher, each exited cleanly (but those named in ``sigkilled``,
    killed by the test), and no Fast DDS shared memory is left."""
    pids = json.loads((out / "pids.json").read_text())
    assert "recorder" in pids, pids
    assert len(pids) - 1 == (robots + 2 if processes is None else processes), pids
    alive = [name for name, pid in pids.items() if _alive(pid)]
    assert not alive, f"processes left running: {alive}"
    summary = json.loads((out / "launch_summary.json").read_text())
    assert summary["killed"] == [], f"had to SIGKILL {summary['killed']}"
    # 0, or work done but the DDS teardown hung and the node's watchdog ended it (known upstream
    # EventsExecutor issue, listed as teardown_hung; the launcher then cleans the shared memory)
    bad = {n: e for n, e in summary["exits"].items() if e["returncode"] != 0 and n not in summary["teardown_hung"]
           and not (n in sigkilled and e["returncode"] == -signal.SIGKILL)}
    assert not bad, bad
    assert _leaked_shm(shm_before) == set(), "Fast DDS shared-memory files left behind"
    return summary


def _traces(out: Path):
    tr = {}
    for i in range(N):
        lines = [json.loads(x) for x in (out / f"robot_{i}.trace.jsonl").read_text().splitlines()]
        tr[i] = {r["step"]: r for r in lines if not r.get("final")}
    return tr


def _reap(proc, domain, timeout_s: float) -> tuple[str, str]:
    """Wait for a background launcher (killed if it outlives ``timeout_s``), free its domain;
    returns its (stdout, stderr)."""
    try:
        return proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        domain.release()


def _interrupt(proc, domain, timeout_s: float = 60.0, again_after_s: float | None = None) -> str:
    """Ctrl-C a background launcher (as a user would; again after again_after_s if given), reap it,
    free its domain; returns its stderr."""
    try:
        proc.send_signal(signal.SIGINT)
        if again_after_s is not None:
            time.sleep(again_after_s)
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
    finally:
        _, err = _reap(proc, domain, timeout_s)
    return err
