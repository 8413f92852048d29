"""standin_node: a stand-in "real robot" on the standard topics, for the real-robot swap.

What a real robot's driver does, and the contract world_sim expects of one (docs/ros_stack.md,
"Real robots"): it takes /<ns>/cmd_vel (geometry_msgs/TwistStamped, or Twist with --cmd-vel-type
twist; linear.x/y in m/s, world frame), moves on its own clock, and publishes /<ns>/pose
(geometry_msgs/PoseStamped, frame "world", metres, stamped with its own clock) at --rate-hz.
It applies commands after --latency-s, adds --pose-noise-m of noise to the reported position, and
stops when no command came for --cmd-timeout-s.  world_sim, started with --external <i>, does not
integrate this robot; it reads this pose, and marks the robot dead when the pose stops coming.

    python -m world_sim.standin_node --config run/config.toml --robot 2 --latency-s 0.05 --pose-noise-m 0.1
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from rclpy.node import Node

from geometry_msgs.msg import PoseStamped, Twist, TwistStamped

from . import ros_common as rc
from .config import Config, load_config
from .standin import StandinRobot


class StandinNode(Node):
    def __init__(self, cfg: Config, robot: int, start_m: np.ndarray, rate_hz: float = 20.0,
                 latency_s: float = 0.0, pose_noise_m: float = 0.0, cmd_timeout_s: float = 1.0,
                 cmd_vel_type: str = "twist_stamped", seed: int = 0):
        super().__init__("standin_driver", namespace=rc.ns(robot))
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        if cmd_vel_type not in ("twist_stamped", "twist"):
            raise ValueError(f"cmd_vel_type must be 'twist_stamped' or 'twist', got {cmd_vel_type!r}")
        self.finished, self.fatal, self.exit_code = False, None, 0
        self.robot = StandinRobot(start_m, cfg.dynamics.max_speed_m_per_s, cfg.world.size_m, latency_s,
                                  pose_noise_m, cmd_timeout_s, seed)
        self.commands = self.rejected = 0
        cmd_type = TwistStamped if cmd_vel_type == "twist_stamped" else Twist
        self.create_subscription(cmd_type, rc.robot_topic(robot, "cmd_vel"), rc.guard(self, self._on_cmd), rc.qos(10))
        self.pub = self.create_publisher(PoseStamped, rc.robot_topic(robot, "pose"), rc.qos(5))
        self.create_timer(1.0 / rate_hz, rc.guard(self, self._on_timer), clock=rc.steady_clock())
        self.get_logger().info(f"stand-in robot {robot} at {np.round(self.robot.position_m, 3).tolist()} m: "
                               f"latency {latency_s} s, pose noise {pose_noise_m} m, command timeout "
                               f"{cmd_timeout_s} s, {rate_hz} Hz")

    def _on_cmd(self, msg):
        t = msg.twist if isinstance(msg, TwistStamped) else msg
        try:
            self.robot.command([t.linear.x, t.linear.y], time.monotonic())
            self.commands += 1
        except ValueError as exc:
            self.rejected += 1
            if self.rejected == 1:
                self.get_logger().error(f"rejected cmd_vel: {exc} (further ones counted)")

    def _on_timer(self):
        self.robot.advance(time.monotonic())
        p = self.robot.measured_position()
        m = PoseStamped()
        m.header.stamp = self.get_clock().now().to_msg()       # its own clock, not the simulation's
        m.header.frame_id = "world"
        m.pose.position.x, m.pose.position.y = float(p[0]), float(p[1])
        m.pose.orientation.w = 1.0
        self.pub.publish(m)

    def close(self):
        self.get_logger().info(f"{self.commands} commands, {self.rejected} rejected, "
                               f"{self.robot.stopped_by_timeout} stops on command timeout")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True, help="resolved TOML config of the run")
    ap.add_argument("--robot", type=int, required=True, help="robot index i (namespace robot_<i>)")
    ap.add_argument("--rate-hz", type=float, default=20.0, help="pose publishing and integration rate")
    ap.add_argument("--latency-s", type=float, default=0.0)
    ap.add_argument("--pose-noise-m", type=float, default=0.0)
    ap.add_argument("--cmd-timeout-s", type=float, default=1.0)
    ap.add_argument("--cmd-vel-type", default="twist_stamped", choices=("twist_stamped", "twist"))
    ap.add_argument("--seed", type=int, default=0, help="pose noise seed")
    args, ros_args = ap.parse_known_args(argv)
    cfg = load_config(args.config)
    if not 0 <= args.robot < cfg.robots.num_robots:
        raise SystemExit(f"--robot must be in 0..{cfg.robots.num_robots - 1}, got {args.robot}")
    from .scenario import EpisodeSetup
    start = EpisodeSetup.make(cfg).start_m[args.robot]     # where the episode places this robot
    return rc.run_node(lambda: StandinNode(cfg, args.robot, start, args.rate_hz, args.latency_s, args.pose_noise_m,
                                           args.cmd_timeout_s, args.cmd_vel_type, args.seed), ros_args)


def entry() -> None:
    """Console entry point: the node, then ``os._exit`` (ros_common.exit_process), as under ``python -m``."""
    rc.exit_process(main())


if __name__ == "__main__":
    entry()
