"""world_sim: the ROS 2 node that owns the ground truth (fields, robot positions) and steps the world.

Thin layer over the in-process core: the environment is ``EpisodeSetup.make`` (so fields, starts and
thresholds equal the in-process ``Episode``'s), dynamics are ``world.integrate``, observations are
``sensing.sense`` and costs are ``World.score`` normalised by J_ref = mean_m J_m(0).

Per step t it publishes, in this order: /clock (t * dt), /world/tick (step, live robots),
/<ns>/pose (PoseStamped, frame "world", metres), /<ns>/observation (FieldObservation), then
/coverage/costs (CoverageCosts, J_m / J_ref over the live robots).  It takes /<ns>/cmd_vel
(TwistStamped whose stamp is the simulation time of the step the command answers; plain Twist
with --cmd-vel-type twist).

Lockstep (default): step t+1 starts when every live robot's command for step t arrived, or a
timeout marks the missing robots dead (``world_sim.lockstep``); --max-rate-hz caps how fast it steps
(a real-time factor cap, for watching a run or pacing hardware in the loop).  Real time (--realtime):
a timer steps at --rate-hz with the latest command of each robot.

External robots (--external 1,3): real robots, or stand-ins (``world_sim.standin_node``). world_sim
does not integrate them: it reads the pose their driver publishes on /<ns>/pose (any reliability),
senses and scores them there, and marks one dead when no pose came for --external-timeout-s.  A robot
marked dead that reports ready again (its process restarted) is live again from the next step.
Commands with NaN/Inf are rejected, faster than v_max clipped; both are counted per robot and kind
and logged once.

    python -m world_sim.node --config run/config.toml --run-dir run
"""
from __future__ import annotations

import argparse
import array
import json
import time
from pathlib import Path

import numpy as np
from rclpy.node import Node

from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from rosgraph_msgs.msg import Clock
from coverage_interfaces.msg import CoverageCosts, FieldObservation, RobotStatus, StepTick, WorldInfo

from . import ros_common as rc
from .config import Config, load_config
from .episode import EpisodeSetup
from .lockstep import Lockstep, LockstepError, stamp_of_step, step_from_stamp
from .sensing import position_to_pixel, sense
from .world import integrate

MAX_COMMAND_SPEED_FACTOR = 1.0 + 1e-9     # commands above v_max are clipped (and counted)


class WorldSimNode(Node):
    def __init__(self, cfg: Config, run_dir: Path | None = None, lockstep: bool = True,
                 cmd_vel_type: str = "twist_stamped", step_timeout_s: float = 20.0,
                 first_step_timeout_s: float = 120.0, rate_hz: float | None = None,
                 external: tuple[int, ...] = (), external_timeout_s: float = 2.0,
                 max_rate_hz: float | None = None):
        super().__init__("world_sim")
        if cmd_vel_type not in ("twist_stamped", "twist"):
            raise ValueError(f"cmd_vel_type must be 'twist_stamped' or 'twist', got {cmd_vel_type!r}")
        self.cfg, self.run_dir = cfg, run_dir
        self.declare_parameter("lockstep", lockstep)
        self.declare_parameter("cmd_vel_type", cmd_vel_type)
        self.declare_parameter("step_timeout_s", step_timeout_s)
        self.declare_parameter("num_robots", cfg.robots.num_robots)
        self.lockstep_mode = lockstep
        self.cmd_vel_type = cmd_vel_type
        self.finished, self.fatal, self.exit_code = False, None, 0
        n = self.n = cfg.robots.num_robots
        self.num_steps = cfg.episode.num_steps
        bad = [i for i in external if not 0 <= i < n]
        if bad:
            raise ValueError(f"external robots {bad} not in 0..{n - 1}")
        if not external_timeout_s > 0:
            raise ValueError(f"external_timeout_s must be > 0, got {external_timeout_s!r}")
        if max_rate_hz is not None and not (np.isfinite(max_rate_hz) and max_rate_hz > 0):
            raise ValueError(f"max_rate_hz must be > 0, got {max_rate_hz!r}")
        if max_rate_hz is not None and not lockstep:
            raise ValueError("max_rate_hz caps lockstep stepping; in real time the rate is rate_hz")
        # Lockstep cap: a complete step waits until this long after the previous one.
        self.min_step_s = 1.0 / max_rate_hz if max_rate_hz else 0.0
        # External (real) robots: not integrated here; their driver publishes /<ns>/pose.
        self.external = sorted(set(int(i) for i in external))
        self.external_timeout_s = external_timeout_s
        self.external_pose: dict[int, tuple[np.ndarray, float]] = {}
        self.bad_commands: dict = {}           # "robot_<i>:<kind>" -> count

        t0 = time.monotonic()
        self.setup = EpisodeSetup.make(cfg)
        self.world = self.setup.world
        self.positions = self.setup.start_m.copy()
        self.book = Lockstep(n, step_timeout_s, first_step_timeout_s)
        self.step = 0
        raw, _, _ = self.world.score(self.positions)
        self.cost_ref = float(raw.mean())
        self.get_logger().info(f"environment ready in {time.monotonic() - t0:.2f} s: N={n}, "
                               f"M={self.world.fields.shape[0]}, J_ref={self.cost_ref:.6g} m^2")

        latched = rc.qos(1, latched=True)
        self.pub_clock = self.create_publisher(Clock, rc.CLOCK, 10)
        self.pub_tick = self.create_publisher(StepTick, rc.TICK, latched)
        self.pub_info = self.create_publisher(WorldInfo, rc.WORLD_INFO, latched)
        self.pub_costs = self.create_publisher(CoverageCosts, rc.COSTS, rc.qos(self.num_steps + 1, latched=True))
        self.pub_pose = [None if i in self.external else
                         self.create_publisher(PoseStamped, rc.robot_topic(i, "pose"), latched) for i in range(n)]
        # Best effort matches a driver's reliable or best-effort (sensor-data) pose publisher alike.
        self.sub_ext = [self.create_subscription(PoseStamped, rc.robot_topic(i, "pose"),
                                                 rc.guard(self, lambda msg, i=i: self._on_external_pose(i, msg)),
                                                 rc.sensor_qos())
                        for i in self.external]
        self.pub_obs = [self.create_publisher(FieldObservation, rc.robot_topic(i, "observation"), latched)
                        for i in range(n)]
        cmd_type = TwistStamped if cmd_vel_type == "twist_stamped" else Twist
        self.sub_cmd = [self.create_subscription(cmd_type, rc.robot_topic(i, "cmd_vel"),
                                                 rc.guard(self, lambda msg, i=i: self._on_cmd(i, msg)), rc.qos(10))
                        for i in range(n)]
        self.ready_robots: set[int] = set()
        self.create_subscription(RobotStatus, rc.STATUS, rc.guard(self, self._on_status), rc.qos(n + 8, latched=True))
        self._latest_cmd = np.zeros((n, 2))
        self.started = False
        self.t_created = time.monotonic()
        self.step_wall: list[float] = []
        self._publish_info()
        self.create_timer(0.05, rc.guard(self, self._on_timer), clock=rc.steady_clock())
        if not lockstep:
            if not rate_hz or rate_hz <= 0:
                raise ValueError(f"real-time mode needs rate_hz > 0, got {rate_hz!r}")
            self.create_timer(1.0 / rate_hz, rc.guard(self, self._realtime_step), clock=rc.steady_clock())
        elif self.min_step_s:
            # Polls a step that is complete but early, at a quarter period (steps land within 25% of it).
            self.create_timer(self.min_step_s / 4, rc.guard(self, self._maybe_advance), clock=rc.steady_clock())

    # -- start-up ---------------------------------------------------------------------------------
    def _publish_info(self):
        m = WorldInfo(seed=self.cfg.episode.seed, formulation=self.cfg.dual.formulation, num_robots=self.n,
                      num_fields=int(self.world.fields.shape[0]), size_m=self.cfg.world.size_m,
                      resolution_m_per_px=self.cfg.world.resolution_m_per_px,
                      comm_radius_m=self.cfg.comm.comm_radius_m, dt_s=self.cfg.dynamics.dt_s,
                      cost_ref_m2=self.cost_ref,
                      thresholds=[] if self.setup.thresholds is None else self.setup.thresholds.tolist())
        m.header.stamp = self.get_clock().now().to_msg()
        self.pub_info.publish(m)

    def _on_status(self, msg: RobotStatus):
        if msg.ready and 0 <= msg.robot_id < self.n:
            i = int(msg.robot_id)
            self.ready_robots.add(i)
            if self.started and not self.book.live[i] and self._external_fresh(i):
                # A robot process restarted: live again from the next step (its maps start empty).
                self.book.revive(i)
                self.get_logger().warning(f"robot {i} is back (ready again); live from step {self.step + 1}")

    def _external_fresh(self, i: int) -> bool:
        if i not in self.external:
            return True
        return i in self.external_pose and time.monotonic() - self.external_pose[i][1] <= self.external_timeout_s

    def _on_external_pose(self, i: int, msg: PoseStamped):
        x, y = msg.pose.position.x, msg.pose.position.y
        if not (np.isfinite(x) and np.isfinite(y)):
            self._bad_command(i, "non_finite_pose", f"pose ({x}, {y})")
            return
        size = self.cfg.world.size_m
        if not (0.0 <= x <= size and 0.0 <= y <= size):
            self._bad_command(i, "pose_outside_world", f"pose ({x}, {y}) m clipped into [0, {size}] m")
        p = np.clip(np.array([x, y], np.float64), 0.0, size)
        self.external_pose[i] = (p, time.monotonic())

    def _bad_command(self, robot: int, kind: str, detail: str):
        key = f"{rc.ns(robot)}:{kind}"
        self.bad_commands[key] = self.bad_commands.get(key, 0) + 1
        if self.bad_commands[key] == 1:
            self.get_logger().error(f"{rc.ns(robot)}: {kind}: {detail} (further ones counted, not logged)")

    def _matched(self) -> bool:
        return (all(s.get_publisher_count() >= 1 for s in self.sub_cmd)
                and all(p.get_subscription_count() >= 1 for p in self.pub_pose + self.pub_obs if p is not None)
                and all(i in self.external_pose for i in self.external)
                and self.pub_tick.get_subscription_count() >= self.n)

    def _on_timer(self):
        now = time.monotonic()
        if not self.started:
            if len(self.ready_robots) == self.n and self._matched():
                self.started = True
                self.discovery_s = now - self.t_created
                self.get_logger().info(f"all {self.n} robots ready after {self.discovery_s:.2f} s; starting")
                self._publish_state()
            return
        for i in self.external:
            if self.book.live[i] and not self.finished_episode and not self._external_fresh(i):
                self.book.kill(i, self.step)
                self.get_logger().warning(f"external robot {i}: no pose for {self.external_timeout_s} s; marked dead "
                                          f"at step {self.step}")
                if self.lockstep_mode:
                    self._maybe_advance()
        if self.lockstep_mode and not self.finished_episode:
            dead = self.book.expire(now)
            if dead:
                self.get_logger().warning(f"step {self.step}: no command from robots {dead} within the timeout; "
                                          f"marked dead (scored over {int(self.book.live.sum())} live robots)")
                self._maybe_advance()

    # -- stepping ---------------------------------------------------------------------------------
    @property
    def finished_episode(self) -> bool:
        return self.step >= self.num_steps

    def _publish_state(self):
        """Publish the state at self.step; open the step for commands unless it is the last."""
        t, cfg = self.step, self.cfg
        self.book.admit_revived(t)           # live in this step's tick, observations and scores
        for i in self.external:           # a real robot is where its driver says it is
            if i in self.external_pose:
                self.positions[i] = self.external_pose[i][0]
        sec, nsec = stamp_of_step(t, cfg.dynamics.dt_s)
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = sec, nsec
        self.pub_clock.publish(clock)
        live = self.book.live
        tick = StepTick(step=t, num_steps=self.num_steps, live=[int(i) for i in np.flatnonzero(live)],
                        lockstep=self.lockstep_mode)
        tick.header.stamp = clock.clock
        self.pub_tick.publish(tick)
        res, size = cfg.world.resolution_m_per_px, cfg.world.size_px
        pixels = position_to_pixel(self.positions, res, size)
        # Poses first (small): robots start the beacon round on tick + pose while observations go out.
        for i in range(self.n):
            if self.pub_pose[i] is None:
                continue
            p = PoseStamped()
            p.header.stamp, p.header.frame_id = clock.clock, "world"
            p.pose.position.x, p.pose.position.y = float(self.positions[i, 0]), float(self.positions[i, 1])
            p.pose.orientation.w = 1.0
            self.pub_pose[i].publish(p)
        for i in np.flatnonzero(live):
            obs = sense(self.world.fields, pixels[i], cfg.sensing.sensor_window_px)
            m = FieldObservation(robot=rc.ns(i), step=t, origin_col_px=obs.origin_col_px,
                                 origin_row_px=obs.origin_row_px, resolution_m_per_px=res,
                                 width_px=obs.values.shape[2], height_px=obs.values.shape[1],
                                 num_fields=obs.values.shape[0])
            m.values = array.array("f", obs.values.tobytes())      # C copy: a numpy array is checked per element
            m.inside_world = obs.inside_world.astype(np.uint8).ravel().tobytes()
            m.header.stamp, m.header.frame_id = clock.clock, "world"
            self.pub_obs[i].publish(m)
        raw, _, _ = self.world.score(self.positions, live)
        costs = raw / self.cost_ref
        c = CoverageCosts(step=t, costs=costs.tolist(), max_cost=float(costs.max()), live_robots=int(live.sum()),
                          positions_m=self.positions.ravel().tolist(), live=[int(i) for i in np.flatnonzero(live)])
        c.header.stamp = clock.clock
        self.step_wall.append(time.monotonic())
        if self.finished_episode:      # written before the last row goes out, so the launcher finds it
            self._write_summary()
        self.pub_costs.publish(c)
        if self.finished_episode:
            self.get_logger().info(f"episode done: {t} steps")
        elif self.lockstep_mode:
            self.book.begin(t, time.monotonic())

    def _on_cmd(self, robot: int, msg):
        if isinstance(msg, TwistStamped):
            v = (msg.twist.linear.x, msg.twist.linear.y)
            try:
                step = step_from_stamp(msg.header.stamp.sec, msg.header.stamp.nanosec, self.cfg.dynamics.dt_s)
            except LockstepError as exc:
                self._bad_command(robot, "bad_stamp", str(exc))
                return
        else:   # plain Twist carries no step: in lockstep it answers the open step
            v, step = (msg.linear.x, msg.linear.y), self.step
        v = np.asarray(v, np.float64)
        if not np.isfinite(v).all():
            self._bad_command(robot, "non_finite_velocity", f"cmd_vel {v.tolist()} rejected")
            return
        if np.hypot(*v) > self.cfg.dynamics.max_speed_m_per_s * MAX_COMMAND_SPEED_FACTOR:
            self._bad_command(robot, "over_speed", f"cmd_vel speed {np.hypot(*v):.6g} m/s clipped to "
                              f"{self.cfg.dynamics.max_speed_m_per_s} m/s")      # integrate() clips it
        if not self.lockstep_mode:
            if self.book.live[robot]:
                self._latest_cmd[robot] = v
            return
        if not self.started or self.finished_episode:
            return
        try:
            self.book.report(robot, step, v)
        except LockstepError as exc:
            self._bad_command(robot, "rejected", str(exc))
            return
        self._maybe_advance()

    def _maybe_advance(self):
        if not self.started or self.finished_episode or not self.book.complete():
            return
        if self.min_step_s and time.monotonic() - self.step_wall[-1] < self.min_step_s:
            return                                   # complete but early: the cap timer steps it
        self.positions = integrate(self.positions, self.book.velocities(), self.cfg)
        self.step += 1
        self._publish_state()

    def _realtime_step(self):
        if not self.started or self.finished_episode:
            return
        self.positions = integrate(self.positions, self._latest_cmd, self.cfg)
        self.step += 1
        self._publish_state()

    def _write_summary(self):
        if self.run_dir is None:
            return
        wall = np.diff(self.step_wall)
        # The world's own rate over steps 1..S (step 0 carries start-up work), as the launcher's rows.
        span = self.step_wall[-1] - self.step_wall[1] if len(self.step_wall) > 2 else 0.0
        summary = {"num_steps": self.step, "discovery_s": getattr(self, "discovery_s", None),
                   "episode_wall_s": float(self.step_wall[-1] - self.step_wall[0]) if len(self.step_wall) > 1 else 0.0,
                   "steps_per_s": (len(self.step_wall) - 2) / span if span > 0 else None,
                   "step_wall_median_s": float(np.median(wall)) if len(wall) else None,
                   "step_wall_min_s": float(wall.min()) if len(wall) else None,
                   "dead": {str(k): v for k, v in self.book.died.items()}, "late_commands": self.book.late,
                   "revived": {str(k): v for k, v in self.book.revived.items()}, "external": self.external,
                   "bad_commands": self.bad_commands,
                   "cost_ref_m2": self.cost_ref}
        path = Path(self.run_dir) / "world_sim_summary.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(summary, indent=2))
        tmp.replace(path)                      # readers never see half a file


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True, help="resolved TOML config of the run")
    ap.add_argument("--run-dir", default=None, help="run folder for the summary")
    ap.add_argument("--realtime", action="store_true", help="fixed-rate stepping instead of lockstep")
    ap.add_argument("--rate-hz", type=float, default=None, help="real-time step rate (default 1/dt)")
    ap.add_argument("--max-rate-hz", type=float, default=None,
                    help="lockstep: step no faster than this (default: as fast as the robots answer)")
    ap.add_argument("--cmd-vel-type", default="twist_stamped", choices=("twist_stamped", "twist"))
    ap.add_argument("--step-timeout-s", type=float, default=20.0)
    ap.add_argument("--first-step-timeout-s", type=float, default=120.0)
    ap.add_argument("--external", default="", help="comma-separated robot indices whose pose comes from their "
                                                    "own driver on /<ns>/pose (real robots); not integrated here")
    ap.add_argument("--external-timeout-s", type=float, default=2.0,
                    help="an external robot whose driver sends no pose this long is marked dead")
    return ap


def parse_indices(text: str, name: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ValueError(f"{name} must be comma-separated robot indices, got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    args, ros_args = build_parser().parse_known_args(argv)
    cfg = load_config(args.config)
    rate = args.rate_hz or 1.0 / cfg.dynamics.dt_s
    return rc.run_node(lambda: WorldSimNode(cfg, Path(args.run_dir) if args.run_dir else None,
                                            lockstep=not args.realtime, cmd_vel_type=args.cmd_vel_type,
                                            step_timeout_s=args.step_timeout_s,
                                            first_step_timeout_s=args.first_step_timeout_s, rate_hz=rate,
                                            external=parse_indices(args.external, "--external"),
                                            external_timeout_s=args.external_timeout_s,
                                            max_rate_hz=args.max_rate_hz),
                       ros_args)


if __name__ == "__main__":
    rc.exit_process(main())
