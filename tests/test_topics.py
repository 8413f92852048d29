"""scripts/topics.py (list / info / echo / hz over rclpy's graph API) against real processes.

A helper publisher (tests/topics_publisher.py: a latched DualWeights and GnnPacket, a best-effort pose at
20 Hz) and a real 3-robot swarm each run in a ROS domain of their own; every process started here is
stopped by PID and none of them, nor a /dev/shm/fastrtps_* file, is left behind.
"""
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

from scripts import ros_env  # noqa: E402
from scripts import topics  # noqa: E402
from tests.stack_helpers import SMALL, _alive, _interrupt, _leaked_shm, _shm  # noqa: E402

TOOL = str(REPO / "scripts" / "topics.py")

def _stop(proc: subprocess.Popen, grace_s: float = 15.0) -> int:
    """SIGTERM by PID, wait, SIGKILL if it is still there; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def run_tools(env, *commands, timeout_s=60.0):
    """Run topics.py once per command (a list of arguments), all at once; returns CompletedProcess-likes."""
    procs = [subprocess.Popen([sys.executable, TOOL, *cmd], env=env, cwd=REPO, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for cmd in commands]
    results = []
    try:
        for cmd, p in zip(commands, procs):
            out, err = p.communicate(timeout=timeout_s)
            results.append(subprocess.CompletedProcess(cmd, p.returncode, out, err))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    return results


def _ok(r):
    assert r.returncode == 0, f"topics.py {' '.join(r.args)} -> {r.returncode}\n{r.stdout}\n{r.stderr}"
    return r.stdout


@pytest.fixture(scope="module")
def publisher(tmp_path_factory):
    """The helper publisher in a domain of its own; yields the environment to run topics.py in."""
    shm_before = _shm()
    domain = ros_env.free_domain_id()
    env = ros_env.ros_environment(domain)
    log = tmp_path_factory.mktemp("topics") / "publisher.log"
    with open(log, "w") as f:
        proc = subprocess.Popen([sys.executable, str(REPO / "tests" / "topics_publisher.py")], env=env, cwd=REPO,
                                stdout=f, stderr=subprocess.STDOUT)
    try:
        yield env
    finally:
        code = _stop(proc)
        domain.release()
    assert code == 0, log.read_text()
    assert not _alive(proc.pid)
    assert _leaked_shm(shm_before) == set(), "Fast DDS shared-memory files left behind"


# ---------------------------------------------------------------- no ROS: formatting, types, QoS

def test_yaml_formatting_truncates_long_arrays():
    from coverage_interfaces.msg import DualWeights, GnnPacket
    text = topics.to_yaml(DualWeights(formulation="fair", lambdas=[0.25, 0.75], update_index=2),
                          "coverage_interfaces/msg/DualWeights")
    assert "lambdas: [0.25, 0.75]" in text and "formulation: fair" in text and "  frame_id: ''" in text
    packet = GnnPacket(features=[0.1 * i for i in range(40)])
    text = topics.to_yaml(packet, "coverage_interfaces/msg/GnnPacket")
    assert "features: [0.0, 0.1, 0.2, 0.3, ... (40 items)]" in text
    full = topics.to_yaml(packet.features, "sequence<float>", full=True)
    assert full.startswith("[0.0, 0.1, ") and full.endswith(", 3.9]") and full.count(",") == 39


def test_field_paths_and_type_strings():
    from geometry_msgs.msg import PoseStamped
    assert topics.get_message("geometry_msgs/msg/PoseStamped") is PoseStamped
    assert topics.get_message("geometry_msgs/PoseStamped") is PoseStamped
    assert topics.field_type_of(PoseStamped, "pose.position") == "geometry_msgs/Point"
    assert topics.field_type_of(PoseStamped, "pose.position.x") == "double"
    with pytest.raises(topics.ToolError, match=r"'pose\.nope'.*geometry_msgs/msg/Pose has no field 'nope'"):
        topics.field_type_of(PoseStamped, "pose.nope")
    with pytest.raises(topics.ToolError, match="unknown message type 'coverage_interfaces/msg/Nope'"):
        topics.get_message("coverage_interfaces/msg/Nope")
    with pytest.raises(topics.ToolError, match="bad message type 'PoseStamped'"):
        topics.get_message("PoseStamped")


def test_qos_matches_the_publishers():
    from rclpy.qos import DurabilityPolicy as D, QoSProfile, ReliabilityPolicy as R
    latched = QoSProfile(depth=1, reliability=R.RELIABLE, durability=D.TRANSIENT_LOCAL)
    sensor = QoSProfile(depth=5, reliability=R.BEST_EFFORT, durability=D.VOLATILE)
    q = topics.matching_qos([latched])
    assert (q.reliability, q.durability) == (R.RELIABLE, D.TRANSIENT_LOCAL)
    q = topics.matching_qos([latched, sensor])          # one volatile, best-effort writer: match it too
    assert (q.reliability, q.durability) == (R.BEST_EFFORT, D.VOLATILE)
    assert topics.matching_qos([latched], volatile=True).durability == D.VOLATILE


# ---------------------------------------------------------------- against the helper publisher

def test_list_and_info(publisher):
    listing, info_dual, info_pose = run_tools(
        publisher, ["list"], ["info", "/test/dual_weights", "-v"], ["info", "/test/pose", "--verbose"])
    lines = _ok(listing).splitlines()
    assert "/test/dual_weights [coverage_interfaces/msg/DualWeights]" in lines
    assert "/test/pose [geometry_msgs/msg/PoseStamped]" in lines
    assert lines == sorted(lines)
    text = _ok(info_dual)
    assert text.startswith("Type: coverage_interfaces/msg/DualWeights\nPublisher count: 1\n"), text
    assert "Node name: topics_test_publisher" in text
    assert "Reliability: RELIABLE" in text and "Durability: TRANSIENT_LOCAL" in text
    text = _ok(info_pose)
    assert "Publisher count: 1" in text and "Reliability: BEST_EFFORT" in text and "Durability: VOLATILE" in text


def test_echo(publisher):
    lambdas, pose, position, gnn, gnn_full = run_tools(
        publisher,
        ["echo", "/test/dual_weights", "--once", "--field", "lambdas"],       # latched: delivered to a late joiner
        ["echo", "/test/pose", "--once"],                               # best effort: a reliable reader gets nothing
        ["echo", "/test/pose", "geometry_msgs/msg/PoseStamped", "--once", "--field", "pose.position"],
        ["echo", "/test/gnn", "--once"],
        ["echo", "/test/gnn", "--once", "--full", "--field", "features"])
    assert _ok(lambdas) == "[0.25, 0.75]\n---\n"
    text = _ok(pose)
    assert "pose:\n  position:\n    x: 1.5\n    y: -2.0\n    z: 0.25\n" in text and "frame_id: world" in text
    assert _ok(position) == "x: 1.5\ny: -2.0\nz: 0.25\n---\n"
    text = _ok(gnn)
    assert "sender: robot_3" in text and "features: [0.0, 0.1, 0.2, 0.3, ... (40 items)]" in text
    values = [float(v) for v in _ok(gnn_full).splitlines()[0].strip("[]").split(", ")]
    assert values == pytest.approx([0.1 * i for i in range(40)], abs=1e-6)


def test_hz(publisher):
    (r,) = run_tools(publisher, ["hz", "/test/pose", "--window", "20"])
    out = _ok(r).splitlines()
    assert out[0].startswith("average rate: ") and "std dev" in out[0], out
    kv = dict(item.split("=", 1) for item in out[-1].split())
    assert kv["topic"] == "/test/pose" and int(kv["samples"]) == 21
    assert 5.0 < float(kv["rate_hz"]) < 60.0, kv         # published at 20 Hz; a broad band, not a timing test
    assert float(kv["min_period_s"]) <= float(kv["max_period_s"])


def test_clear_errors(publisher):
    t0 = time.monotonic()
    bad_type, bad_field, unknown, silent, latched_only = run_tools(
        publisher,
        ["echo", "/test/pose", "coverage_interfaces/msg/Nope", "--once"],
        ["echo", "/test/pose", "geometry_msgs/msg/PoseStamped", "--field", "pose.nope"],
        ["echo", "/nope", "--once"],
        ["echo", "/test/silent", "std_msgs/msg/String", "--timeout-s", "1", "--wait-s", "1"],
        ["echo", "/test/dual_weights", "--count", "2", "--timeout-s", "2"])
    assert bad_type.returncode == 1 and "unknown message type 'coverage_interfaces/msg/Nope'" in bad_type.stderr
    assert bad_field.returncode == 1 and "bad field path 'pose.nope'" in bad_field.stderr, bad_field.stderr
    assert "fields: position, orientation" in bad_field.stderr
    assert unknown.returncode == 1 and "unknown topic '/nope'" in unknown.stderr, unknown.stderr
    assert "ROS_DOMAIN_ID=" in unknown.stderr and "/test/pose" in unknown.stderr    # names the domain and what is there
    assert silent.returncode == 1 and "no message on '/test/silent' within 1 s" in silent.stderr, silent.stderr
    assert latched_only.returncode == 1 and "after 1 message(s)" in latched_only.stderr, latched_only.stderr
    assert latched_only.stdout.count("---") == 1
    assert time.monotonic() - t0 < 30


def test_note_without_a_domain():
    env = ros_env.ros_environment(0)
    del env["ROS_DOMAIN_ID"]        # the tool claims a free one, as ros_environment() does, and says so
    (r,) = run_tools(env, ["list", "--wait-s", "0.3"])
    assert r.returncode == 0 and "ROS_DOMAIN_ID is not set" in r.stderr, r.stderr


# ---------------------------------------------------------------- against a running swarm

@pytest.mark.ros
def test_inspect_a_running_swarm(tmp_path):
    """A 3-robot dcvt swarm in real time at 5 Hz: its λ, costs, world info and pose over topics.py."""
    shm_before = _shm()
    config = tmp_path / "small.toml"
    config.write_text(SMALL.format(seed=1))
    out = tmp_path / "swarm"
    domain = ros_env.free_domain_id()
    env = ros_env.ros_environment(domain)
    cmd = [sys.executable, str(REPO / "scripts" / "launch_swarm.py"), "--robots", "3", "--steps", "100000",
           "--controller", "dcvt", "--formulation", "fair", "--config", str(config), "--out", str(out),
           "--realtime", "--rate-hz", "5", "--no-progress"]
    proc = subprocess.Popen(cmd, env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        csv = out / "episode.csv"
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and proc.poll() is None:
            if csv.exists() and len(csv.read_text().splitlines()) > 3:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()
        lam, costs, world, info, rate = run_tools(
            env,
            ["echo", "/coverage/dual_weights", "--once", "--field", "lambdas"],
            ["echo", "/coverage/costs", "--once"],
            ["echo", "/world/info", "--once", "--field", "num_robots"],
            ["info", "/robot_0/pose", "-v"],
            ["hz", "/coverage/costs", "--window", "5"])
        assert proc.poll() is None, "the swarm ended while it was inspected"
    finally:
        err = _interrupt(proc, domain)
    assert proc.returncode == 130, err
    weights = [float(v) for v in _ok(lam).splitlines()[0].strip("[]").split(", ")]
    assert len(weights) >= 1 and all(w >= 0 for w in weights)
    text = _ok(costs)
    step = int(re.search(r"^step: (\d+)$", text, re.M).group(1))
    assert step > 1, "--once on the latched costs should print the newest of their history, not step 0/1"
    assert "live: [0, 1, 2]" in text and "live_robots: 3" in text
    assert _ok(world) == "3\n---\n"
    text = _ok(info)
    assert "Type: geometry_msgs/msg/PoseStamped" in text and "Node name: world_sim" in text
    assert "Node namespace: /robot_0" in text          # the robot's subscription
    kv = dict(item.split("=", 1) for item in _ok(rate).splitlines()[-1].split())
    assert 1.0 < float(kv["rate_hz"]) < 20.0, kv        # world_sim steps at 5 Hz
    pids = json.loads((out / "pids.json").read_text())
    assert not [n for n, pid in pids.items() if _alive(pid)]
    assert _leaked_shm(shm_before) == set(), "Fast DDS shared-memory files left behind"
