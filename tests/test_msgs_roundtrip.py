"""coverage_interfaces messages survive a real DDS round trip between two processes,
and scripts.ros_env builds the environment every ROS process of the project uses."""
import glob
import json
import os
import subprocess
import sys
import time

import pytest

from scripts import ros_env

GNN = dict(
    stamp=(12, 345), frame_id="world", sender="robot_3", step=41, layer=2, hop=1,
    sender_degree=5, sender_x_m=123.25, sender_y_m=-7.5,
    features=[0.5, -1.25, 3.0, 1e-3, 65504.0],  # float32-exact except 1e-3 (compared as f32)
)
DUAL = dict(
    valid_from_step=40, formulation="fair", lambdas=[0.2, 0.3, 0.5],
    slack=[0.0, -0.125, 1.0 / 3.0], update_index=7,
)

# Child: publishes both messages every 0.1 s until SIGTERM, then shuts down cleanly
# (its own handler, so DDS/SHM resources are released instead of killed mid-flight).
CHILD = r"""
import json, signal, sys
import rclpy
from rclpy.signals import SignalHandlerOptions
from coverage_interfaces.msg import GnnPacket, DualWeights
gnn, dual = json.loads(sys.argv[1]), json.loads(sys.argv[2])
stop = []
signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node("roundtrip_pub")
pg = node.create_publisher(GnnPacket, "gnn_packet", 10)
pd = node.create_publisher(DualWeights, "dual_weights", 10)
g = GnnPacket(sender=gnn["sender"], step=gnn["step"], layer=gnn["layer"], hop=gnn["hop"],
              sender_degree=gnn["sender_degree"], sender_x_m=gnn["sender_x_m"],
              sender_y_m=gnn["sender_y_m"], features=gnn["features"])
g.header.stamp.sec, g.header.stamp.nanosec = gnn["stamp"]
g.header.frame_id = gnn["frame_id"]
d = DualWeights(**dual)
print("ready", flush=True)
while not stop:
    pg.publish(g)
    pd.publish(d)
    rclpy.spin_once(node, timeout_sec=0.1)
node.destroy_node()
rclpy.shutdown()
"""


def _shm_files():
    return set(glob.glob("/dev/shm/fastrtps_*"))


def _stop(proc, timeout=5.0):
    """Stop one child by PID: SIGTERM, then SIGKILL. Returns True if it exited by itself."""
    if proc.poll() is not None:
        return True
    proc.terminate()
    try:
        proc.wait(timeout=timeout)
        return True
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=timeout)
        return False


def test_gnn_packet_and_dual_weights_roundtrip(monkeypatch):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from coverage_interfaces.msg import DualWeights, GnnPacket

    shm_before = _shm_files()
    with ros_env.free_domain_id() as domain:
        env = ros_env.ros_environment(domain)
        # rcl and Fast DDS read these from this process's environment at init.
        for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE",
                    "RMW_IMPLEMENTATION", "FASTRTPS_DEFAULT_PROFILES_FILE"):
            if key in env:
                monkeypatch.setenv(key, env[key])

        child = subprocess.Popen(
            [sys.executable, "-c", CHILD, json.dumps(GNN), json.dumps(DUAL)],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        ctx = rclpy.Context()
        node = executor = None
        got = {}
        try:
            rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
            node = rclpy.create_node("roundtrip_sub", context=ctx)
            node.create_subscription(GnnPacket, "gnn_packet", lambda m: got.setdefault("gnn", m), 10)
            node.create_subscription(DualWeights, "dual_weights", lambda m: got.setdefault("dual", m), 10)
            executor = SingleThreadedExecutor(context=ctx)
            executor.add_node(node)
            deadline = time.monotonic() + 20.0
            while len(got) < 2 and time.monotonic() < deadline and child.poll() is None:
                executor.spin_once(timeout_sec=0.1)
        finally:
            if executor is not None:
                executor.shutdown()
            if node is not None:
                node.destroy_node()
            ctx.try_shutdown()
            clean_exit = _stop(child)
            _, err = child.communicate()
            if not clean_exit:  # killed: its SHM files are orphans; remove them
                ros_env.shm_clean(os.path.dirname(sys.executable))

    assert clean_exit and child.returncode == 0, f"publisher failed:\n{err}"
    assert set(got) == {"gnn", "dual"}, f"received only {sorted(got)} within 20 s:\n{err}"

    g, d = got["gnn"], got["dual"]
    assert (g.header.stamp.sec, g.header.stamp.nanosec) == GNN["stamp"]
    assert g.header.frame_id == GNN["frame_id"]
    for f in ("sender", "step", "layer", "hop", "sender_degree", "sender_x_m", "sender_y_m"):
        assert getattr(g, f) == GNN[f], f
    import numpy as np
    np.testing.assert_array_equal(np.asarray(g.features), np.asarray(GNN["features"], np.float32))

    assert d.valid_from_step == DUAL["valid_from_step"]
    assert d.formulation == DUAL["formulation"]
    assert list(d.lambdas) == DUAL["lambdas"]  # float64: exact
    assert list(d.slack) == DUAL["slack"]
    assert d.update_index == DUAL["update_index"]

    assert _shm_files() - shm_before == set(), "test left Fast DDS shared-memory files"


def test_ros_environment_requires_profile(monkeypatch, tmp_path):
    missing = str(tmp_path / "missing.xml")
    monkeypatch.delenv("COVERAGE_DDS_PROFILE", raising=False)
    monkeypatch.setattr(ros_env, "PROFILE_PATH", missing)
    with pytest.raises(FileNotFoundError, match="missing.xml"):
        ros_env.ros_environment(5)
    # Explicit opt-out (real robots) does not need the file and does not set it.
    env = ros_env.ros_environment(5, base={"COVERAGE_DDS_PROFILE": "none"})
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in env


def test_ros_environment_settings():
    assert os.path.isfile(ros_env.PROFILE_PATH) and os.path.isabs(ros_env.PROFILE_PATH)
    base = {"LD_LIBRARY_PATH": "/x/lib", "_ROS_WHEELS_BOOTSTRAP_COMPLETE": "1", "ROS_DOMAIN_ID": "9"}
    env = ros_env.ros_environment(base=base)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp"
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == ros_env.PROFILE_PATH
    assert env["ROS_DOMAIN_ID"] == "9"  # kept from the base when not given
    assert env["LD_LIBRARY_PATH"] == "/x/lib" and env["_ROS_WHEELS_BOOTSTRAP_COMPLETE"] == "1"
    assert ros_env.ros_environment(17, base=base)["ROS_DOMAIN_ID"] == "17"
    assert base["ROS_DOMAIN_ID"] == "9" and "RMW_IMPLEMENTATION" not in base  # copied


def test_free_domain_id_is_exclusive():
    with ros_env.free_domain_id() as a, ros_env.free_domain_id() as b:
        assert a != b and 1 <= a <= 100 and 1 <= b <= 100
        assert isinstance(a, int)
