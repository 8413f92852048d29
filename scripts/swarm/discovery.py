"""A Fast DDS Discovery Server for one launch (``--discovery server``), on 127.0.0.1.

Simple discovery has every participant meet every other (O(N^2) announcements); with a server each
node talks to the server only, and learns just the endpoints it shares topics with.  The launcher
starts ``fast-discovery-server`` (the binary behind ``fastdds discovery``, shipped in the wheel) on a
free UDP port of 127.0.0.1 before any node, with config/fastdds_discovery_server.xml (every receiving
socket on 127.0.0.1), gives every node ``ROS_DISCOVERY_SERVER=127.0.0.1:PORT``,
and stops it by PID (SIGINT: it shuts down cleanly) after the nodes.

What a client sees: only the endpoints of the topics it uses, which is all our nodes ask the graph
about (matched counts, the publishers of a topic they subscribe to).  The launcher's domain check runs
before the server exists, with simple discovery.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from scripts.swarm.spec import LaunchError

BINARY = "fast-discovery-server"
READY = "Server is running"
PROFILE_TEMPLATE = Path(__file__).resolve().parents[2] / "config" / "fastdds_discovery_server.xml"


def free_udp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class DiscoveryServer:
    def __init__(self, log: Path, env: dict, start_timeout_s: float = 20.0):
        self.log, self.env, self.start_timeout_s = log, env, start_timeout_s
        self.popen: subprocess.Popen | None = None
        self.address = ""

    def start(self) -> str:
        """Start it and wait until it serves; returns ROS_DISCOVERY_SERVER's value."""
        from world_sim.ros_common import set_parent_death_signal
        exe = Path(sys.executable).parent / BINARY
        if not exe.exists():
            raise LaunchError(f"--discovery server: {exe} not found (the Fast DDS wheel ships it)")
        port = free_udp_port()
        # the tool ignores FASTRTPS_DEFAULT_PROFILES_FILE: without its own profile it binds 0.0.0.0
        profile = self.log.with_name("discovery_server.xml")
        profile.write_text(PROFILE_TEMPLATE.read_text().replace("@PORT@", str(port)))
        with open(self.log, "w") as f:
            self.popen = subprocess.Popen([str(exe), "-i", "0", "-l", "127.0.0.1", "-p", str(port), "-x", str(profile)],
                                          env=self.env,
                                          stdout=f, stderr=subprocess.STDOUT, preexec_fn=set_parent_death_signal)
        deadline = time.monotonic() + self.start_timeout_s
        while READY not in self.log.read_text():
            if self.popen.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise LaunchError(f"--discovery server: the server did not start (see {self.log})")
            time.sleep(0.05)
        self.address = f"127.0.0.1:{port}"
        return self.address

    def stop(self, timeout_s: float = 10.0) -> dict:
        """SIGINT, wait, SIGKILL; the exit record (like the nodes')."""
        p, killed = self.popen, False
        if p is None:
            return {}
        if p.poll() is None:
            os.kill(p.pid, signal.SIGINT)
            try:
                p.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=timeout_s)
                killed = True
        return {"pid": p.pid, "returncode": p.returncode, "killed": killed}
