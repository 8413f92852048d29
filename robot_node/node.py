"""robot_node: one robot of the swarm as its own ROS 2 process (namespace robot_<i>).

Thin wiring around ``robot_node.core.RobotCore`` (the robot's whole state and behaviour, pure and
unit-tested): every subscription callback hands its message to the core with ``time.monotonic()``,
and the node carries out the effects the core returns (publish the beacon, GNN packets, the
command and RobotStatus, stamped with the run id; create and destroy /<peer>/gnn subscriptions;
log; append the trace line).  A timer gives the core the time and the matched-endpoint counts.

Options are ROS parameters: every config key ``<section>.<key>`` (``runtime.*`` holds lockstep, the
timeouts, the GNN mode and loss, the cmd_vel type, the external robots and the run id) and the
node's own ``robot_id``, ``controller``, ``model_path``, ``run_dir``, ``trace_inputs``.  With a run
dir it appends one JSON line per step to <run_dir>/robot_<i>.trace.jsonl.

    python -m robot_node.node --config run/config.toml --ros-args -p robot_id:=3 -p controller:=dcvt
    python -m robot_node.node --ros-args --params-file run/params/robot_3.yaml
"""
from __future__ import annotations

import array
import json
import time
from pathlib import Path

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter

from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from coverage_interfaces.msg import (Beacon, DualWeights, FieldObservation, GnnPacket, RobotStatus, StepTick,
                                     WorldInfo)
from world_sim import ros_common as rc
from world_sim.lockstep import stamp_of_step
from world_sim.wire import FRAME_ID, PacketCodec

from . import core as rcore

OPTIONS = {"robot_id": (0, "robot index i (namespace robot_<i>)"),
           "controller": ("dcvt", "lpac or dcvt"),
           "model_path": ("", "LPAC model: a shipped variant or a checkpoint file ('' = the default variant)"),
           "run_dir": ("", "run folder for the per-step trace ('' = no trace)"),
           "trace_inputs": (False, "log the LPAC input image per step (tests)")}


class RobotNode(Node):
    def __init__(self, base_cfg, robot: int):
        # The namespace must be known before the node exists: main() reads robot_id from the arguments.
        super().__init__("robot_node", namespace=rc.ns(robot),
                         **rc.node_kwargs(base_cfg, [Parameter("use_sim_time", value=True)]))
        self.finished, self.fatal, self.exit_code = False, None, 0
        cfg = rc.declare_config(self, base_cfg)
        opts = rc.declare_options(self, OPTIONS)
        if opts["robot_id"] != robot:
            raise ValueError(f"robot_id parameter {opts['robot_id']} differs from the one read for the "
                             f"namespace ({robot})")
        self.cfg, self.id, self.ns = cfg, robot, rc.ns(robot)
        self.lean = cfg.runtime.packet_path == "lean"
        self.codec = PacketCodec(FRAME_ID, self.ns)          # lean: this robot's packets, serialised
        policy = None
        if opts["controller"] == "lpac":
            import torch
            torch.set_num_threads(1)
            from .lpac import LpacPolicy
            from .model_files import resolve_model
            policy = LpacPolicy.load(resolve_model(opts["model_path"]), cfg)
        else:
            from . import controllers  # noqa: F401 - imported now (torch with it), not in the first step
        self.core = rcore.RobotCore(cfg, robot, opts["controller"], policy, bool(opts["trace_inputs"]),
                                    now=time.monotonic())
        self.controller = opts["controller"]
        self.trace = None
        if opts["run_dir"]:
            # appended: a restarted robot continues the file (the launcher clears it per run)
            self.trace = open(Path(opts["run_dir"]) / f"{rc.ns(robot)}.trace.jsonl", "a")

        n, rt = cfg.robots.num_robots, cfg.runtime
        latched1, reader = rc.qos(1, latched=True), rc.input_qos()
        gnn_depth = 2 * cfg.model.gnn_layers * max(cfg.model.gnn_hops, 1) + 2
        self.gnn_qos, self.gnn_reader_qos = rc.qos(gnn_depth, latched=True), rc.input_qos(4 * gnn_depth)
        feed = self._feed
        self.sub_tick = self.create_subscription(StepTick, rc.TICK, feed(self.core.on_tick), reader)
        self.sub_info = self.create_subscription(WorldInfo, rc.WORLD_INFO, feed(self.core.on_world_info), reader)
        # A real robot's driver publishes volatile (often best-effort) poses; world_sim latches them.
        self.sub_pose = self.create_subscription(PoseStamped, rc.robot_topic(robot, "pose"), feed(self.core.on_pose),
                                                 rc.sensor_qos() if self.core.external_pose else reader)
        self.sub_obs = self.create_subscription(FieldObservation, rc.robot_topic(robot, "observation"),
                                                feed(self.core.on_observation), reader)
        self.sub_dual = self.create_subscription(DualWeights, rc.DUAL, feed(self.core.on_weights), reader)
        # cells: a cell writer keeps the episode's beacons, so a reader that matches late (the bag recorder,
        # a robot entering the block) misses none; old steps are ignored by the robots
        depth = 2 * n + 4 if self.core.grid is None else max(2 * n + 4, cfg.episode.num_steps + 1)
        self.beacon_qos, self.beacon_reader_qos = rc.qos(depth, latched=True), rc.input_qos(4 * n + 16)
        # beacon_mode all: one topic; cells: one per cell, subscribed as the core says (BeaconCells)
        self.beacon_subs: dict = {}          # cell (None: the one topic) -> Subscription
        self.beacon_pubs: dict = {}          # cell (None: the one topic) -> Publisher
        if self.core.grid is None:
            self._subscribe_beacons(None)
            self.beacon_pubs[None] = self.create_publisher(Beacon, rc.BEACON, self.beacon_qos)
        self.pub_gnn = self.create_publisher(GnnPacket, rc.robot_topic(robot, "gnn"), self.gnn_qos)
        self.stamped = rt.cmd_vel_type == "twist_stamped"
        self.pub_cmd = self.create_publisher(TwistStamped if self.stamped else Twist,
                                             rc.robot_topic(robot, "cmd_vel"), rc.qos(10))
        self.pub_status = self.create_publisher(RobotStatus, rc.STATUS, latched1)
        self.peer_subs: dict = {}            # peer -> Subscription of /<peer>/gnn
        self.timer = self.create_timer(self.core.timer_period_s, rc.guard(self, self._on_timer),
                                       clock=rc.steady_clock())

    # -- inputs: straight to the core ----------------------------------------------------------------
    def _feed(self, handler):
        return rc.guard(self, lambda msg: self._apply(handler(msg, time.monotonic())))

    def _on_packet(self, peer: int):
        return rc.guard(self, lambda msg: self._apply(self.core.on_packet(peer, msg, time.monotonic())))

    def _on_timer(self):
        self._apply(self.core.on_timer(time.monotonic(), self._discovery))
        period_ns = int(self.core.timer_period_s * 1e9)
        if self.timer.timer_period_ns != period_ns:                  # ready: from discovery polls to timeouts
            self.timer.timer_period_ns = period_ns

    def _discovery(self) -> rcore.Discovery:
        return rcore.Discovery(self.sub_tick.get_publisher_count(), self.sub_pose.get_publisher_count(),
                               self.sub_obs.get_publisher_count(), self.sub_dual.get_publisher_count(),
                               sum(b.get_publisher_count() for b in self.beacon_subs.values()),
                               self.pub_cmd.get_subscription_count(),
                               {j: s.get_publisher_count() for j, s in self.peer_subs.items()})

    # -- effects ---------------------------------------------------------------------------------------
    def _apply(self, effects: list) -> None:
        for fx in effects:
            if isinstance(fx, rcore.PublishPacket):
                self._publish_packet(fx.packet)
            elif isinstance(fx, rcore.PublishBeacon):
                b = Beacon(run_id=self.core.run_id, sender=rc.ns(self.id), robot_id=self.id, step=fx.step,
                           x_m=float(fx.position[0]), y_m=float(fx.position[1]))
                self._stamp(b.header, fx.step, "world")
                self._beacon_publisher(fx.cell).publish(b)
            elif isinstance(fx, rcore.BeaconCells):
                for cell in set(self.beacon_subs) - fx.cells:
                    self.destroy_subscription(self.beacon_subs.pop(cell))
                for cell in sorted(fx.cells - set(self.beacon_subs)):
                    self._subscribe_beacons(cell)
            elif isinstance(fx, rcore.RenewSubscriptions):
                for cell in fx.cells & set(self.beacon_subs):
                    self.destroy_subscription(self.beacon_subs.pop(cell))
                    self._subscribe_beacons(cell)
                for peer in fx.peers & set(self.peer_subs):
                    self.destroy_subscription(self.peer_subs.pop(peer))
                    self._subscribe_packets(peer)
            elif isinstance(fx, rcore.PublishCommand):
                self._publish_command(fx.step, fx.velocity)
            elif isinstance(fx, rcore.Subscribe):
                self._subscribe_packets(fx.peer)
            elif isinstance(fx, rcore.Unsubscribe):
                self.destroy_subscription(self.peer_subs.pop(fx.peer))
            elif isinstance(fx, rcore.AnnounceReady):
                msg = RobotStatus(run_id=self.core.run_id, robot=rc.ns(self.id), robot_id=self.id, ready=True,
                                  controller=self.controller)
                msg.header.stamp = self.get_clock().now().to_msg()
                self.pub_status.publish(msg)
            elif isinstance(fx, rcore.Log):
                fx.emit(self.get_logger())
            elif isinstance(fx, rcore.Trace):
                if self.trace is not None:
                    self.trace.write(json.dumps(fx.record) + "\n")
                    self.trace.flush()
            else:
                raise TypeError(f"unknown effect {fx!r}")

    def _subscribe_beacons(self, cell) -> None:
        topic = rc.BEACON if cell is None else self.core.grid.topic(cell)
        self.beacon_subs[cell] = self.create_subscription(Beacon, topic, self._feed(self.core.on_beacon),
                                                          self.beacon_reader_qos)

    def _subscribe_packets(self, peer: int) -> None:
        """lean: the callback gets the CDR bytes (the core decodes them)."""
        self.peer_subs[peer] = self.create_subscription(GnnPacket, rc.robot_topic(peer, "gnn"),
                                                        self._on_packet(peer), self.gnn_reader_qos, raw=self.lean)

    def _beacon_publisher(self, cell):
        """The writer of a cell's beacon topic, created the first time the robot is in that cell (kept:
        a robot that comes back needs no new discovery)."""
        if cell not in self.beacon_pubs:
            self.beacon_pubs[cell] = self.create_publisher(Beacon, self.core.grid.topic(cell), self.beacon_qos)
        return self.beacon_pubs[cell]

    def _stamp(self, header, step: int, frame: str) -> None:
        header.stamp.sec, header.stamp.nanosec = stamp_of_step(step, self.cfg.dynamics.dt_s)
        header.frame_id = frame

    def _publish_packet(self, pkt) -> None:
        if self.lean:       # the same GnnPacket on the wire, serialised without the message classes
            sec, nanosec = stamp_of_step(pkt.step, self.cfg.dynamics.dt_s)
            self.pub_gnn.publish(self.codec.encode(sec, nanosec, self.core.run_id, pkt.step, pkt.mode, pkt.layer,
                                                   pkt.hop, pkt.degree, float(pkt.position[0]),
                                                   float(pkt.position[1]), pkt.features))
            return
        m = GnnPacket(run_id=self.core.run_id, sender=self.ns, step=pkt.step, mode=pkt.mode, layer=pkt.layer,
                      hop=pkt.hop, sender_degree=pkt.degree, sender_x_m=float(pkt.position[0]),
                      sender_y_m=float(pkt.position[1]))
        m.features = array.array("f", np.ascontiguousarray(pkt.features, np.float32).tobytes())
        self._stamp(m.header, pkt.step, FRAME_ID)
        self.pub_gnn.publish(m)

    def _publish_command(self, step: int, v: np.ndarray) -> None:
        if self.stamped:      # the stamp is the simulation time of the step the command answers
            msg = TwistStamped()
            self._stamp(msg.header, step, rc.ns(self.id))
            msg.twist.linear.x, msg.twist.linear.y = float(v[0]), float(v[1])
        else:
            msg = Twist()
            msg.linear.x, msg.linear.y = float(v[0]), float(v[1])
        self.pub_cmd.publish(msg)

    def close(self):
        if self.trace is not None:
            self.trace.close()
            self.trace = None


def _robot_id(ros_args: list[str]) -> int:
    """robot_id from the ROS arguments (a params file, then -p robot_id:=i), needed for the namespace
    before the node exists; the node then declares it like every other option and checks they agree."""
    import yaml
    robot = 0
    for k, a in enumerate(ros_args[:-1]):
        nxt = ros_args[k + 1]
        if a == "--params-file":
            data = yaml.safe_load(Path(nxt).read_text()) or {}
            for section in data.values():
                robot = int((section or {}).get("ros__parameters", {}).get("robot_id", robot))
        elif a in ("-p", "--param") and nxt.startswith("robot_id:="):
            robot = int(nxt.split(":=", 1)[1])
    return robot


def main(argv: list[str] | None = None) -> int:
    base, ros_args = rc.base_config(argv, __doc__)
    return rc.run_node(lambda: RobotNode(base, _robot_id(ros_args)), ros_args)


def entry() -> None:
    """Console entry point: the node, then ``os._exit`` (ros_common.exit_process), as under ``python -m``."""
    rc.exit_process(main())


if __name__ == "__main__":
    entry()
