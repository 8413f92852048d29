"""How many DDS participants of one domain on this host discover each other (docs/ros_stack.md,
"Participants per host").

    python scripts/discovery_probe.py --participants 40,110,130 --window-s 60 [--server]

For each count n it claims a free domain, forks n children from this process (which imported rclpy
but never initialised it, as the launcher's fork server does), and each child starts one node with a
publisher and a subscription on /probe.  After the last child is up it waits --window-s, then every
child reports the most /probe publishers it ever saw and when it first saw all n.  A child that saw
only its own is isolated: nobody discovered it.  Also: ``lost``, the peers a child saw and then lost
again (a lease that ran out under load, say); ``udp_drops``, the datagrams the kernel dropped at the
children's full sockets over their life; ``median_timeline_5s``, how many a child saw, every 5 s.
--server runs the Fast DDS discovery server (scripts/swarm/discovery.py) and makes every child its
client.  The profile is the project's (COVERAGE_DDS_PROFILE picks another).  Every child is stopped by PID; the last line is key=value.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

from scripts import ros_env

TOPIC = "/probe"


def udp_drops(ports: set[int]) -> dict[str, int]:
    """Datagrams the kernel dropped at these local UDP ports (a full receive buffer), from /proc/net/udp:
    at the participant's discovery (metatraffic) port, its user-data port (the next one), elsewhere."""
    drops = {}
    with open("/proc/net/udp") as f:
        next(f)
        for line in f:
            cols = line.split()
            port = int(cols[1].rsplit(":", 1)[1], 16)
            if port in ports:
                drops[port] = drops.get(port, 0) + int(cols[-1])
    meta = min((p for p in ports if p >= 7400 and p % 2 == 0 and p + 1 in ports), default=None)
    out = {"discovery_port": drops.pop(meta, 0), "user_port": drops.pop(meta + 1, 0) if meta else 0}
    out["other"] = sum(drops.values())
    return out


def child(k: int, n: int, folder: Path, lean: bool) -> None:
    import rclpy
    from rclpy.parameter import Parameter
    from std_msgs.msg import Int32
    rclpy.init()
    # lean: none of the services an rclpy node adds by itself (parameters, type description) and no
    # rosout writer, so fewer endpoints for discovery to exchange
    node = rclpy.create_node(f"discovery_probe_{k}", start_parameter_services=not lean, enable_rosout=not lean,
                             parameter_overrides=[Parameter("start_type_description_service", value=not lean)])
    node.create_publisher(Int32, TOPIC, 10)
    node.create_subscription(Int32, TOPIC, lambda msg: None, 10)
    started, saw_all, most, seen, lost_at, timeline = time.time(), None, 0, 0, [], []
    (folder / f"{k}.ready").touch()
    while not (folder / "stop").exists():
        rclpy.spin_once(node, timeout_sec=0.2)
        before, seen = seen, node.count_publishers(TOPIC)
        if seen < before:                # peers seen, then gone again (a lease that ran out, say)
            lost_at.append((time.time(), before - seen))
        most = max(most, seen)
        if saw_all is None and seen >= n:
            saw_all = time.time()
        if time.time() - started >= 5 * len(timeline):
            timeline.append(seen)        # every 5 s from this child's start
    import psutil
    ports = sorted({c.laddr.port for c in psutil.Process().net_connections(kind="udp4") if c.laddr})
    drops = udp_drops(set(ports))
    (folder / f"{k}.json").write_text(json.dumps({"k": k, "most": most, "final": seen, "lost_at": lost_at[:1000],
                                                  "started": started, "saw_all": saw_all, "udp_ports": ports,
                                                  "udp_drops": drops, "timeline_5s": timeline}))


def probe(n: int, window_s: float, server: bool, lean: bool, stagger_s: float = 0.0) -> dict:
    claim = ros_env.free_domain_id()
    env = ros_env.ros_environment(int(claim))
    folder = Path(tempfile.mkdtemp(prefix=f"discovery_probe_{n}_"))
    saved = dict(os.environ)
    os.environ.update(env)               # the children read it at rclpy.init
    disc, pids, stop_t = None, [], float("inf")
    try:
        if server:
            from scripts.swarm.discovery import DiscoveryServer
            disc = DiscoveryServer(folder / "server.log", env)
            os.environ["ROS_DISCOVERY_SERVER"] = disc.start()
        t0 = time.time()
        for k in range(n):
            pid = os.fork()
            if pid == 0:                 # the child never returns into the parent's code
                code = 1
                try:
                    child(k, n, folder, lean)
                    code = 0
                finally:
                    os._exit(code)       # skips the participant's destructor, which can hang at exit
            pids.append(pid)
            time.sleep(stagger_s)
        while sum((folder / f"{k}.ready").exists() for k in range(n)) < n and time.time() - t0 < 600:
            time.sleep(0.5)
        up_s = time.time() - t0
        time.sleep(window_s)
        stop_t = time.time()             # losses after this are children that stopped
        (folder / "stop").touch()
        deadline = time.time() + 30
        for pid in pids:
            while not os.waitpid(pid, os.WNOHANG)[0] and time.time() < deadline:
                time.sleep(0.05)
    finally:
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
            except (ProcessLookupError, ChildProcessError):
                pass
        if disc is not None:
            disc.stop()
        os.environ.clear()
        os.environ.update(saved)
        claim.release()
        ros_env.shm_clean()
    rows = [json.loads((folder / f"{k}.json").read_text()) for k in range(n) if (folder / f"{k}.json").exists()]
    for r in rows:
        r["lost"] = sum(m for t, m in r["lost_at"] if t < stop_t)
    first = min((r["started"] for r in rows), default=t0)
    full = sorted(r["saw_all"] - first for r in rows if r["saw_all"])
    most = sorted(r["most"] for r in rows)
    return {"n": n, "nodes": "lean" if lean else "full", "up_s": round(up_s, 1), "reported": len(rows), "saw_all": len(full),
            "last_saw_all_s": round(full[-1], 1) if len(full) == n else None,
            "median_seen": most[len(most) // 2] if most else 0,
            "lost": sum(r["lost"] for r in rows), "losing": sum(r["lost"] > 0 for r in rows),
            "udp_drops": {k: sum(r["udp_drops"][k] for r in rows) for k in ("discovery_port", "user_port", "other")},
            "median_timeline_5s": [sorted(t)[len(t) // 2] for t in zip(*(r["timeline_5s"] for r in rows))],
            "isolated": [r["k"] for r in rows if r["most"] <= 1], "folder": str(folder),
            "isolated_ports": {r["k"]: r["udp_ports"] for r in rows if r["most"] <= 1}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--participants", default="40,110", help="comma-separated counts")
    ap.add_argument("--window-s", type=float, default=60.0, help="how long to watch after the last one is up")
    ap.add_argument("--server", action="store_true", help="through the Fast DDS discovery server")
    ap.add_argument("--nodes", choices=("full", "lean", "both"), default="full",
                    help="lean: no parameter or type-description services, no rosout; both: full and lean "
                         "alternating --repeats times per count, and their ratio of times to all-seen-all")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--stagger-s", type=float, default=0.0, help="pause between two children's starts")
    args = ap.parse_args(argv)
    try:
        counts = [int(c) for c in args.participants.split(",")]
    except ValueError:
        ap.error(f"--participants: expected comma-separated integers, got {args.participants!r}")
    if any(c < 2 or c > 400 for c in counts) or not args.window_s > 0 or not 0 <= args.stagger_s <= 10:
        ap.error("--participants must be in 2..400, --window-s > 0 and --stagger-s in 0..10")
    import importlib
    for module in ("rclpy", "std_msgs.msg"):     # before the forks, so each child starts warm; never initialised here
        importlib.import_module(module)
    kinds = {"full": [False], "lean": [True], "both": [False, True]}[args.nodes]
    times = {False: [], True: []}
    for n in counts:
        for _ in range(max(1, args.repeats)):
            for lean in kinds:
                r = probe(n, args.window_s, args.server, lean, args.stagger_s)
                print(json.dumps(r), flush=True)
                times[lean].append(r["last_saw_all_s"])
                last = r
    tail = ""
    if args.nodes == "both" and None not in times[False] + times[True]:
        import statistics
        full, lean = statistics.median(times[False]), statistics.median(times[True])
        tail = f" full_all_seen_s={full:.1f} lean_all_seen_s={lean:.1f} lean_over_full={lean / full:.2f}"
    print(f"participants={last['n']} saw_all={last['saw_all']} isolated={len(last['isolated'])} "
          f"median_seen={last['median_seen']} lost={last['lost']} udp_drops={sum(last['udp_drops'].values())} "
          f"up_s={last['up_s']}{tail}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
