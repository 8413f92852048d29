"""A swarm across hosts, on this machine: three network namespaces on a private bridge.

As root, the test builds 10.77.0.0/24 from scratch: a bridge in a namespace of its own, and three
"hosts" (namespaces with only lo and one veth into the bridge: 10.77.0.1-3/24, no default route, no
link to any physical interface).  The launcher stays in the root namespace and starts world_sim, the
dual coordinator and the recorder in host 1, and robots 0-2 and 3-5 in hosts 2 and 3 (``--spawn exec
--network lan --peers ... --netns ...``; every node has its host's LAN profile: UDPv4 on its own
address only, no SHM, unicast initial peers).  The recorded 6-robot lockstep episode must equal the
in-process Episode bit for bit, and the hosts' veth packet counters must show the RTPS traffic.
Every namespace (and with it every veth and the bridge) is removed in a finally block.
"""
import json
import os
import signal
import subprocess
import time

import numpy as np
import pytest

from tests.stack_helpers import N, _check_hygiene, _launch, _shm
from tests.test_bus_flood import _in_process_rows, _rows, _same_episode
from world_sim.config import load_config

pytestmark = pytest.mark.ros

STEPS = 20
SUBNET = "10.77.0"
HOSTS = {1: "world_sim,dual_coordinator,recorder", 2: "robot_0,robot_1,robot_2", 3: "robot_3,robot_4,robot_5"}


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=check)


class Lan:
    """The namespaces and links of one run, named with this process's PID (parallel runs cannot collide)."""

    def __init__(self, hosts=tuple(HOSTS)):
        tag = os.getpid()
        self.bridge_ns, self.bridge = f"covlan{tag}br", f"cvbr{tag}"
        self.hosts = {k: f"covlan{tag}h{k}" for k in hosts}
        self.veth_host = {k: f"cvh{tag}x{k}" for k in hosts}      # the host's end, inside the host
        self.veth_br = {k: f"cvb{tag}x{k}" for k in hosts}        # the bridge's end, inside the bridge namespace
        self.made: list[str] = []

    def _netns_add(self, name):
        r = _ip("netns", "add", name, check=False)
        if r.returncode != 0:
            if not self.made and ("Operation not permitted" in r.stderr or "Permission denied" in r.stderr):
                pytest.skip(f"network namespaces not permitted here: ip netns add: {r.stderr.strip()}")
            raise RuntimeError(f"ip netns add {name}: {r.stderr.strip()}")
        self.made.append(name)

    def up(self):
        for name in [self.bridge_ns, *self.hosts.values()]:
            self._netns_add(name)
        for ns in self.made:
            _ip("-n", ns, "link", "set", "lo", "up")
            subprocess.run(["ip", "netns", "exec", ns, "sysctl", "-qw", "net.ipv6.conf.all.disable_ipv6=1"],
                           capture_output=True, timeout=30)
        _ip("-n", self.bridge_ns, "link", "add", self.bridge, "type", "bridge")
        _ip("-n", self.bridge_ns, "link", "set", self.bridge, "up")
        for k, ns in self.hosts.items():
            # created inside the namespaces: nothing is ever added to the root namespace
            _ip("-n", ns, "link", "add", self.veth_host[k], "type", "veth", "peer", "name", self.veth_br[k],
                "netns", self.bridge_ns)
            _ip("-n", self.bridge_ns, "link", "set", self.veth_br[k], "master", self.bridge, "up")
            _ip("-n", ns, "addr", "add", f"{SUBNET}.{k}/24", "dev", self.veth_host[k])
            _ip("-n", ns, "link", "set", self.veth_host[k], "up")

    def counters(self) -> dict:
        """{host: (rx_packets, tx_packets)} of each host's veth."""
        out = {}
        for k, ns in self.hosts.items():
            stats = json.loads(_ip("-n", ns, "-j", "-s", "link", "show", "dev", self.veth_host[k]).stdout)[0]
            key = "stats64" if "stats64" in stats else "stats"
            out[k] = (stats[key]["rx"]["packets"], stats[key]["tx"]["packets"])
        return out

    def down(self) -> list[str]:
        """Stop whatever still runs in the namespaces (by PID), delete them; returns what was left running."""
        left = []
        for ns in self.made:
            pids = [int(p) for p in _ip("netns", "pids", ns, check=False).stdout.split()]
            left += [f"{ns}:{p}" for p in pids]
            for sig, wait_s in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
                for p in pids:
                    try:
                        os.kill(p, sig)
                    except ProcessLookupError:
                        pass
                deadline = time.monotonic() + wait_s
                while pids and time.monotonic() < deadline:
                    pids = [p for p in pids if os.path.exists(f"/proc/{p}")]
                    time.sleep(0.05)
        for ns in reversed(self.made):
            _ip("netns", "del", ns, check=False)
        self.made = []
        return left


def _link_names() -> set:
    return {line.split(":")[1].strip().split("@")[0] for line in _ip("-o", "link").stdout.splitlines()}


def test_six_robots_on_three_hosts_equal_the_in_process_episode(tmp_path, small_config):
    cfg = load_config(small_config, {"robots.num_robots": N, "episode.num_steps": STEPS})
    before_links = _link_names()
    before_ns = _ip("netns", "list").stdout
    shm_before = _shm()
    lan = Lan()
    out = tmp_path / "lan"
    try:
        lan.up()
        for k, ns in lan.hosts.items():     # no route out of the subnet
            routes = _ip("-n", ns, "-4", "route", "show").stdout
            assert "default" not in routes and all(SUBNET in line for line in routes.splitlines()), routes
        c0 = lan.counters()
        netns = ";".join(f"{lan.hosts[k]}={names}" for k, names in HOSTS.items())
        peers = ",".join(f"{SUBNET}.{k}" for k in HOSTS)
        _launch(out, small_config, "dcvt", STEPS, timeout=400,
                extra=["--spawn", "exec", "--network", "lan", "--peers", peers, "--netns", netns])
        c1 = lan.counters()
    finally:
        left = lan.down()
    assert _link_names() == before_links and _ip("netns", "list").stdout == before_ns
    assert not left, f"processes left in the namespaces: {left}"
    summary = _check_hygiene(out, shm_before)
    assert summary["stop_reason"] == "completed" and not summary["dead_robots"], summary
    _same_episode(_rows(out), _in_process_rows(cfg))
    grown = {k: (c1[k][0] - c0[k][0], c1[k][1] - c0[k][1]) for k in HOSTS}
    (tmp_path / "veth_counters.json").write_text(json.dumps(grown))
    print(f"veth packets (rx, tx) per host during the run: {grown}")
    for k, (rx, tx) in grown.items():      # thousands of RTPS packets, not a few ARPs
        assert rx > 500 and tx > 500, grown
    profiles = {p.name: p.read_text() for p in (out / "dds").glob("*.xml")}
    assert len(profiles) == 3 and all("<type>SHM</type>" not in t for t in profiles.values()), profiles.keys()


def test_an_external_robots_stand_in_on_a_host_of_its_own(tmp_path, small_config):
    """Robot 1 is "real": its stand-in driver runs alone on host 4 (real time, 5 Hz, 4 robots); world_sim
    reads its pose across the bridge, the robot moves on its commands, host 4's veth carries RTPS."""
    hosts = {1: "world_sim,dual_coordinator,recorder", 2: "robot_0,robot_1", 3: "robot_2,robot_3", 4: "standin_1"}
    steps, robots = 20, 4
    before_links, before_ns = _link_names(), _ip("netns", "list").stdout
    shm_before = _shm()
    lan = Lan(tuple(hosts))
    out = tmp_path / "lan_external"
    try:
        lan.up()
        c0 = lan.counters()
        netns = ";".join(f"{lan.hosts[k]}={names}" for k, names in hosts.items())
        _launch(out, small_config, "dcvt", steps, timeout=400, robots=robots, extra=[
            "--spawn", "exec", "--network", "lan", "--peers", ",".join(f"{SUBNET}.{k}" for k in hosts),
            "--netns", netns, "--realtime", "--rate-hz", "5", "--external", "1", "--standin-noise-m", "0.05"])
        c1 = lan.counters()
    finally:
        left = lan.down()
    assert _link_names() == before_links and _ip("netns", "list").stdout == before_ns
    assert not left, f"processes left in the namespaces: {left}"
    summary = _check_hygiene(out, shm_before, robots=robots, processes=robots + 3)
    assert summary["stop_reason"] == "completed" and summary["external"] == [1] and not summary["dead_robots"]
    rows = _rows(out)
    assert len(rows) == steps + 1 and all(1 in r["live"] for r in rows)
    pos = np.array([r["positions_m"] for r in rows]).reshape(-1, robots, 2)
    assert np.sqrt(((pos[-1, 1] - pos[0, 1]) ** 2).sum()) > 1.0            # moved on its commands
    step = np.sqrt((np.diff(pos[:, 1], axis=0) ** 2).sum(-1))
    assert not np.allclose(step, np.round(step / 0.5) * 0.5)                # the driver's noisy pose
    grown = {k: (c1[k][0] - c0[k][0], c1[k][1] - c0[k][1]) for k in hosts}
    print(f"veth packets (rx, tx) per host, external stand-in on host 4: {grown}")
    assert all(rx > 200 and tx > 200 for rx, tx in grown.values()), grown


def test_lan_options_are_checked_before_anything_starts(tmp_path):
    """--network lan needs peers; --netns needs lan and exec spawn and names real processes; a subnet
    gives its host addresses; the profile is UDPv4 on the host's address only, unicast, no SHM."""
    from scripts.swarm import lan
    from scripts.swarm.spec import LaunchError, LaunchSpec, resolve
    base = LaunchSpec(2, 3, "dcvt", "fair", str(tmp_path / "o"), spawn="exec")
    for changes, flag in [(dict(network="lan"), "--peers"), (dict(peers="10.77.0.1"), "--peers"),
                          (dict(network="lan", peers="10.77.0.1", netns="a=robot_0", spawn="fork"), "--netns"),
                          (dict(network="lan", peers="10.77.0.1", netns="a=robot_9"), "--netns"),
                          (dict(network="lan", peers="10.77.0.x"), "--peers")]:
        with pytest.raises(LaunchError, match=flag):
            resolve(base.replace(**changes))
    r = resolve(base.replace(network="lan", peers="10.77.0.1,10.77.0.2", netns="h1=world_sim;h2=robot_0,robot_1"))
    assert {p.name: p.netns for p in r.processes} == {"world_sim": "h1", "dual_coordinator": None, "robot_0": "h2",
                                                      "robot_1": "h2", "recorder": None}
    assert LaunchSpec.from_argv(r.spec.argv()) == r.spec
    assert lan.parse_peers("10.77.0.0/30,10.77.0.2,10.77.0.9") == ["10.77.0.1", "10.77.0.2", "10.77.0.9"]
    assert len(lan.parse_peers("10.77.0.0/24")) == 254
    xml = lan.profile_xml("10.77.0.2", ["10.77.0.1", "10.77.0.2"])
    assert "<type>SHM</type>" not in xml and "multicast" not in xml.lower().replace("no multicast", "")
    assert xml.count("<address>10.77.0.2</address>") == 4   # whitelist, metatraffic, data, peer
    assert xml.count("<address>10.77.0.1</address>") == 1
    from scripts import ros_env
    with pytest.raises(FileNotFoundError):
        ros_env.ros_environment(5, {}, lan_profile=str(tmp_path / "none.xml"))
    (tmp_path / "p.xml").write_text(xml)
    env = ros_env.ros_environment(5, {"COVERAGE_DDS_PROFILE": "none"}, lan_profile=str(tmp_path / "p.xml"))
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(tmp_path / "p.xml")
