"""Lockstep bookkeeping of world_sim (pure: no ROS, no clock of its own).

Step t+1 starts when every live robot's command for step t has arrived, or when the step's timeout
expires; robots that have not reported by then are marked dead for the rest of the episode (they
keep their position, get zero velocity and are no longer scored, see ``World.score(live=...)``).

Times are plain floats (seconds on any monotonic clock) passed in by the caller, so the logic is
testable without sleeping.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class LockstepError(ValueError):
    """A command that cannot belong to this episode (unknown robot, bad step, bad velocity)."""


@dataclass
class CommandReport:
    robot: int
    step: int
    velocity: np.ndarray          # (2,) m/s


@dataclass
class Lockstep:
    """Who reported for which step, the step deadline and the dead set.

    ``begin(step, now)`` opens a step; ``report(robot, step, v)`` records a command; ``complete()``
    tells whether every live robot reported; ``expire(now)`` marks the missing ones dead once the
    deadline has passed; ``velocities()`` gives the (N, 2) command matrix (zero for dead robots).
    """
    num_robots: int
    timeout_s: float
    first_timeout_s: float | None = None     # the first step may include model warm-up
    live: np.ndarray = field(init=False)
    step: int = field(init=False, default=-1)
    deadline: float = field(init=False, default=float("inf"))
    died: dict = field(init=False, default_factory=dict)      # robot -> step at which it was marked dead
    late: int = field(init=False, default=0)                  # commands that arrived for a closed step
    revived: dict = field(init=False, default_factory=dict)   # robot -> steps at which it came back
    _commands: dict = field(init=False, default_factory=dict)
    _revive: set = field(init=False, default_factory=set)

    def __post_init__(self):
        if not isinstance(self.num_robots, (int, np.integer)) or self.num_robots < 1:
            raise LockstepError(f"num_robots must be a positive int, got {self.num_robots!r}")
        if not self.timeout_s > 0:
            raise LockstepError(f"timeout_s must be > 0, got {self.timeout_s!r}")
        if self.first_timeout_s is not None and not self.first_timeout_s > 0:
            raise LockstepError(f"first_timeout_s must be > 0, got {self.first_timeout_s!r}")
        self.live = np.ones(self.num_robots, bool)

    def begin(self, step: int, now: float) -> None:
        if step != self.step + 1:
            raise LockstepError(f"step {step} does not follow step {self.step}")
        self.step = step
        self.admit_revived(step)
        timeout = self.first_timeout_s if (step == 0 and self.first_timeout_s is not None) else self.timeout_s
        self.deadline = now + timeout
        self._commands = {}

    def report(self, robot: int, step: int, velocity) -> bool:
        """Record robot's command for ``step``; False (and counted) if it is stale or from a dead robot.

        A command for a future step is an error: in lockstep no robot can act on a state it has not
        been sent.  A second command for the same step replaces the first (the robot re-sent it).
        """
        if not 0 <= robot < self.num_robots:
            raise LockstepError(f"command from robot {robot}: not in 0..{self.num_robots - 1}")
        v = np.asarray(velocity, dtype=np.float64).reshape(-1)
        if v.shape != (2,) or not np.isfinite(v).all():
            raise LockstepError(f"command from robot {robot} for step {step}: velocity must be 2 finite "
                                f"values, got {np.asarray(velocity).tolist()!r}")
        if step > self.step:
            raise LockstepError(f"command from robot {robot} for step {step} while step {self.step} is open")
        if step < self.step or not self.live[robot]:
            self.late += 1
            return False
        self._commands[robot] = CommandReport(robot, step, v)
        return True

    def missing(self) -> list[int]:
        return [int(i) for i in np.flatnonzero(self.live) if int(i) not in self._commands]

    def complete(self) -> bool:
        return not self.missing()

    def expire(self, now: float) -> list[int]:
        """After the deadline, mark every live robot without a command dead; returns them."""
        if now < self.deadline:
            return []
        dead = self.missing()
        for i in dead:
            self.live[i] = False
            self.died[int(i)] = self.step
        if not self.live.any():
            raise LockstepError(f"every robot is dead at step {self.step} (no command within the timeout)")
        return [int(i) for i in dead]

    def kill(self, robot: int, step: int | None = None) -> bool:
        """Mark a robot dead now (e.g. a real robot whose driver stopped publishing its pose), at
        ``step`` (default: the open step; real-time callers pass theirs)."""
        if not 0 <= robot < self.num_robots:
            raise LockstepError(f"kill robot {robot}: not in 0..{self.num_robots - 1}")
        if not self.live[robot]:
            return False
        self.live[robot] = False
        self.died[int(robot)] = self.step if step is None else int(step)
        self._commands.pop(robot, None)
        if not self.live.any():
            raise LockstepError(f"every robot is dead at step {self.step}")
        return True

    def revive(self, robot: int) -> bool:
        """A dead robot came back (its process restarted): live again from the next ``begin``.

        Returns False if it is not dead.  Its command for the open step is not awaited."""
        if not 0 <= robot < self.num_robots:
            raise LockstepError(f"revive robot {robot}: not in 0..{self.num_robots - 1}")
        if self.live[robot] or robot in self._revive:
            return False
        self._revive.add(robot)
        return True

    def admit_revived(self, step: int) -> list[int]:
        """Make the revived robots live from ``step`` (call before publishing that step's state, so
        they get its observation; ``begin`` calls it too)."""
        admitted = sorted(self._revive)
        for i in admitted:
            self.live[i] = True
            self.revived.setdefault(int(i), []).append(int(step))
        self._revive.clear()
        return admitted

    def velocities(self) -> np.ndarray:
        if not self.complete():
            raise LockstepError(f"step {self.step} is not complete: waiting for robots {self.missing()}")
        v = np.zeros((self.num_robots, 2))
        for i, rep in self._commands.items():
            if self.live[i]:
                v[i] = rep.velocity
        return v


def step_from_stamp(sec: int, nanosec: int, dt_s: float) -> int:
    """The step whose simulation time (step * dt) is this stamp; an off-grid stamp is an error."""
    t = sec + nanosec * 1e-9
    step = int(round(t / dt_s))
    if step < 0 or abs(step * dt_s - t) > 1e-6:
        raise LockstepError(f"stamp {sec}.{nanosec:09d} s is not a multiple of dt = {dt_s} s")
    return step


def stamp_of_step(step: int, dt_s: float) -> tuple[int, int]:
    """(sec, nanosec) of the simulation time step * dt."""
    ns = int(round(step * dt_s * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000
