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
