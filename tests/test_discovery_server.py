"""--discovery server: a Fast DDS Discovery Server on 127.0.0.1, every node its client.

A 4-robot lockstep run through the server equals the in-process Episode bit for bit; the server is
started before the nodes, stopped by PID after them (cleanly, not killed), and no process or shared
memory is left.  The option is checked before anything starts."""
import os

import pytest

from scripts.swarm.spec import LaunchError, LaunchSpec, resolve
from tests.stack_helpers import _alive, _check_hygiene, _launch, _shm
from tests.test_bus_flood import _in_process_rows, _rows, _same_episode
from world_sim.config import load_config

pytestmark = pytest.mark.ros


def test_a_run_through_the_discovery_server_equals_the_in_process_episode(tmp_path, small_config):
    robots, steps = 4, 12
    cfg = load_config(small_config, {"robots.num_robots": robots, "episode.num_steps": steps})
    shm_before = _shm()
    out = tmp_path / "server"
    _launch(out, small_config, "dcvt", steps, robots=robots, extra=["--discovery", "server"])
    summary = _check_hygiene(out, shm_before, robots=robots)
    assert summary["discovery"] == "server" and summary["stop_reason"] == "completed"
    server = summary["discovery_server"]
    assert server["address"].startswith("127.0.0.1:")
    assert server["exit"] == {"pid": server["pid"], "returncode": 0, "killed": False}, server
    assert not _alive(server["pid"])
    assert "Server is running" in (out / "logs" / "discovery_server.log").read_text()
    _same_episode(_rows(out), _in_process_rows(cfg))


def test_the_discovery_option_is_checked_before_anything_starts(tmp_path, small_config):
    spec = LaunchSpec(2, 3, "dcvt", "fair", str(tmp_path / "out"), config=str(small_config), discovery="server",
                      network="lan", peers="10.77.0.1", spawn="exec")
    with pytest.raises(LaunchError, match="--discovery: server runs on 127.0.0.1"):
        resolve(spec)
    assert not (tmp_path / "out").exists() and "ROS_DISCOVERY_SERVER" not in os.environ


def test_the_server_receives_only_on_loopback(tmp_path):
    """The tool ignores FASTRTPS_DEFAULT_PROFILES_FILE; without its own profile it bound 0.0.0.0:PORT
    and 0.0.0.0:7411.  With config/fastdds_discovery_server.xml it is a SERVER on 127.0.0.1 only (but
    for the rmw-style send-only sockets that test_loopback_sockets also allows)."""
    pytest.importorskip("rclpy")
    from scripts import ros_env
    from scripts.swarm.discovery import DiscoveryServer
    from tests.test_loopback_sockets import LOOPBACK, bound_inet_sockets, off_loopback
    with ros_env.free_domain_id() as domain:
        server = DiscoveryServer(tmp_path / "discovery_server.log", ros_env.ros_environment(domain))
        address = server.start()
        try:
            bound, _ = bound_inet_sockets(server.popen.pid)
        finally:
            exit_record = server.stop()
    port = int(address.rsplit(":", 1)[1])
    listing = "\n".join("  %s %s:%d -> %s" % s for s in bound)
    assert ("udp", "127.0.0.1", port, "0.0.0.0:0") in bound, listing
    assert not off_loopback(bound, [0, domain]), f"the server binds a receiving socket outside 127.0.0.1:\n{listing}"
    assert all(s[1] in LOOPBACK for s in bound if s[2] == port or 7400 <= s[2] < 7650), listing
    log = (tmp_path / "discovery_server.log").read_text()
    assert "Participant Type:   SERVER" in log, log
    assert exit_record["returncode"] == 0 and not exit_record["killed"], exit_record
