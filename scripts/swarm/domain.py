"""The launch's ROS domain: claimed for this launcher alone, and empty of coverage nodes before any starts.

``claim`` takes the domain's launch lock (scripts/ros_env.py), also for a domain given by
ROS_DOMAIN_ID.  ``check_empty`` runs the graph probe (this module as a script) in a short-lived
subprocess, so the launcher itself never initialises rclpy (it forks the nodes): the probe joins the
domain, waits for discovery, prints the node names and the publishers on our topics as JSON, exits.

    python -m scripts.swarm.domain [--wait-s 2] [--until-any]      # in the domain's environment
"""
from __future__ import annotations

import json
import subprocess
import sys

from scripts import ros_env
from scripts.swarm.spec import REPO, LaunchError

COVERAGE_NODES = ("world_sim", "dual_coordinator", "robot_node", "standin_driver", "recorder", "bag_recorder")
TOPICS = ("/world/info", "/world/tick", "/coverage/costs", "/coverage/dual_weights", "/swarm/beacon",
          "/swarm/status")
PROBE_NODE = "coverage_domain_probe"


def claim(env: dict, participants: int = 1) -> ros_env.DomainClaim:
    try:
        return ros_env.claim_for_launch(int(env["ROS_DOMAIN_ID"]), participants)
    except ros_env.DomainBusy as exc:
        raise LaunchError(f"refusing to start: {exc}") from None


def probe(env: dict, wait_s: float = 2.0, until_any: bool = False, timeout_s: float = 60.0) -> dict:
    """The domain's graph after ``wait_s`` (sooner once a coverage node, or with ``until_any`` any node, shows)."""
    from world_sim.ros_common import set_parent_death_signal
    try:
        r = subprocess.run([sys.executable, "-m", "scripts.swarm.domain", "--wait-s", str(wait_s)]
                           + (["--until-any"] if until_any else []), env=env,
                           cwd=str(REPO), capture_output=True, text=True, timeout=timeout_s,
                           preexec_fn=set_parent_death_signal)
    except subprocess.TimeoutExpired:
        raise LaunchError(f"the domain probe did not answer in {timeout_s:.0f} s") from None
    try:
        return json.loads(r.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        raise LaunchError(f"the domain probe failed (code {r.returncode}): {r.stderr.strip()[-500:]}") from None


def check_empty(env: dict, wait_s: float = 2.0, busy_wait_s: float = 8.0) -> list[str]:
    """LaunchError when a coverage node is already in the domain; returns the other publishers on our
    topics (an injector, a bridge: not refused, their messages are dropped by run id)."""
    graph = probe(env, wait_s)
    if not graph["nodes"] and ros_env.participants_present(int(env["ROS_DOMAIN_ID"])):
        graph = probe(env, busy_wait_s, until_any=True)   # someone is there (the probe has exited): its names
    ours = _ours(graph)
    if ours:
        raise LaunchError(f"refusing to start: ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} already has the coverage "
                          f"nodes {', '.join(ours)} (another run? pick another domain or stop it)")
    return sorted({f"{n} on {t}" for t, names in graph["publishers"].items() for n in names})


def _ours(graph: dict) -> list[str]:
    return sorted(n for n in graph["nodes"] if n.rsplit("/", 1)[-1] in COVERAGE_NODES)


def _probe_main(wait_s: float, until_any: bool) -> int:
    import time
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from world_sim.ros_common import exit_process
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(PROBE_NODE)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    name = lambda ns, n: f"{ns.rstrip('/')}/{n}"  # noqa: E731
    deadline = time.monotonic() + wait_s
    while True:               # until wait_s, or a coverage node is seen (the launch is refused anyway)
        executor.spin_once(timeout_sec=0.1)
        nodes = [name(ns, n) for n, ns in node.get_node_names_and_namespaces() if n != PROBE_NODE]
        if time.monotonic() > deadline or _ours({"nodes": nodes}) or (until_any and nodes):
            break
    pubs = {t: [name(i.node_namespace, i.node_name) for i in node.get_publishers_info_by_topic(t)] for t in TOPICS}
    print(json.dumps({"nodes": nodes, "publishers": {t: p for t, p in pubs.items() if p}}), flush=True)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    exit_process(0)
    return 0


if __name__ == "__main__":
    import argparse
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--wait-s", type=float, default=2.0)
    ap.add_argument("--until-any", action="store_true", help="return once any node is known")
    a = ap.parse_args()
    raise SystemExit(_probe_main(a.wait_s, a.until_any))
