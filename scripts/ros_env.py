"""Environment for every ROS 2 process of this project (pure Python, no rclpy import).

Every process we start gets:
  - RMW_IMPLEMENTATION=rmw_fastrtps_cpp
  - ROS_DOMAIN_ID: one per run, so concurrent runs on a host never hear each other
  - FASTRTPS_DEFAULT_PROFILES_FILE=config/fastdds_loopback.xml: all traffic on
    127.0.0.1, every socket bound to 127.0.0.1, and discovery past the rmw's 32-process
    cap. If that file failed to load, Fast DDS would silently fall back to multicast on
    all interfaces, so a missing file is an error here.
  - ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (project rule). With it rmw_fastrtps (Jazzy)
    appends its own UDPv4 transport, with no interface whitelist, to the profile's; that
    transport binds two send-only sockets (0.0.0.0 and the host's interface address, ephemeral
    ports) that no RTPS traffic reaches: every receiving socket is on 127.0.0.1
    (docs/ros_stack.md, "Loopback only: what binds where").

Real robots talk across hosts (e.g. through a bridge) and opt out of the loopback
profile explicitly with COVERAGE_DDS_PROFILE=none: then FASTRTPS_DEFAULT_PROFILES_FILE
is left as the base environment has it. COVERAGE_DDS_PROFILE=<path>
uses another profile file instead (which must keep itself on loopback); unset or empty means
PROFILE_PATH. A swarm across hosts passes lan_profile= (the launcher's --network lan, scripts/swarm/lan.py).

The rest of the environment is passed through unchanged: the ROS wheels re-exec Python
once to set LD_LIBRARY_PATH and mark it with _ROS_WHEELS_BOOTSTRAP_COMPLETE=1; a child
that inherits the marker without the library path cannot load libtinyxml2.
"""
from __future__ import annotations

import errno
import fcntl
import os
import random
import socket
import subprocess
import sys
from pathlib import Path

PROFILE_PATH = str(Path(__file__).resolve().parent.parent / "config" / "fastdds_loopback.xml")
LOCK_DIR = "/tmp/coverage_ros_domains"
DOMAIN_RANGE = range(1, 101)
RMW = "rmw_fastrtps_cpp"

# Claims made implicitly by ros_environment(); kept alive for the life of this process.
_implicit_claims: list["DomainClaim"] = []


class DomainClaim(int):
    """A domain id (an int) that also holds the flock on its lock file.

    The claim lasts until release() (or `with`, or process exit). The lock fd is not
    inherited by children, so the claiming process (the launcher) must outlive the run.
    """

    _fds: list[int] = []

    @classmethod
    def _holding(cls, domain_id: int, fds: list[int]) -> "DomainClaim":
        claim = cls(domain_id)
        claim._fds = list(fds)
        return claim

    def release(self) -> None:
        while self._fds:
            os.close(self._fds.pop())  # closing drops the flock

    def __enter__(self) -> "DomainClaim":
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def __del__(self) -> None:
        self.release()


def _port_taken(port: int) -> bool:
    """True if a UDP socket is bound on 127.0.0.1:``port`` (a bind probe)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                return True
            raise
    return False


def _ports_free(domain_id: int) -> bool:
    """True if the RTPS discovery ports of participant 0 are free on 127.0.0.1.

    7400+250*id is the multicast discovery port, 7410+250*id the first unicast
    metatraffic port. This catches DDS processes that do not use our lock files.
    """
    base = 7400 + 250 * domain_id
    return not any(_port_taken(port) for port in (base, base + 10))


# Fast DDS's port mapping (RTPS 9.6.1.1): domain d's metatraffic unicast port of participant p is
# 7400 + 250 d + 10 + 2 p, its user unicast port one more.  A participant whose port is taken tries
# the next (p + 1) up to ``mutation_tries`` times (default 100), and discovery reaches the ports of
# p < ``maxInitialPeersRange`` only.  Past either bound a participant hears nobody and nobody hears it:
# measured here, the 102nd process of a domain was alone (docs/ros_stack.md, "Participants per host").
PORT_BASE, DOMAIN_GAIN, PARTICIPANT_GAIN, METATRAFFIC_OFFSET, USER_OFFSET = 7400, 250, 2, 10, 11
DEFAULT_MUTATION_TRIES = 100


def profile_participant_limit(profile: str) -> int | None:
    """How many participants of one domain on one host discover each other under this Fast DDS
    profile: min(maxInitialPeersRange of its UDPv4 transports, mutation_tries + 1).  None when the
    profile sets no initial-peers range (its discovery is not unicast probing, e.g. multicast)."""
    import xml.etree.ElementTree as ET
    try:
        root = ET.parse(profile).getroot()
    except ET.ParseError as exc:
        raise ValueError(str(exc)) from None
    local = lambda el: el.tag.rsplit("}", 1)[-1]         # noqa: E731 - the tag without its namespace
    ranges = [int(el.text or "") for el in root.iter() if local(el) == "maxInitialPeersRange"]
    tries = [int(el.text or "") for el in root.iter() if local(el) == "mutation_tries"]
    if not ranges:
        return None
    return min(min(ranges), (min(tries) if tries else DEFAULT_MUTATION_TRIES) + 1)


# rmw_fastrtps gives a publisher the <data_writer> profile named after its topic (before mangling), so
# the loopback and LAN profiles carry one per robot's GNN topic.  A new GNN reader that missed the
# writer's first push of its history waits for the writer's periodic heartbeat (piggyback is off):
# 3 s by default, 1 s on these writers, which lets robots subscribe runtime.subscription_lead_steps = 3
# steps ahead instead of 12 (docs/ros_stack.md, "Subscription lead").  Their other settings are the
# default writer profile's (a named profile starts from Fast DDS's defaults, not from that one).
GNN_PROFILE_ROBOTS = 160          # robot ids below the loopback profile's participant limit
GNN_HEARTBEAT_PERIOD_S = 1
GNN_PROFILES_BEGIN = "<!-- BEGIN gnn writer profiles: generated by scripts/ros_env.py gnn_writer_profiles() -->"
GNN_PROFILES_END = "<!-- END gnn writer profiles -->"


def gnn_writer_profiles(indent: str = "    ", piggyback: bool = False) -> str:
    """The <data_writer> profiles of /robot_<i>/gnn, i < GNN_PROFILE_ROBOTS, between the BEGIN and END
    comments (the lines of config/fastdds_loopback.xml that a test compares).  ``piggyback``: keep Fast
    DDS's heartbeat with each sample (the LAN profile: a lost sample is repaired at the next write)."""
    one = ['<data_writer profile_name="/robot_{i}/gnn">',
           '  <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>',
           '  <times><heartbeatPeriod><sec>{s}</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>']
    if piggyback:
        del one[1]
    lines = [GNN_PROFILES_BEGIN]
    for i in range(GNN_PROFILE_ROBOTS):
        lines += [line.format(i=i, s=GNN_HEARTBEAT_PERIOD_S) for line in one]
    return "\n".join(indent + line for line in lines + [GNN_PROFILES_END]) + "\n"


def write_gnn_writer_profiles(profile: str = "") -> None:
    """Rewrite the generated block of a profile (default: the loopback one) from gnn_writer_profiles()."""
    path = Path(profile or PROFILE_PATH)
    text = path.read_text()
    head, rest = text.split(GNN_PROFILES_BEGIN, 1)
    tail = rest.split(GNN_PROFILES_END, 1)[1]
    path.write_text(head.rstrip(" ") + gnn_writer_profiles()[:-1] + tail)


def domains_spanned(domain_id: int, participants: int) -> range:
    """The domain ids whose port ranges the unicast ports of ``participants`` participants of
    ``domain_id`` reach into (beyond about 120 participants the next domain's)."""
    top = USER_OFFSET + PARTICIPANT_GAIN * (max(1, participants) - 1)     # the last one's user port
    return range(domain_id, domain_id + 1 + top // DOMAIN_GAIN)


def participants_present(domain_id: int, max_participants: int = 32) -> bool:
    """True if a DDS participant holds one of the domain's first unicast metatraffic ports on
    127.0.0.1 (7410 + 250 id + 2 k): someone is in the domain, whether or not its names are known yet."""
    base = PORT_BASE + DOMAIN_GAIN * domain_id + METATRAFFIC_OFFSET
    return any(_port_taken(base + PARTICIPANT_GAIN * k) for k in range(max_participants))


def free_domain_id(rng: random.Random | None = None) -> DomainClaim:
    """Claim a ROS domain id in 1..100 that no other run on this host is using.

    Method: an exclusive, non-blocking fcntl.flock on /tmp/coverage_ros_domains/<id>.lock
    (the kernel drops it when the holder dies, so no stale claims), plus a bind probe of
    the id's discovery ports to skip domains used by foreign DDS processes. Ids are tried
    in random order (rng) so parallel runs rarely contend. The returned value is an int
    that holds the lock; keep it referenced for as long as the run lasts.
    """
    rng = rng or random.Random()
    ids = list(DOMAIN_RANGE)
    rng.shuffle(ids)
    for i in ids:
        fd = _try_lock(_lock_path(i))
        if fd is None:
            continue
        if not _ports_free(i):
            os.close(fd)
            continue
        return DomainClaim._holding(i, [fd])
    raise RuntimeError(f"no free ROS domain id in {DOMAIN_RANGE.start}..{DOMAIN_RANGE.stop - 1}")


class DomainBusy(RuntimeError):
    """Another launcher runs in this domain."""


def claim_for_launch(domain_id: int, participants: int = 1) -> DomainClaim:
    """A launcher's hold on its domain, also when the domain came from the environment.

    Two locks: ``<id>.launch.lock`` (one launcher per domain: DomainBusy when another launcher holds
    it) and, when free, the domain's claim ``<id>.lock`` (so free_domain_id skips it).  The claim may
    be held already by whoever chose the domain for us (a test, a benchmark): that is not a conflict.
    A run of more participants than one domain's ports hold also claims the next domains
    (``domains_spanned``): DomainBusy when another run holds one or a DDS process uses its ports.
    """
    fd = _try_lock(os.path.join(LOCK_DIR, f"{int(domain_id)}.launch.lock"))
    if fd is None:
        raise DomainBusy(f"ROS_DOMAIN_ID={int(domain_id)} is in use by another launcher on this host")
    fds = [fd]
    claim = _try_lock(_lock_path(int(domain_id)))
    fds += [] if claim is None else [claim]
    for extra in domains_spanned(int(domain_id), participants)[1:]:
        more = [_try_lock(os.path.join(LOCK_DIR, f"{extra}.launch.lock")), _try_lock(_lock_path(extra))]
        if None in more or not _ports_free(extra):
            for f in fds + [m for m in more if m is not None]:
                os.close(f)
            raise DomainBusy(f"{participants} participants on ROS_DOMAIN_ID={int(domain_id)} use the ports of "
                             f"domain {extra} too, and domain {extra} is in use on this host (pick another domain)")
        fds += more
    return DomainClaim._holding(int(domain_id), fds)


def _lock_path(domain_id: int) -> str:
    return os.path.join(LOCK_DIR, f"{domain_id}.lock")


def _try_lock(path: str) -> int | None:
    """An fd holding an exclusive flock on ``path``, or None when another open file holds it."""
    os.makedirs(LOCK_DIR, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


LAN_DISCOVERY_RANGE = "SUBNET"   # with a LAN profile: the profile decides (docs/ros_stack.md, "Swarm across hosts")


def ros_environment(domain_id: int | None = None, base: dict | None = None, lan_profile: str | None = None) -> dict:
    """Copy of `base` (default os.environ) with this project's ROS/DDS settings.

    ``lan_profile``: a LAN profile (scripts/swarm/lan.py) instead of the loopback one, with
    ROS_AUTOMATIC_DISCOVERY_RANGE=LAN_DISCOVERY_RANGE (COVERAGE_DDS_PROFILE is not consulted).

    ROS_DOMAIN_ID: `domain_id` if given, else the base's ROS_DOMAIN_ID if set, else a
    domain claimed with free_domain_id() and held until this process exits.
    Raises FileNotFoundError if the loopback profile is needed but missing.
    """
    env = dict(os.environ if base is None else base)
    if domain_id is None and env.get("ROS_DOMAIN_ID", "") == "":
        claim = free_domain_id()
        _implicit_claims.append(claim)
        domain_id = claim
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST" if lan_profile is None else LAN_DISCOVERY_RANGE
    env["RMW_IMPLEMENTATION"] = RMW
    if lan_profile is not None:
        if not os.path.isfile(lan_profile):
            raise FileNotFoundError(f"Fast DDS profile not found: {lan_profile}")
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = os.path.abspath(lan_profile)
        return env

    choice = env.get("COVERAGE_DDS_PROFILE", "")
    if choice.lower() != "none":
        profile = choice or PROFILE_PATH
        if not os.path.isfile(profile):
            raise FileNotFoundError(f"Fast DDS profile not found: {profile}")
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = os.path.abspath(profile)
    return env


def shm_clean(venv_bin: str | None = None) -> bool:
    """Remove Fast DDS shared-memory files left by dead (e.g. SIGKILLed) processes.

    Runs `<venv_bin>/fastdds shm clean` (default: this interpreter's bin dir); it only
    removes segments whose owner is gone. Returns False if the tool is absent or fails.
    Seen to remove segments of other live runs too (issue 14, case 11): a launcher cleans up after
    its own run with scripts.swarm.shm.clean instead.
    """
    venv_bin = venv_bin or os.path.dirname(sys.executable)
    tool = os.path.join(venv_bin, "fastdds")
    if not os.access(tool, os.X_OK):
        return False
    env = dict(os.environ)
    # The wrapper runs `python3` from PATH; make that the venv's interpreter.
    env["PATH"] = venv_bin + os.pathsep + env.get("PATH", "")
    try:
        r = subprocess.run([tool, "shm", "clean"], env=env, capture_output=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0
