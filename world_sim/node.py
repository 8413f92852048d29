"""world_sim: the ROS 2 node that owns the ground truth (fields, robot positions) and steps the world.

Thin wiring of ``sim_core.SimCore`` (start-up, lockstep / real-time stepping, external robots,
revival, input validation), whose step is ``stepper.WorldStepper``, the in-process ``Episode``'s own.

Per step t it publishes, in this order: /clock (t * dt), /world/tick (step, live robots),
/<ns>/pose (PoseStamped, frame "world", metres), /<ns>/observation (FieldObservation), then
/coverage/costs (CoverageCosts, J_m / J_ref over the live robots); at most runtime.viz_rate_hz the
latched /viz topics for RViz and Foxglove (``viz_publisher.py``).  It takes /<ns>/cmd_vel
(TwistStamped whose stamp is the simulation time of the step the command answers; plain Twist
with runtime.cmd_vel_type = twist), /swarm/status, and for external robots /<ns>/pose.
Every coverage message it publishes carries the run id (runtime.run_id; a random one when 0, i.e.
started by hand), announced in the latched /world/info.  world_sim_summary.json in ``run_dir`` is
rewritten (atomically) each step and at exit, so a killed run leaves a truthful one.

    python -m world_sim.node [--config run/config.toml] --ros-args --params-file world_sim.yaml
"""
from __future__ import annotations

import array
import secrets
import time
from pathlib import Path

import numpy as np
from rclpy.node import Node

from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from rosgraph_msgs.msg import Clock
from coverage_interfaces.msg import CoverageCosts, FieldObservation, RobotStatus, StepTick, WorldInfo

from . import ros_common as rc
from .atomic_file import write_json_atomic
from .lockstep import stamp_of_step
from .effects import LogLine
from .sim_core import Endpoints, SimCore, StepState

TIMER_S = 0.05                 # start-up, deadlines, held statuses
BAG_NODE = "bag_recorder"     # world_sim/bag.py NODE_NAME (that module loads rosbags)
# The node's own parameters (besides every config key): {name: (default, description)}.
OPTIONS = {"run_dir": ("", "run folder for world_sim_summary.json ('' = none)")}


class WorldSimNode(Node):
    def __init__(self, base):
        super().__init__("world_sim", **rc.node_kwargs(base))
        cfg = self.cfg = rc.declare_config(self, base)
        run_dir = rc.declare_options(self, OPTIONS)
        self.summary_path = Path(run_dir["run_dir"]) / "world_sim_summary.json" if run_dir["run_dir"] else None
        self.finished, self.fatal, self.exit_code = False, None, 0
        t0 = time.monotonic()
        rt = cfg.runtime
        self.core = core = SimCore(cfg, rt.run_id or (secrets.randbits(63) | 1), t0)
        n, m = cfg.robots.num_robots, core.world.world.fields.shape[0]
        self.get_logger().info(f"environment ready in {time.monotonic() - t0:.2f} s: N={n}, M={m}, "
                               f"J_ref={core.world.cost_ref:.6g} m^2, run id {core.run_id}")
        latched = rc.qos(1, latched=True)
        self.pub_clock = self.create_publisher(Clock, rc.CLOCK, 10)
        self.pub_tick = self.create_publisher(StepTick, rc.TICK, latched)
        self.pub_info = self.create_publisher(WorldInfo, rc.WORLD_INFO, latched)
        self.pub_costs = self.create_publisher(CoverageCosts, rc.COSTS,
                                               rc.qos(cfg.episode.num_steps + 1, latched=True))
        self.pub_pose = [None if i in core.external else
                         self.create_publisher(PoseStamped, rc.robot_topic(i, "pose"), latched) for i in range(n)]
        # Best effort matches a driver's reliable or best-effort (sensor-data) pose publisher alike.
        for i in core.external:
            self.create_subscription(PoseStamped, rc.robot_topic(i, "pose"),
                                     self._wire(lambda msg, i=i: core.on_external_pose(i, msg, time.monotonic())),
                                     rc.sensor_qos())
        self.pub_obs = [self.create_publisher(FieldObservation, rc.robot_topic(i, "observation"), latched)
                        for i in range(n)]
        cmd_type = TwistStamped if rt.cmd_vel_type == "twist_stamped" else Twist
        self.sub_cmd = [self.create_subscription(cmd_type, rc.robot_topic(i, "cmd_vel"),
                                                 self._wire(lambda msg, i=i: core.on_command(i, msg, time.monotonic())),
                                                 rc.qos(rc.INPUT_DEPTH))
                        for i in range(n)]
        self.create_subscription(RobotStatus, rc.STATUS, self._wire(self._on_status), rc.input_qos(2 * n + 16))
        self.info = WorldInfo(run_id=core.run_id, seed=cfg.episode.seed, formulation=cfg.dual.formulation,
                              num_robots=n, num_fields=int(m), size_m=cfg.world.size_m,
                              resolution_m_per_px=cfg.world.resolution_m_per_px,
                              comm_radius_m=cfg.comm.comm_radius_m, dt_s=cfg.dynamics.dt_s,
                              cost_ref_m2=core.world.cost_ref,
                              thresholds=[] if core.setup.thresholds is None else core.setup.thresholds.tolist())
        self.info.header.stamp = self.get_clock().now().to_msg()
        self.pub_info.publish(self.info)
        # The rate cap polls a complete but early step at a quarter period (steps land within 25% of it).
        period = min(TIMER_S, core.min_step_s / 4) if core.min_step_s else TIMER_S
        self.create_timer(period, self._wire(self._on_timer), clock=rc.steady_clock())
        if not rt.lockstep:
            self.create_timer(1.0 / rt.rate_hz, self._wire(lambda: core.on_rate_timer(time.monotonic())),
                              clock=rc.steady_clock())
        self.viz = None
        if rt.viz_rate_hz > 0:
            from .viz_publisher import VizPublisher
            self.viz = VizPublisher(self, cfg, core.setup.world.fields, core.rules, core.rejections, self._wire)

    # -- wiring --------------------------------------------------------------------------------------
    def _wire(self, fn):
        """A callback whose core effects are carried out; an exception ends the node (rc.guard)."""
        def call(*args):
            self._apply(fn(*args))
        return rc.guard(self, call)

    def _apply(self, effects: list) -> None:
        for e in effects or ():
            if isinstance(e, LogLine):
                e.emit(self.get_logger())
            elif isinstance(e, StepState):
                self._publish(e)

    def _own_publisher_check(self):
        """``has_own_publisher(i)``: whether robot i has a publisher on /swarm/status in its own namespace
        /robot_<i>.  The graph is read at the first question and reused for the rest of this callback,
        however many held statuses the timer re-checks."""
        namespaces = None

        def has_own_publisher(i: int) -> bool:
            nonlocal namespaces
            if namespaces is None:
                namespaces = {p.node_namespace for p in self.get_publishers_info_by_topic(rc.STATUS)}
            return f"/{rc.ns(i)}" in namespaces
        return has_own_publisher

    def _on_status(self, msg: RobotStatus):
        return self.core.on_status(msg, time.monotonic(), self._own_publisher_check())

    def _on_timer(self):
        core = self.core
        ends = None
        if not core.started:
            ends = Endpoints([s.get_publisher_count() for s in self.sub_cmd],
                             [p.get_subscription_count() for p in self.pub_pose if p is not None],
                             [p.get_subscription_count() for p in self.pub_obs], self.pub_tick.get_subscription_count(),
                             self.cfg.runtime.record and any(
                                 (i.node_namespace, i.node_name) == ("/", BAG_NODE)
                                 for i in self.get_subscriptions_info_by_topic(rc.TICK)),
                             self.pub_info.get_subscription_count())
        return core.on_timer(time.monotonic(), ends, self._own_publisher_check())

    # -- effects -------------------------------------------------------------------------------------
    def _publish(self, s: StepState) -> None:
        cfg, rid = self.cfg, self.core.run_id
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = stamp_of_step(s.step, cfg.dynamics.dt_s)
        self.pub_clock.publish(clock)
        live = [int(i) for i in np.flatnonzero(s.live)]
        tick = StepTick(run_id=rid, step=s.step, num_steps=cfg.episode.num_steps, live=live,
                        lockstep=cfg.runtime.lockstep, cells=s.cells)
        tick.header.stamp = clock.clock
        self.pub_tick.publish(tick)
        # Poses first (small): robots start the beacon round on tick + pose while observations go out.
        for i, pub in enumerate(self.pub_pose):
            if pub is None:
                continue
            p = PoseStamped()
            p.header.stamp, p.header.frame_id = clock.clock, "world"
            p.pose.position.x, p.pose.position.y = float(s.positions_m[i, 0]), float(s.positions_m[i, 1])
            p.pose.orientation.w = 1.0
            pub.publish(p)
        res = cfg.world.resolution_m_per_px
        for i, obs in s.observations:
            o = FieldObservation(run_id=rid, robot=rc.ns(i), step=s.step, origin_col_px=obs.origin_col_px,
                                 origin_row_px=obs.origin_row_px, resolution_m_per_px=res,
                                 width_px=obs.values.shape[2], height_px=obs.values.shape[1],
                                 num_fields=obs.values.shape[0])
            o.values = array.array("f", obs.values.tobytes())      # C copy: a numpy array is checked per element
            o.inside_world = obs.inside_world.astype(np.uint8).ravel().tobytes()
            o.header.stamp, o.header.frame_id = clock.clock, "world"
            self.pub_obs[i].publish(o)
        c = CoverageCosts(run_id=rid, step=s.step, costs=s.costs.tolist(), max_cost=float(s.costs.max()),
                          live_robots=len(live), positions_m=s.positions_m.ravel().tolist(), live=live)
        c.header.stamp = clock.clock
        self.write_summary()           # before the row goes out: the launcher finds it with the last row
        self.pub_costs.publish(c)
        if self.viz is not None:
            self.viz.on_state(s)
        if s.last:
            self.get_logger().info(f"episode done: {s.step} steps")

    def write_summary(self) -> None:
        if self.summary_path is not None:
            write_json_atomic(self.summary_path, self.core.summary())

    def close(self) -> None:
        """run_node calls this on the way out: the summary says where the run stopped."""
        self.write_summary()


main = rc.node_main(WorldSimNode, __doc__)


def entry() -> None:
    """Console entry point: the node, then ``os._exit`` (ros_common.exit_process), as under ``python -m``."""
    rc.exit_process(main())


if __name__ == "__main__":
    entry()
