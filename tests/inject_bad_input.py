"""Bad-input injector for the stack tests: publishes malformed, spoofed and out-of-range messages on a
running swarm's topics until killed.  Run in the swarm's ROS_DOMAIN_ID.

    python tests/inject_bad_input.py --robots 6 --cmd-robot 0 --features 32 --size-m 256
"""
from __future__ import annotations

import argparse
import array
import math
import signal
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", type=int, required=True, help="bad packets go on every robot's GNN topic")
    ap.add_argument("--cmd-robot", type=int, required=True, help="robot whose cmd_vel gets NaN / absurd commands")
    ap.add_argument("--features", type=int, required=True, help="the correct width of a layer-0 packet")
    ap.add_argument("--size-m", type=float, required=True)
    ap.add_argument("--gnn-depth", type=int, default=32)
    args = ap.parse_args()

    import rclpy
    from geometry_msgs.msg import TwistStamped
    from coverage_interfaces.msg import Beacon, GnnPacket, StepTick
    from world_sim import ros_common as rc

    stop = rc.StopFlag()
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    rc.set_parent_death_signal()
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node("bad_input_injector")
    # A robot hears /<peer>/gnn only while the peer is in range: inject on every robot's topic.
    gnn = {i: node.create_publisher(GnnPacket, rc.robot_topic(i, "gnn"), rc.qos(args.gnn_depth, latched=True))
           for i in range(args.robots)}
    beacon = node.create_publisher(Beacon, rc.BEACON, rc.qos(8, latched=True))
    cmd = node.create_publisher(TwistStamped, rc.robot_topic(args.cmd_robot, "cmd_vel"), rc.qos(10))
    mid = args.size_m / 2
    far_future = 1_000_000

    def packet(sender, step=1, n=args.features, value=0.5, x=mid, y=mid):
        m = GnnPacket(sender=sender, step=step, mode=GnnPacket.MODE_EXACT, layer=0, hop=0, sender_degree=1,
                      sender_x_m=x, sender_y_m=y)
        m.features = array.array("f", [value] * n)
        return m

    def bad_packets(i):
        me = rc.ns(i)
        return [packet(me, n=args.features + 3),           # wrong feature length
                packet(me, value=math.nan),                # NaN
                packet(me, value=math.inf),                # Inf
                packet("robot_99"),                        # spoofed: the sender does not match the topic
                packet(me, step=far_future),               # far future
                packet(me, x=-1e6)]                        # position outside the world

    bad_beacons = [Beacon(sender="robot_99", robot_id=99, step=1, x_m=mid, y_m=mid),     # unknown sender
                   Beacon(sender="robot_5", robot_id=1, step=1, x_m=mid, y_m=mid),       # spoofed
                   Beacon(sender="robot_1", robot_id=1, step=1, x_m=math.nan, y_m=mid)]  # NaN

    def bad_cmds():
        for vx in (math.nan, 1e9):                 # NaN: rejected; absurd speed: clipped (stale stamp)
            c = TwistStamped()
            c.header.stamp.sec = 0
            c.twist.linear.x = vx
            yield c

    world_step = [0]
    node.create_subscription(StepTick, rc.TICK, lambda m: world_step.__setitem__(0, int(m.step)),
                             rc.qos(1, latched=True))

    def burst():
        for i, pub in gnn.items():
            for m in bad_packets(i):
                pub.publish(m)
            if world_step[0] >= 2:      # every robot has finished step t - 1 once tick t is out
                pub.publish(packet(rc.ns(i), step=world_step[0] - 2))      # a step from the past
        for b in bad_beacons:
            beacon.publish(b)
        for c in bad_cmds():
            cmd.publish(c)

    node.create_timer(0.1, burst)
    print("injector: ready", flush=True)
    from rclpy.executors import SingleThreadedExecutor
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    try:
        while not stop:
            ex.spin_once(timeout_sec=0.1)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
