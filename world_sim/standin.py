"""A stand-in for a real robot's driver (pure: no ROS, times passed in by the caller).

It is what a real robot looks like to the stack: it integrates its own velocity commands on its own
clock, applies them after a latency, stops when commands stop coming (a command timeout, as real
drivers do), and reports a noisy position.  ``world_sim.standin_node`` puts it on the standard topics.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from .world import clip_speed


@dataclass
class StandinRobot:
    position_m: np.ndarray
    max_speed_m_per_s: float
    world_size_m: float
    latency_s: float = 0.0            # a command takes effect this long after it arrives
    pose_noise_m: float = 0.0         # std of the Gaussian noise on each reported coordinate
    cmd_timeout_s: float = 1.0        # no command this long: stop
    seed: int = 0
    velocity: np.ndarray = field(init=False)
    _queue: deque = field(init=False, default_factory=deque)
    _last_cmd_s: float | None = field(init=False, default=None)
    _time_s: float | None = field(init=False, default=None)
    stopped_by_timeout: int = field(init=False, default=0)

    def __post_init__(self):
        for name in ("latency_s", "pose_noise_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not self.cmd_timeout_s > 0:
            raise ValueError(f"cmd_timeout_s must be > 0, got {self.cmd_timeout_s!r}")
        self.position_m = np.clip(np.asarray(self.position_m, np.float64).reshape(2), 0.0, self.world_size_m)
        self.velocity = np.zeros(2)
        self._rng = np.random.default_rng(self.seed)

    def command(self, velocity_m_per_s, now_s: float) -> None:
        """A velocity command arrived at ``now_s``; non-finite ones raise ValueError (the node drops them)."""
        v = clip_speed(np.asarray(velocity_m_per_s, np.float64).reshape(1, 2), self.max_speed_m_per_s)[0]
        self._queue.append((now_s + self.latency_s, v))
        self._last_cmd_s = now_s

    def advance(self, now_s: float) -> np.ndarray:
        """Move from the last call to ``now_s``; returns the true position."""
        if self._time_s is None:
            self._time_s = now_s
        while self._time_s < now_s:
            # integrate piecewise: up to the next command that takes effect, or the timeout
            timed_out = self._last_cmd_s is None or self._time_s >= self._last_cmd_s + self.cmd_timeout_s
            t_next = now_s if timed_out else min(now_s, self._last_cmd_s + self.cmd_timeout_s)
            if self._queue:
                t_next = min(t_next, self._queue[0][0])
            if t_next > self._time_s:
                v = self.velocity
                if timed_out:
                    if v.any():
                        self.stopped_by_timeout += 1
                    v = self.velocity = np.zeros(2)
                self.position_m = np.clip(self.position_m + (t_next - self._time_s) * v, 0.0, self.world_size_m)
                self._time_s = t_next
            while self._queue and self._queue[0][0] <= self._time_s:
                self.velocity = self._queue.popleft()[1]
        return self.position_m.copy()

    def measured_position(self) -> np.ndarray:
        """What its localisation reports: the true position plus noise, inside the world."""
        noise = self._rng.normal(0.0, self.pose_noise_m, 2) if self.pose_noise_m else 0.0
        return np.clip(self.position_m + noise, 0.0, self.world_size_m)
