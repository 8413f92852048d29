"""world_sim's pure core (no rclpy; every time is passed in): start-up, stepping, robots' comings and goings.

The node feeds it raw messages and timer ticks; it answers with effects: a ``StepState`` to
publish (the state of a step, in the node's fixed order) or a ``LogLine``.  Every input passes
``bus_validation`` first; a rejection is dropped, counted per (source, kind) in ``rejections`` and
logged once per (source, kind).  No message content raises here.

- Start-up: every robot reported ready (RobotStatus) and every endpoint matched (counts passed in);
  in a recorded run (``runtime.record``) also the bag recorder's /world/tick subscription, which it
  creates last, once it has matched every other topic's publishers (world_sim/bag.py).
- Lockstep (``runtime.lockstep``): step t+1 starts when each live robot's command for step t
  arrived (``Lockstep``), or the step timeout marks the missing ones dead; ``runtime.max_rate_hz``
  keeps a complete step waiting until 1/max_rate_hz after the previous one.
- Real time: ``on_rate_timer`` steps with each robot's latest command.
- External robots (``runtime.external_robots``): their driver's pose replaces the integrated one;
  no pose for ``external_timeout_s`` marks the robot dead.
- Revival: a dead robot that reports ready again is live from the next step.  Revival is
  rate-limited against forged statuses: a robot revived that dies again before a single accepted
  command waits 1, 2, 4, ... steps before the next revival (requests inside the wait are counted
  ``revive_rate_limited`` and granted when it ends), so a forger stalls the swarm by at most about
  log2(steps) + 2 step timeouts.  A status whose robot has no publisher in its own namespace
  /robot_<i> on /swarm/status is held until the graph shows one (re-checked on every timer tick),
  and counted once as ``foreign_publisher`` if that takes longer than a grace period.  It is not
  dropped: at 128 robots on 2 cores the graph learnt the robots' node names after more than the
  grace, and dropping their statuses froze the start (a robot announces readiness once).  Holding
  costs one entry per robot index, and accepts no more than an immediate check would have.

Publisher identity: rclpy's EventsExecutor (Jazzy, rclpy 7.1.6) fails on a callback taking
(msg, msg_info) ("SystemError: null argument to internal routine"), and even under the
SingleThreadedExecutor msg_info holds no publisher gid, so a message cannot be tied to its
publisher; the graph check above is what is left.  Without DDS Security a forger can still: name its
node /robot_<i>/anything (the check passes; the rate limit still bounds the stall), publish a
well-formed cmd_vel for robot i's open step (standard type, no run id: it moves robot i), and
replay any message with the run id it read from /world/info.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .beacon_cells import BeaconGrid
from .bus_validation import (BusRules, Rejection, RejectionLog, check_command, check_pose, check_status,
                             check_step_window, ns)
from .config import Config
from .effects import LogLine
from .scenario import EpisodeSetup
from .lockstep import Lockstep, LockstepError
from .position_noise import refuse_on_ros
from .stepper import WorldStepper

MAX_COMMAND_SPEED_FACTOR = 1.0 + 1e-9     # commands above v_max (beyond rounding) are dropped and counted
PUBLISHER_GRACE_S = 3.0                   # a status unverified for longer is counted (foreign_publisher)
WAITING_LOG_EVERY_S = 10.0                # period of the start-up "waiting" log line


@dataclass
class StepState:
    """What world_sim publishes for one step (clock, tick, poses, observations, costs)."""
    step: int
    live: np.ndarray                  # (N,) bool
    positions_m: np.ndarray           # (N, 2)
    observations: list                # [(robot, sensing.Observation)] for the live robots
    costs: np.ndarray                 # (M,) J_m / J_ref over the live robots
    last: bool                        # the episode's final state
    cells: list = field(default_factory=list)   # beacon cell of each live robot (beacon_mode cells)


@dataclass
class Endpoints:
    """Matched-endpoint counts from the DDS graph (the node reads them, the core judges them)."""
    cmd_publishers: list              # per robot: publishers on /<ns>/cmd_vel
    pose_subscribers: list            # per simulated robot: subscribers of /<ns>/pose
    obs_subscribers: list             # per robot: subscribers of /<ns>/observation
    tick_subscribers: int
    bag_subscribed: bool = False      # the node /bag_recorder subscribes to /world/tick (runtime.record)
    info_subscribers: int | None = None   # readers matched to /world/info (logged while waiting; None: unknown)


@dataclass
class Revival:
    """Rate limit of one robot's revivals."""
    backoff_steps: int = 0            # 0: the next revival is granted at once
    not_before_step: int = 0
    answered: bool = True             # an accepted command since its last revival
    requested: bool = False           # a request waits for the backoff to end


@dataclass
class SimCore:
    cfg: Config
    run_id: int
    now: float                        # creation time (monotonic seconds)
    rejections: RejectionLog = field(default_factory=RejectionLog)

    def __post_init__(self):
        cfg, rt = self.cfg, self.cfg.runtime
        n = self.n = cfg.robots.num_robots
        if not self.run_id:
            raise ValueError("world_sim needs a run id (it announces it)")
        refuse_on_ros(cfg)
        self.rules = BusRules.from_config(cfg, self.run_id)
        self.num_steps = cfg.episode.num_steps
        self.lockstep = rt.lockstep
        self.stamped = rt.cmd_vel_type == "twist_stamped"
        self.external = sorted(rt.external_robots)          # the config checked range and uniqueness
        self.min_step_s = 1.0 / rt.max_rate_hz if rt.max_rate_hz else 0.0
        self.setup = EpisodeSetup.make(cfg)
        self.world = WorldStepper.from_setup(self.setup)
        self.book = Lockstep(n, rt.step_timeout_s, rt.first_step_timeout_s)
        self.t_created = self.now
        self.waiting_logged = self.now       # the first waiting line comes WAITING_LOG_EVERY_S after creation
        self.started = False
        self.discovery_s = None
        self.ready: set[int] = set()
        self.unverified: dict[int, float] = {}          # robot -> when its unproven ready status came
        self.overdue: set[int] = set()                  # unverified past the grace (counted once)
        self.revival = {i: Revival() for i in range(n)}
        self.external_pose: dict[int, tuple[np.ndarray, float]] = {}
        self.latest_cmd = np.zeros((n, 2))
        self.beacon_grid = BeaconGrid.from_config(cfg) if rt.beacon_mode == "cells" else None
        self.step_wall: list[float] = []

    # -- derived -------------------------------------------------------------------------------------
    @property
    def step(self) -> int:
        return self.world.step

    @property
    def finished(self) -> bool:
        return self.step >= self.num_steps

    def _reject(self, source: str, rejection: Rejection, out: list) -> None:
        if (line := self.rejections.note(source, rejection)) is not None:
            out.append(LogLine("error", line))

    def _fresh(self, i: int, now: float) -> bool:
        if i not in self.external:
            return True
        return i in self.external_pose and now - self.external_pose[i][1] <= self.cfg.runtime.external_timeout_s

    def _waiting(self, now: float, e: Endpoints) -> str:
        """Where the start-up stands: ready robots and matched endpoints (which side of discovery lags)."""
        def count(values):
            return f"{sum(c >= 1 for c in values)}/{len(values)}"
        info = "" if e.info_subscribers is None else f", world info readers {e.info_subscribers}"
        return (f"waiting {now - self.t_created:.0f} s: {len(self.ready)} of {self.n} robots ready; matched "
                f"cmd_vel {count(e.cmd_publishers)}, pose {count(e.pose_subscribers)}, observation "
                f"{count(e.obs_subscribers)}, tick readers {e.tick_subscribers}{info}")

    def matched(self, e: Endpoints) -> bool:
        return (all(c >= 1 for c in e.cmd_publishers) and all(c >= 1 for c in e.pose_subscribers)
                and all(c >= 1 for c in e.obs_subscribers) and all(i in self.external_pose for i in self.external)
                and e.tick_subscribers >= self.n + (1 if self.cfg.runtime.record else 0)
                and (e.bag_subscribed or not self.cfg.runtime.record))

    # -- inputs --------------------------------------------------------------------------------------
    def on_status(self, msg, now: float, has_own_publisher=None) -> list:
        """RobotStatus.  ``has_own_publisher(i)``: whether /swarm/status has a publisher in robot i's own
        namespace (asked only when the status would change something; None: not checked)."""
        out: list = []
        st = check_status(msg, self.rules)
        if isinstance(st, Rejection):
            self._reject("status", st, out)
            return out
        i = st.robot
        if not st.ready or (i in self.ready and (not self.started or self.book.live[i])):
            return out                                      # nothing to change
        if has_own_publisher is not None and not has_own_publisher(i):
            self.unverified.setdefault(i, now)              # the graph may lag: re-checked by on_timer
            return out
        return self._ready(i, now)

    def _ready(self, i: int, now: float) -> list:
        self.unverified.pop(i, None)
        self.overdue.discard(i)
        self.ready.add(i)
        if not self.started or self.book.live[i] or not self._fresh(i, now):
            return []
        r = self.revival[i]
        if self.step < r.not_before_step:
            r.requested = True             # granted when the backoff ends (a real restart still comes back)
            out: list = []
            self._reject(ns(i), Rejection("revive_rate_limited", f"ready again within its revival backoff of "
                                          f"{r.backoff_steps} steps (until step {r.not_before_step})"), out)
            return out
        return self._revive(i)

    def _revive(self, i: int) -> list:
        r = self.revival[i]
        r.requested = False
        if not self.book.revive(i):
            return []
        r.answered = False
        return [LogLine("warning", f"robot {i} is back (ready again); live from step {self.step + 1}")]

    def on_command(self, robot: int, msg, now: float) -> list:
        """cmd_vel of ``robot`` (TwistStamped, or Twist with runtime.cmd_vel_type = twist)."""
        out: list = []
        if not 0 <= robot < self.n:
            self._reject("cmd_vel", Rejection("unknown_sender", f"robot {robot} not in 0..{self.n - 1}"), out)
            return out
        cmd = check_command(msg, self.rules, self.stamped)
        if isinstance(cmd, Rejection):
            self._reject(ns(robot), cmd, out)
            return out
        speed = math.hypot(*cmd.velocity)
        if speed > self.cfg.dynamics.max_speed_m_per_s * MAX_COMMAND_SPEED_FACTOR:
            # Every robot node clips its command to v_max: a faster one is not a robot's, and must
            # not take the robot's place in the step (the genuine command still can).
            self._reject(ns(robot), Rejection("over_speed", f"cmd_vel speed {speed:.6g} m/s above v_max "
                                              f"{self.cfg.dynamics.max_speed_m_per_s} m/s: dropped"), out)
            return out
        if not self.lockstep:
            if self.book.live[robot]:
                self.latest_cmd[robot] = cmd.velocity
                self._answered(robot)
            return out
        if not self.started or self.finished:
            return out
        step = self.book.step if cmd.step is None else cmd.step   # plain Twist answers the open step
        bad = check_step_window(step, self.book.step, "cmd_vel", future_steps=0)
        if bad is not None:
            self._reject(ns(robot), bad, out)
            return out
        try:
            accepted = self.book.report(robot, step, cmd.velocity)
        except LockstepError as exc:         # validated above; kept so that no input can raise
            self._reject(ns(robot), Rejection("rejected", str(exc)), out)
            return out
        if not accepted:
            self._reject(ns(robot), Rejection("stale_step", f"cmd_vel for step {step} while step {self.book.step} "
                                              f"is open, or from a robot marked dead"), out)
            return out
        self._answered(robot)
        return out + self._maybe_advance(now)

    def _answered(self, robot: int) -> None:
        """An accepted command: the robot is really there, its next revival is granted at once."""
        self.revival[robot].answered = True
        self.revival[robot].backoff_steps = 0

    def on_external_pose(self, robot: int, msg, now: float) -> list:
        """A real robot's pose from its driver (its own clock: stamps are not steps)."""
        out: list = []
        if robot not in self.external:
            self._reject("pose", Rejection("unknown_sender", f"robot {robot} is not external"), out)
            return out
        pose = check_pose(msg, self.rules, stamped_by_sim=False)
        if isinstance(pose, Rejection):
            self._reject(ns(robot), pose, out)
            if pose.kind != "outside_world":
                return out
            # just outside (localisation noise): clipped into the world, as integrate() would
            p = np.clip(np.array([msg.pose.position.x, msg.pose.position.y], np.float64), 0.0, self.rules.size_m)
        else:
            p = pose.position
        self.external_pose[robot] = (p, now)
        return out

    # -- time ----------------------------------------------------------------------------------------
    def on_timer(self, now: float, endpoints: Endpoints | None = None, has_own_publisher=None) -> list:
        """Periodic: start-up (``endpoints`` while not started), held statuses, external timeouts, step
        deadlines, the rate cap."""
        out: list = []
        for i, since in list(self.unverified.items()):
            if has_own_publisher is None or has_own_publisher(i):
                if i in self.overdue:
                    out.append(LogLine("info", f"robot {i}'s ready status verified after {now - since:.1f} s "
                                               f"(its publisher reached the graph late)"))
                out += self._ready(i, now)
            elif now - since > PUBLISHER_GRACE_S and i not in self.overdue:
                self.overdue.add(i)
                self._reject("status", Rejection("foreign_publisher", f"ready status for robot {i} with no publisher "
                                                 f"in /{ns(i)} after {PUBLISHER_GRACE_S:g} s (held until one "
                                                 f"appears)"), out)
        if not self.started:
            if len(self.ready) == self.n and endpoints is not None and self.matched(endpoints):
                self.started = True
                self.discovery_s = now - self.t_created
                out.append(LogLine("info", f"all {self.n} robots ready after {self.discovery_s:.2f} s; starting"))
                out.append(self._state(now))
            elif endpoints is not None and now - self.waiting_logged >= WAITING_LOG_EVERY_S:
                self.waiting_logged = now
                out.append(LogLine("info", self._waiting(now, endpoints)))
            return out
        if self.finished:
            return out
        for i in self.external:
            if self.book.live[i] and not self._fresh(i, now):
                self._died([i])
                self.book.kill(i, self.step)
                out.append(LogLine("warning", f"external robot {i}: no pose for {self.cfg.runtime.external_timeout_s}"
                                              f" s; marked dead at step {self.step}"))
        if self.lockstep:
            dead = self.book.expire(now)
            if dead:
                self._died(dead)
                out.append(LogLine("warning", f"step {self.step}: no command from robots {dead} within the timeout; "
                                              f"marked dead (scored over {int(self.book.live.sum())} live robots)"))
            out += self._maybe_advance(now)
        return out

    def on_rate_timer(self, now: float) -> list:
        """Real time: one step with each robot's latest command."""
        if not self.started or self.finished or self.lockstep:
            return []
        self.world.advance(self.latest_cmd)
        return [self._state(now)]

    def _died(self, robots) -> None:
        """A robot revived that dies before answering once doubles its revival backoff."""
        for i in robots:
            r = self.revival[i]
            if not r.answered:
                r.backoff_steps = max(1, 2 * r.backoff_steps)
                r.not_before_step = self.step + r.backoff_steps

    # -- stepping ------------------------------------------------------------------------------------
    def _maybe_advance(self, now: float) -> list:
        if not self.started or self.finished or not self.book.complete():
            return []
        if self.min_step_s and now - self.step_wall[-1] < self.min_step_s:
            return []                                # complete but early: a later timer steps it
        self.world.advance(self.book.velocities())
        return [self._state(now)]

    def _state(self, now: float) -> StepState:
        """The state at the current step; opens it for commands unless it is the last."""
        t = self.step
        for i, r in self.revival.items():             # requests whose backoff is over
            if r.requested and t >= r.not_before_step and not self.book.live[i]:
                self._revive(i)
        self.book.admit_revived(t)                     # live in this step's tick, observations and scores
        for i in self.external:                        # a real robot is where its driver says it is
            if i in self.external_pose:
                self.world.positions[i] = self.external_pose[i][0]
        live = self.book.live.copy()
        pixels = self.world.pixels()
        obs = [(int(i), self.world.observe(pixels[i])) for i in np.flatnonzero(live)]
        costs = self.world.normalised(self.world.score(live))
        self.step_wall.append(now)
        if not self.finished and self.lockstep:
            self.book.begin(t, now)
        positions = self.world.positions.copy()
        cells = [] if self.beacon_grid is None else self.beacon_grid.cells_of(positions[live]).tolist()
        return StepState(t, live, positions, obs, costs, self.finished, cells)

    # -- summary -------------------------------------------------------------------------------------
    def summary(self) -> dict:
        wall = np.diff(self.step_wall)
        # The world's own rate over steps 1..S (step 0 carries start-up work), as the launcher's rows.
        span = self.step_wall[-1] - self.step_wall[1] if len(self.step_wall) > 2 else 0.0
        bad = self.rejections.as_dict()
        return {"run_id": self.run_id, "num_steps": self.step, "last_step": self.step if self.step_wall else None,
                "finished": self.finished and bool(self.step_wall), "discovery_s": self.discovery_s,
                "episode_wall_s": float(self.step_wall[-1] - self.step_wall[0]) if len(self.step_wall) > 1 else 0.0,
                "steps_per_s": (len(self.step_wall) - 2) / span if span > 0 else None,
                "step_wall_median_s": float(np.median(wall)) if len(wall) else None,
                "step_wall_min_s": float(wall.min()) if len(wall) else None,
                "dead": {str(k): v for k, v in self.book.died.items()}, "late_commands": self.book.late,
                "revived": {str(k): v for k, v in self.book.revived.items()}, "external": self.external,
                "bad_commands": {k: v for k, v in bad.items() if k.startswith("robot_")},
                "bad_input": bad, "cost_ref_m2": self.world.cost_ref}
