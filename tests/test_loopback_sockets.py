"""Under the default DDS profile a node process receives on 127.0.0.1 only, and still talks.

The one exception, measured and documented: under ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (a project
rule) rmw_fastrtps adds a UDPv4 transport of its own with no whitelist, whose send-only sockets bind
0.0.0.0 and the interface address on ephemeral ports.  No RTPS port is bound outside loopback.

docs/ros_stack.md, "Loopback only: what binds where", has the measurement and its reasons.  The
sockets of a process are read from /proc: the inodes of its /proc/<pid>/fd/* socket links, joined
with /proc/<pid>/net/{udp,udp6,tcp,tcp6} (no `ss` needed).

Also a measuring tool (prints the environment and every bound socket of one fresh node):

    .venv/bin/python tests/test_loopback_sockets.py [KEY=VALUE ...]   # e.g. ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST

and an opt-in check that discovery completes past the rmw's 32-participant range (36 processes):

    COVERAGE_LOOPBACK_PARTICIPANTS=36 .venv/bin/python -m pytest -q tests/test_loopback_sockets.py -k many
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from scripts import ros_env

pytestmark = pytest.mark.ros

LOOPBACK = {"127.0.0.1", "::ffff:127.0.0.1"}
INET_TABLES = ("udp", "udp6", "tcp", "tcp6")
TOPIC = "/loopback_check"
WAIT_S = 60.0  # deadline for discovery/data; a deadline, not an asserted duration

# A bare node with one publisher and one subscription on argv[1] (std_msgs/String).
#   talk: publishes its name every 0.2 s, prints "got <name>" once per other sender;
#   count N: prints "peers <k>" once N publishers (itself included) are in the graph.
# Prints "ready" after creating its endpoints; SIGTERM ends it cleanly (DDS torn down, SHM removed).
PEER = r"""
import os, signal, sys, time
import rclpy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String
topic, mode = sys.argv[1], sys.argv[2]
TEARDOWN_HUNG_RC = 75
stop = []
signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
name = "peer_%d" % os.getpid()
node = rclpy.create_node(name)
pub = node.create_publisher(String, topic, 10)
seen = set()
def on_msg(m):
    if m.data != name and m.data not in seen:
        seen.add(m.data)
        print("got " + m.data, flush=True)
node.create_subscription(String, topic, on_msg, 10)
print("ready " + name, flush=True)
want = int(sys.argv[3]) if mode == "count" else 0
done = False
last = 0.0
while not stop:
    rclpy.spin_once(node, timeout_sec=0.1)
    now = time.monotonic()
    if now - last >= 0.2:
        last = now
        if mode == "talk":
            pub.publish(String(data=name))
        elif not done:
            k = len(node.get_publishers_info_by_topic(topic))
            if k >= want:
                done = True
                print("peers %d" % (k - 1), flush=True)
def hung(*_):  # the DDS teardown hang the nodes' watchdog also catches (docs/ros_stack.md)
    print("teardown_hung", file=sys.stderr, flush=True)
    os._exit(TEARDOWN_HUNG_RC)
signal.signal(signal.SIGALRM, hung)
signal.alarm(5)
node.destroy_node()
rclpy.shutdown()
sys.stdout.flush()
os._exit(0)  # skip Fast DDS's static destructors (they can hang; see docs/ros_stack.md)
"""


# ----------------------------------------------------------------------------- /proc readers

def _hex_to_addr(field: str, v6: bool) -> tuple[str, int]:
    ip, port = field.split(":")
    raw = bytes.fromhex(ip)
    if v6:  # four host-order 32-bit words
        raw = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
        return socket.inet_ntop(socket.AF_INET6, raw), int(port, 16)
    return socket.inet_ntop(socket.AF_INET, raw[::-1]), int(port, 16)


def socket_fds(pid: int) -> dict[int, int]:
    """{inode: fd} of the sockets open in process `pid` (its /proc/<pid>/fd/* links)."""
    found = {}
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:  # closed meanwhile
            continue
        if link.startswith("socket:["):
            found[int(link[8:-1])] = int(fd)
    return found


def socket_inodes(pid: int) -> set[int]:
    """Inodes of the sockets open in process `pid`."""
    return set(socket_fds(pid))


def bound_inet_sockets(pid: int) -> tuple[list[tuple[str, str, int, str]], int]:
    """([(table, local address, local port, remote), ...], number of socket fds) of process `pid`.

    Sockets in none of the inet tables are AF_UNIX/AF_NETLINK or unbound AF_INET sockets (Fast DDS's
    IPFinder keeps three for interface ioctls); an unbound socket has no address and receives nothing.
    """
    inodes = socket_inodes(pid)
    found = []
    for table in INET_TABLES:
        with open(f"/proc/{pid}/net/{table}") as f:
            next(f)
            for line in f:
                c = line.split()
                if int(c[9]) in inodes:
                    addr, port = _hex_to_addr(c[1], table.endswith("6"))
                    raddr, rport = _hex_to_addr(c[2], table.endswith("6"))
                    found.append((table, addr, port, f"{raddr}:{rport}"))
    return sorted(found), len(inodes)


def mapped_shm_files(pid: int) -> set[str]:
    """Fast DDS shared-memory files mapped by process `pid`."""
    out = set()
    with open(f"/proc/{pid}/maps") as f:
        for line in f:
            fields = line.split(None, 5)  # address perms offset dev inode [path]
            path = fields[5].strip() if len(fields) == 6 else ""
            base = os.path.basename(path)
            if path.startswith("/dev/shm/") and (base.startswith("fastrtps_") or base.startswith("sem.fastrtps_")):
                out.add(path)
    return out


def udp_receive_buffers(pid: int) -> dict[int, int]:
    """{local port: SO_RCVBUF} of process `pid`'s bound IPv4 UDP sockets, read from duplicates of its
    fds (pidfd_getfd; Linux >= 5.6 and ptrace rights over it, as its parent has)."""
    import ctypes
    libc = ctypes.CDLL(None, use_errno=True)
    ports = {}
    with open(f"/proc/{pid}/net/udp") as f:
        next(f)
        for line in f:
            c = line.split()
            ports[int(c[9])] = _hex_to_addr(c[1], False)[1]
    pidfd, found = os.pidfd_open(pid), {}
    try:
        for inode, fd in socket_fds(pid).items():
            if inode not in ports:
                continue
            mine = libc.syscall(438, pidfd, fd, 0)           # SYS_pidfd_getfd on x86_64 and arm64
            if mine < 0:
                raise OSError(ctypes.get_errno(), f"pidfd_getfd({pid}, {fd})")
            with socket.socket(fileno=mine) as dup:
                found[ports[inode]] = dup.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    finally:
        os.close(pidfd)
    return found


def _ephemeral_ports() -> range:
    lo, hi = (int(x) for x in Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
    return range(lo, hi + 1)


def rtps_port(port: int, domains) -> bool:
    """A well-known RTPS port of one of `domains` (7400 + 250 d + offsets 0..249).

    Per domain, not for all of 0..101: domain 101's ports (32650..32899) overlap the kernel's
    ephemeral range (from 32768), so a send-only socket there was once taken for an RTPS port."""
    return any(7400 + 250 * d <= port < 7400 + 250 * (d + 1) for d in domains)


def off_loopback(sockets, domains) -> list:
    """Sockets bound outside 127.0.0.1, but the rmw transport's send-only ones: UDP, ephemeral port,
    no RTPS port of `domains`, not connected."""
    eph = _ephemeral_ports()
    return [s for s in sockets if s[1] not in LOOPBACK
            and not (s[0].startswith("udp") and s[2] in eph and not rtps_port(s[2], domains) and s[3].endswith(":0"))]


# ----------------------------------------------------------------------------- processes

class Peer:
    """One PEER child; its stdout lines are collected by a thread."""

    def __init__(self, env: dict, *args: str):
        self.proc = subprocess.Popen([sys.executable, "-c", PEER, TOPIC, *args], env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self.err: list[str] = []
        threading.Thread(target=self._read, args=(self.proc.stdout, self.lines), daemon=True).start()
        threading.Thread(target=self._read, args=(self.proc.stderr, self.err), daemon=True).start()

    @staticmethod
    def _read(stream, sink):
        for line in stream:
            sink.append(line.rstrip("\n"))

    def has(self, prefix: str) -> bool:
        return any(x.startswith(prefix) for x in list(self.lines))

    def first(self, prefix: str) -> str | None:
        return next((x for x in list(self.lines) if x.startswith(prefix)), None)


def stop_all(peers: list[Peer], timeout_s: float = 10.0) -> list[int]:
    """SIGTERM every peer by PID, wait up to timeout_s, SIGKILL the rest. Returns the killed PIDs."""
    for p in peers:
        if p.proc.poll() is None:
            p.proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    killed = []
    for p in peers:
        try:
            p.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.proc.kill()
            p.proc.wait(timeout=10)
            killed.append(p.proc.pid)
    return killed


def wait_for(cond, timeout_s: float, peers: list[Peer]) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        if any(p.proc.poll() is not None for p in peers):
            return cond()
        time.sleep(0.1)
    return cond()


# ----------------------------------------------------------------------------- tests

def test_node_receives_only_on_loopback_and_talks():
    pytest.importorskip("rclpy")
    with ros_env.free_domain_id() as domain:
        env = ros_env.ros_environment(domain)
        peers = [Peer(env, "talk"), Peer(env, "talk")]
        socks, shm, killed, rcvbuf = {}, set(), [], {}
        try:
            talked = wait_for(lambda: all(p.has("got ") for p in peers), WAIT_S, peers)
            for p in peers:
                if p.proc.poll() is None:
                    socks[p.proc.pid] = bound_inet_sockets(p.proc.pid)
                    shm |= mapped_shm_files(p.proc.pid)
                    rcvbuf[p.proc.pid] = udp_receive_buffers(p.proc.pid)
        finally:
            killed = stop_all(peers)
            if killed:  # SIGKILLed: its shared memory is orphaned
                ros_env.shm_clean(os.path.dirname(sys.executable))
    diag = "\n".join(f"pid {p.proc.pid} rc={p.proc.returncode} out={p.lines[-5:]} err={p.err[-10:]}"
                     for p in peers)
    assert talked, "the two processes did not exchange messages within %.0f s:\n%s" % (WAIT_S, diag)
    assert len(socks) == 2, diag
    meta_ports = range(7410 + 250 * domain, 7410 + 250 * (domain + 1))  # this domain's unicast ports
    for pid, (bound, n_fds) in socks.items():
        listing = "\n".join("  %s %s:%d -> %s" % s for s in bound)
        assert any(s[2] in meta_ports for s in bound), f"pid {pid}: no RTPS socket found in /proc:\n{listing}"
        assert not off_loopback(bound, [domain]), f"pid {pid} binds a receiving socket outside 127.0.0.1:\n{listing}"
        assert not [s for s in bound if s[1] not in LOOPBACK and rtps_port(s[2], [domain])], listing
        # the profile's 4 MiB receive buffer on every RTPS port (the kernel reports twice the request,
        # capped at net.core.rmem_max; 208 KB default buffers dropped fragments under load)
        rmem_max = int(Path("/proc/sys/net/core/rmem_max").read_text())
        small = {port: b for port, b in rcvbuf[pid].items() if rtps_port(port, [domain]) and b < min(4 << 20, rmem_max)}
        assert rcvbuf[pid] and not small, f"pid {pid}: receive buffers below the profile's: {small} of {rcvbuf[pid]}"
    hung = [p.proc.pid for p in peers if p.proc.returncode == 75 and "teardown_hung" in p.err]
    if hung:  # work done, then the known upstream teardown hang: its shared memory is orphaned
        ros_env.shm_clean(os.path.dirname(sys.executable))
    assert not killed and all(p.proc.returncode == 0 or p.proc.pid in hung for p in peers), diag
    left = sorted(f for f in shm if os.path.exists(f))
    assert not left, f"Fast DDS shared-memory files left behind: {left}"


def test_many_participants_discover_each_other():
    """Opt-in (COVERAGE_LOOPBACK_PARTICIPANTS=N, e.g. 36): N processes in one domain all see N-1 peers."""
    n = int(os.environ.get("COVERAGE_LOOPBACK_PARTICIPANTS", "0") or 0)
    if n < 2:
        pytest.skip("set COVERAGE_LOOPBACK_PARTICIPANTS=36 to run (starts that many processes)")
    pytest.importorskip("rclpy")
    with ros_env.free_domain_id() as domain:
        env = ros_env.ros_environment(domain)
        t0 = time.monotonic()
        peers = [Peer(env, "count", str(n)) for _ in range(n)]
        try:
            ready = wait_for(lambda: all(p.has("ready") for p in peers), 300.0, peers)
            t_ready = time.monotonic()
            seen = wait_for(lambda: all(p.has("peers ") for p in peers), WAIT_S, peers)
            t_seen = time.monotonic()
            off = [(p.proc.pid, s) for p in peers if p.proc.poll() is None
                   for s in off_loopback(bound_inet_sockets(p.proc.pid)[0], [domain])]
        finally:
            killed = stop_all(peers)
            if killed:
                ros_env.shm_clean(os.path.dirname(sys.executable))
    counts = sorted(int(p.first("peers ").split()[1]) for p in peers if p.has("peers "))
    print(f"\n{n} participants in domain {domain}: all ready after {t_ready - t0:.1f} s, "
          f"{len(counts)}/{n} saw {n - 1} peers {t_seen - t_ready:.1f} s later; killed={killed}")
    assert ready and seen, f"{len(counts)}/{n} processes saw all peers; counts={counts}"
    assert counts == [n - 1] * n and not off and not killed, (counts, off, killed)


# ----------------------------------------------------------------------------- measuring tool

def main(argv: list[str]) -> int:
    with ros_env.free_domain_id() as domain:
        env = ros_env.ros_environment(domain)
        for a in argv:  # KEY=VALUE overrides, KEY= removes
            k, v = a.split("=", 1)
            env.pop(k, None) if v == "" else env.__setitem__(k, v)
        for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE"):
            print(f"{k}={env.get(k, '')}")
        peer = Peer(env, "talk")
        try:
            wait_for(lambda: peer.has("ready"), WAIT_S, [peer])
            time.sleep(2.0)
            if peer.proc.poll() is not None:
                print(f"the node exited with {peer.proc.returncode}:", *peer.lines[-10:], *peer.err[-20:], sep="\n")
                return 2
            bound, n_fds = bound_inet_sockets(peer.proc.pid)
            print(f"pid {peer.proc.pid}: {n_fds} socket fds, {len(bound)} bound inet sockets")
            for s in bound:
                print("  %-4s %s:%d  (peer %s)%s" % (*s, "" if s[1] in LOOPBACK else "   <-- off loopback"))
        finally:
            if stop_all([peer]):
                ros_env.shm_clean(os.path.dirname(sys.executable))
    return 1 if off_loopback(bound, [domain]) else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))


# A reliable, transient-local KEEP_LAST 5 writer (the GNN packets' and beacons' QoS kind) on TOPIC
# publishing N samples, GAP_S apart, to a reader in another process; both exit by themselves.  The
# writer starts once the reader has matched it too (a file says so: a sample sent before that is not
# the reader's, and the 5-deep history cannot repair it; a fresh clone once received 280), marks the
# start and end of its samples with files, and stays until every sample is acknowledged (a lost one
# is repaired at the periodic heartbeat).
WRITER_PROBE = r"""
import os, sys, time
import rclpy
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
role, ready_file, topic, n, gap_s = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), float(sys.argv[5])
rclpy.init()
node = rclpy.create_node("heartbeat_" + role)
# the writer's history fills after 5 samples; the reader keeps all (a slow reader drops none)
qos = QoSProfile(depth=5 if role == "pub" else n, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
deadline = time.monotonic() + 60
if role == "pub":
    pub = node.create_publisher(String, topic, qos)
    while (pub.get_subscription_count() < 1 or not os.path.exists(ready_file)) and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    open(ready_file + ".publishing", "w").close()
    for i in range(n):
        pub.publish(String(data="x" * 64))
        time.sleep(gap_s)
    open(ready_file + ".published", "w").close()
    pub.wait_for_all_acked(Duration(seconds=15))
else:
    got = []
    sub = node.create_subscription(String, topic, got.append, qos)
    while sub.get_publisher_count() < 1 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    open(ready_file, "w").close()
    while len(got) < n and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    print("received", len(got), flush=True)
node.destroy_node()
rclpy.try_shutdown()
"""


def test_writers_send_no_heartbeat_with_each_sample(tmp_path):
    """The profile's data writers have heartbeat piggyback off: a reliable writer with a full KEEP_LAST
    history otherwise adds a HEARTBEAT to every DATA and each reader answers with an ACKNACK (0.89 and
    0.46 per DATA on an 8-robot run).  Counted on loopback with a raw capture."""
    pytest.importorskip("rclpy")
    from scripts.capture_rtps import RtpsCapture
    try:
        cap = RtpsCapture(["lo"]).start()
    except PermissionError:
        pytest.skip("raw packet capture needs CAP_NET_RAW")
    procs = []
    try:
        with ros_env.free_domain_id() as domain:
            env = ros_env.ros_environment(domain)
            for role in ("sub", "pub"):
                procs.append(subprocess.Popen([sys.executable, "-c", WRITER_PROBE, role, str(tmp_path / "ready"),
                                               "/heartbeat_check", "300", "0.002"],
                                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
            outs = [p.communicate(timeout=120) for p in procs]
    finally:
        kinds = cap.stop() and cap.submessages["lo"]
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert "received 300" in outs[0][0], outs
    assert kinds["DATA"] >= 300, kinds
    assert kinds["HEARTBEAT"] < 0.1 * kinds["DATA"] and kinds["ACKNACK"] < 0.1 * kinds["DATA"], kinds


def test_the_loopback_profile_carries_a_gnn_writer_profile_for_every_robot_it_can_hold():
    """rmw_fastrtps gives a publisher the <data_writer> profile named after its topic, so every GNN topic
    a launch can have (robot ids below the profile's participant limit) has its own 1 s heartbeat."""
    import xml.etree.ElementTree as ET
    text = Path(ros_env.PROFILE_PATH).read_text()
    assert ros_env.gnn_writer_profiles() in text, "regenerate: python -c 'from scripts import ros_env; " \
        "ros_env.write_gnn_writer_profiles()'"
    assert ros_env.GNN_PROFILE_ROBOTS >= ros_env.profile_participant_limit(ros_env.PROFILE_PATH)
    local = lambda el: el.tag.rsplit("}", 1)[-1]         # noqa: E731 - the tag without its namespace
    writers = {w.get("profile_name"): w for w in ET.parse(ros_env.PROFILE_PATH).getroot().iter()
               if local(w) == "data_writer"}
    assert set(writers) == {"coverage_loopback_writer"} | {f"/robot_{i}/gnn" for i in range(ros_env.GNN_PROFILE_ROBOTS)}
    for name, w in writers.items():
        values = {local(el): (el.text or "").strip() for el in w.iter()}
        assert values["disable_heartbeat_piggyback"] == "true", name     # what the default writer has
        if name != "coverage_loopback_writer":
            assert (values["sec"], values["nanosec"]) == (str(ros_env.GNN_HEARTBEAT_PERIOD_S), "0"), name
    # the LAN profile: the same periods, with Fast DDS's piggyback (loss is repaired at the next write)
    from scripts.swarm.lan import profile_xml
    lan = ET.fromstring(profile_xml("10.77.0.2", ["10.77.0.1", "10.77.0.2"]))
    periods = {w.get("profile_name"): [(el.text or "").strip() for el in w.iter() if local(el) == "sec"]
               for w in lan.iter() if local(w) == "data_writer"}
    one_second = [str(ros_env.GNN_HEARTBEAT_PERIOD_S)]
    assert periods == {f"/robot_{i}/gnn": one_second for i in range(ros_env.GNN_PROFILE_ROBOTS)}
    assert not [el for el in lan.iter() if local(el) == "disable_heartbeat_piggyback"]


def _submessages_while_publishing(tmp_path, topic: str) -> dict:
    """The probe writer's DATA and HEARTBEAT submessages on loopback while it publishes 120 samples
    for 6 s, from a capture started and stopped by the writer's marker files."""
    from scripts.capture_rtps import RtpsCapture

    def wait_for(path, procs):
        deadline = time.monotonic() + 60
        while not path.exists() and time.monotonic() < deadline and all(p.poll() is None for p in procs):
            time.sleep(0.01)
    procs, ready = [], tmp_path / f"ready_{topic.replace('/', '_')}"
    cap = None
    try:
        with ros_env.free_domain_id() as domain:
            env = ros_env.ros_environment(domain)
            for role in ("sub", "pub"):
                procs.append(subprocess.Popen([sys.executable, "-c", WRITER_PROBE, role, str(ready), topic, "120",
                                               "0.05"],
                                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
            wait_for(Path(f"{ready}.publishing"), procs)
            try:
                cap = RtpsCapture(["lo"]).start()
            except PermissionError:
                pytest.skip("raw packet capture needs CAP_NET_RAW")
            wait_for(Path(f"{ready}.published"), procs)
            cap.stop()
            writers, cap = cap.writers["lo"], None
            outs = [p.communicate(timeout=120) for p in procs]
    finally:
        if cap is not None:
            cap.stop()
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert "received 120" in outs[0][0], outs
    # the probe's writer: the one that sent the most DATA (discovery's and the nodes' own writers heartbeat too)
    probe = max((w for k, w in writers if k == "DATA" and not w[-1] & 0xC0),      # not a builtin entity
                key=lambda w: writers[("DATA", w)])
    return {"DATA": writers[("DATA", probe)], "HEARTBEAT": writers[("HEARTBEAT", probe)]}


def test_a_gnn_writer_heartbeats_three_times_as_often_as_the_others_and_never_with_a_sample(tmp_path):
    """The same 6 s of samples on /robot_3/gnn (its own profile: 1 s) and on another topic (the default
    writer's 3 s): counted per writer on loopback, 12-14 of its HEARTBEATs against 4 here, none with a DATA."""
    pytest.importorskip("rclpy")
    gnn = _submessages_while_publishing(tmp_path, "/robot_3/gnn")
    other = _submessages_while_publishing(tmp_path, "/period_check")
    assert gnn["DATA"] >= 100 and other["DATA"] >= 100, (gnn, other)
    assert gnn["HEARTBEAT"] >= 4 and gnn["HEARTBEAT"] >= 2 * other["HEARTBEAT"], (gnn, other)
    assert gnn["HEARTBEAT"] < 0.1 * gnn["DATA"], gnn
