"""A participant on a recorded run's domain that tests the bag recorder with what an untrusted bus
may carry, each latched (a reader that matches later still gets it):

- /robot_0/observation: one FieldObservation of 2^18 floats (1 MiB), another run's id: too large to record;
- /coverage/costs: one well-formed CoverageCosts of another run: recorded (raw bytes), then dropped
  as foreign_run by the recorder and by the replay alike;
- /coverage/dual_weights as std_msgs/String: a foreign type on one of our topics (never delivered);
- /intruder/chatter (std_msgs/String): a topic of no node of the run (not recorded).

    python tests/bag_intruder.py        # in the run's domain; prints "intruder: ready", stops on SIGTERM

Once its costs writer has matched the dual coordinator, the recorder and the bag recorder it prints
"intruder: matched": from then on each of them holds the forged costs (latched), so the test can ask
both the recorder and the replay to have dropped it.
"""
from __future__ import annotations

import array
import signal
import time

FOREIGN_RUN = 12345
OBS_FLOATS = 2 ** 18


def main() -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String
    from coverage_interfaces.msg import CoverageCosts, FieldObservation
    from world_sim import ros_common as rc

    stop = rc.StopFlag()
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    rc.set_parent_death_signal()
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node("bag_intruder")
    q = rc.qos(4, latched=True)
    obs = FieldObservation(run_id=FOREIGN_RUN, robot="robot_0", step=0, width_px=512, height_px=512, num_fields=1)
    obs.values = array.array("f", bytes(4 * OBS_FLOATS))
    costs = CoverageCosts(run_id=FOREIGN_RUN, step=1, costs=[0.5], max_cost=0.5, live_robots=1,
                          positions_m=[1.0, 1.0], live=[0])
    pubs = [(node.create_publisher(FieldObservation, rc.robot_topic(0, "observation"), q), obs),
            (node.create_publisher(CoverageCosts, rc.COSTS, q), costs),
            (node.create_publisher(String, rc.DUAL, q), String(data="not a DualWeights")),
            (node.create_publisher(String, "/intruder/chatter", q), String(data="hello"))]
    for pub, msg in pubs:
        pub.publish(msg)
    print("intruder: ready", flush=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    costs_pub, matched = pubs[1][0], False
    while not stop:
        executor.spin_once(timeout_sec=0.1)
        time.sleep(0.05)
        if not matched:
            readers = {i.node_name for i in node.get_subscriptions_info_by_topic(rc.COSTS)}
            if {"dual_coordinator", "recorder", "bag_recorder"} <= readers and costs_pub.get_subscription_count() >= 3:
                matched = True
                print("intruder: matched", flush=True)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    rc.exit_process(0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
