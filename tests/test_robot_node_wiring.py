"""robot_node.node carries out the core's subscription effects on real rclpy subscriptions (in a
subprocess: rclpy.init once per process)."""
import subprocess
import sys

from scripts import ros_env
from tests.stack_helpers import REPO

PROBE = r"""
import rclpy
from robot_node import core as rcore
from robot_node.node import RobotNode
from world_sim.config import load_config

rclpy.init(args=["probe"])
node = RobotNode(load_config(None, {"runtime.node_services": False}), 0)
try:
    node._apply([rcore.BeaconCells(frozenset({0, 1})), rcore.Subscribe(3), rcore.Subscribe(4)])
    before_cells, before_peers = dict(node.beacon_subs), dict(node.peer_subs)
    topic_1 = node.beacon_subs[1].topic_name
    count = len(list(node.subscriptions))
    node._apply([rcore.RenewSubscriptions(cells=frozenset({1, 7}), peers=frozenset({3, 5}))])
    assert set(node.beacon_subs) == {0, 1} and set(node.peer_subs) == {3, 4}, (node.beacon_subs, node.peer_subs)
    assert node.beacon_subs[0] is before_cells[0] and node.peer_subs[4] is before_peers[4]      # untouched
    assert node.beacon_subs[1] is not before_cells[1] and node.peer_subs[3] is not before_peers[3]  # new readers
    assert node.beacon_subs[1].topic_name == topic_1 == node.core.grid.topic(1)
    assert node.peer_subs[3].topic_name == "/robot_3/gnn"
    assert node.peer_subs[3].raw and node.peer_subs[4].raw        # the lean path's raw packets, kept
    assert len(list(node.subscriptions)) == count                  # the old ones destroyed, none leaked
    print("renewed", flush=True)
finally:
    node.destroy_node()
    rclpy.try_shutdown()
"""


def test_renew_subscriptions_replaces_exactly_the_named_readers():
    with ros_env.free_domain_id() as domain:
        r = subprocess.run([sys.executable, "-c", PROBE], env=ros_env.ros_environment(domain), cwd=REPO,
                           capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "renewed" in r.stdout, r.stdout + r.stderr


def test_a_guarded_callback_after_a_stop_signal_ends_the_spin():
    """run_node spins the executor's own loop until ``node.spin_done``; a stop signal's handler only sets
    ``node.stop_flag`` (it runs with the next callback), and that callback's guard ends the spin, so the
    loop need not return every half second to look at the flag."""
    from rclpy.task import Future
    from world_sim import ros_common as rc

    class Node:
        pass
    node = Node()
    node.stop_flag, node.spin_done = rc.StopFlag(), Future()
    tick = rc.guard(node, lambda: None)
    tick()
    assert not node.spin_done.done()
    node.stop_flag(15, None)                   # SIGTERM
    tick()
    assert node.spin_done.done() and node.stop_flag.reason == "SIGTERM"
