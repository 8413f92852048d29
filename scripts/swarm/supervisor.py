"""Process supervision: start by argv, stop by PID (SIGTERM, wait, SIGKILL), respawn, pids.json.

Never by name: only the PIDs this launcher started.  Each child gets SIGTERM from the kernel when the
launcher dies (PR_SET_PDEATHSIG), so none outlives it.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from scripts.swarm.spec import REPO, Process


@dataclass
class Child:
    proc: Process
    pid: int
    log: Path
    popen: subprocess.Popen | None = None
    returncode: int | None = None
    killed: bool = False

    @property
    def name(self) -> str:
        return self.proc.name

    def poll(self) -> int | None:
        if self.returncode is None:
            if self.popen is not None:
                self.returncode = self.popen.poll()
            else:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
                if pid:
                    self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def exit_record(self) -> dict:
        return {"pid": self.pid, "returncode": self.returncode, "killed": self.killed}


def exec_child(proc: Process, log: Path, env: dict) -> Child:
    """``python -m <module> <argv>`` (or the installed ROS executable, --ros-prefix): one interpreter per
    node (what a real robot runs); in its network namespace through ``ip netns exec`` (which execs: the
    PID is the node's own) when it has one."""
    from world_sim.ros_common import set_parent_death_signal
    prefix = ["ip", "netns", "exec", proc.netns] if proc.netns else []
    with open(log, "w") as f:
        p = subprocess.Popen(prefix + proc.command(sys.executable), cwd=str(REPO), env=env, stdout=f,
                             stderr=subprocess.STDOUT, preexec_fn=set_parent_death_signal)
    return Child(proc, p.pid, log, popen=p)


@dataclass
class Supervisor:
    out: Path
    env: dict
    forker: object = None                      # a ForkServer, or None: exec every process
    children: list = field(default_factory=list)
    retired: list = field(default_factory=list)  # processes that died and were restarted
    pids: dict = field(default_factory=dict)
    respawned: dict = field(default_factory=dict)
    host_envs: dict = field(default_factory=dict)  # --network lan: {netns or None: env with its host's profile}

    def start(self, proc: Process, fork: bool = True) -> Child:
        log = self.out / "logs" / f"{proc.name}.log"
        if log.exists():            # a restarted process keeps the log of the one before it
            log = log.with_name(f"{proc.name}.restart{len(self.respawned.get(proc.name, []))}.log")
        child = self.forker.start(proc, log) if fork and self.forker is not None else exec_child(
            proc, log, self.host_envs.get(proc.netns, self.env))
        if proc.name in self.pids:
            earlier = [k for k in self.pids if k.startswith(proc.name + "#")]
            self.pids[f"{proc.name}#{len(earlier)}"] = self.pids[proc.name]
        self.pids[proc.name] = child.pid
        (self.out / "pids.json").write_text(json.dumps(self.pids, indent=2))
        return child

    def start_all(self, procs: list[Process]) -> None:
        for p in procs:
            self.children.append(self.start(p))

    def respawn(self, k: int, step: int) -> Child:
        """Restart child k by exec (forking from a launcher whose children run is fine, exec is what a
        robot would do); the dead one is kept for the exit records."""
        old = self.children[k]
        self.respawned.setdefault(old.name, []).append(step)
        self.children[k] = self.start(old.proc, fork=False)
        self.retired.append(old)
        return self.children[k]

    def child(self, name: str) -> Child | None:
        return next((c for c in self.children if c.name == name), None)

    def alive(self) -> list[Child]:
        return [c for c in self.children + self.retired if c.poll() is None]

    def stop(self, grace_s: float = 10.0, last: tuple = ()) -> dict:
        """SIGTERM every child by PID, wait up to grace_s, SIGKILL the rest; returns the exit records.
        Children of the kinds in ``last`` are stopped only once every other child has exited (the bag
        recorder: it must hear everyone's last messages)."""
        for phase in (lambda c: c.proc.kind not in last, lambda c: c.proc.kind in last):
            for sig, wait_s, mark in ((signal.SIGTERM, grace_s, False), (signal.SIGKILL, 10.0, True)):
                targets = [c for c in self.alive() if phase(c)]
                for c in targets:
                    c.killed = mark
                    try:
                        os.kill(c.pid, sig)
                    except ProcessLookupError:
                        pass
                deadline = time.monotonic() + wait_s
                while any(c.poll() is None for c in targets) and time.monotonic() < deadline:
                    time.sleep(0.05)
        exits = {f"{c.name}#{k}": c.exit_record() for k, c in enumerate(self.retired)}
        return exits | {c.name: c.exit_record() for c in self.children}


def teardown_hung(log: Path) -> bool:
    """The node finished, was stopped, and its watchdog ended a hung DDS teardown (see ros_common)."""
    from world_sim.ros_common import TEARDOWN_HUNG_MARK
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return False
    tail = text[text.rfind("teardown (watchdog"):] if "teardown (watchdog" in text else ""
    return TEARDOWN_HUNG_MARK in tail


def memory_kib(pid: int) -> dict:
    """RSS and PSS of a process from /proc/<pid>/smaps_rollup (KiB)."""
    out = {}
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            key, _, rest = line.partition(":")
            if key in ("Rss", "Pss"):
                out[key.lower() + "_kib"] = int(rest.split()[0])
    except OSError:
        pass
    return out


def main_thread_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process's main thread (its callbacks); the rest is DDS's threads."""
    return cpu_s(pid, f"/proc/{pid}/task/{pid}/stat")


def cpu_s(pid: int, stat: str | None = None) -> float:
    """User + system CPU seconds a process has used so far (/proc/<pid>/stat), NaN once it is gone."""
    try:
        fields = Path(stat or f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
