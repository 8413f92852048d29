"""Benchmark of the ROS 2 stack: lockstep control steps/s with the exact decentralized LPAC GNN.

    python scripts/bench_stack.py --robots 8,16,32 --steps 30 --out runs/bench_stack

For each N it runs ``launch_swarm.launch`` (world_sim + dual_coordinator + N robot processes, the
paper's config unless --config, LPAC with the shipped model when it exists, else random weights for
the same config: the cost of a step does not depend on the weights) and reports:
  steps/s       lockstep steps per second, steps 1..S (step 0 includes start-up work)
  round median / p99   per-robot GNN round latency: from sending a round's packet to holding every
                neighbour's packet of that round (ms)
  discovery     process start to step 0 (every robot ready, endpoints matched), seconds
  memory        RSS and PSS per robot process (median), world_sim and dual_coordinator (MiB)
  degree        mean number of in-range neighbours (how much GNN traffic there is)
  messages      per robot and step: beacons received, all messages received (beacons, GNN packets,
                tick, pose, observation, dual weights) and sent (beacon, packets, command), from the traces
  CPU           per step: world_sim's and a robot's (median; all threads, and its main thread alone:
                the rest is DDS's threads)
  stalled steps steps whose slowest robot took over 4x the median of those, and the slowest one (s)
  equals Episode  the run against the in-process Episode, bit for bit (positions, costs, lambda; LPAC
                computed robot by robot as the nodes do: scripts/swarm/exact.py)
--beacons cells,all runs each N with the partitioned beacons and with the old all-to-all topic in the
same call (--discovery simple,server and --node-services on,off likewise); --world-scale scales the
world side with sqrt(N / 32) (the density of 32 robots).
--packet-path typed,lean runs each N with the old typed GNN packets (and one spin_once per callback) and
the lean path (raw CDR packets, the executor's own spin loop; the default), alternated --repeats times,
and ends with the medians of each and lean / typed (rate_ratio_<N>, cpu_ratio_<N>).
Writes OUT/bench.md and OUT/bench.json; the last line is key=value.

    python scripts/bench_stack.py --robots 32,64,128 --beacons cells,all --world-scale --steps 30

    python scripts/bench_stack.py --robots 16 --compare-viz --repeats 3 --out runs/bench_viz

--compare-viz runs each N with world_sim's /viz topics off and on (--viz-rate-hz, default 1 Hz),
alternating off/on --repeats times in the same call, and reports the median steps/s of each and their
ratio (on / off; 1.0 = no cost): viz_ratio_<N> on the last line.  An "on" run has a viewer subscribed to
/viz/markers and /viz/phi_lambda in its domain, as RViz or Foxglove would be: world_sim builds the /viz
messages only for a subscriber.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from scripts import ros_env  # noqa: E402
from scripts.swarm.exact import episode_difference  # noqa: E402
from scripts.swarm.spec import LaunchSpec  # noqa: E402
from world_sim.config import load_config  # noqa: E402
from world_sim.ros_common import set_parent_death_signal  # noqa: E402


def _traces(out: Path, n: int):
    rounds, beacons, degrees, io, slowest = [], [], [], [], {}
    for i in range(n):
        for line in (out / f"robot_{i}.trace.jsonl").read_text().splitlines():
            r = json.loads(line)
            if r.get("final") or r["step"] == 0:
                continue
            rounds += r["round_s"]
            beacons.append(r["beacon_s"])
            degrees.append(len(r["neighbours"]))
            io.append(r.get("io", {}))
            slowest[r["step"]] = max(slowest.get(r["step"], 0.0), r.get("step_s", 0.0))
    return np.array(rounds), np.array(beacons), np.array(degrees), io, slowest


STALL_FACTOR = 4.0      # a step whose slowest robot took this many times the median step has stalled


def stalls(slowest_by_step: dict) -> tuple[int, float]:
    """Stalled steps (the slowest robot's step over STALL_FACTOR x the median of those) and the slowest
    step (s): a median rate hides a few steps that wait seconds (docs/ros_stack.md, 'Subscription lead')."""
    t = np.array(list(slowest_by_step.values()), np.float64)
    if t.size == 0:
        return 0, float("nan")
    return int((t > STALL_FACTOR * np.median(t)).sum()), float(t.max())


def _per_step(io: list, *keys) -> float:
    """Mean over robots and steps of the messages counted under ``keys``."""
    return float(np.mean([sum(r.get(k, 0) for k in keys) for r in io])) if io else float("nan")


def bench_one(n: int, args, model: str | None, viz_rate_hz: float | None = None, tag: str = "",
              beacons: str | None = None, config: str | None = None, node_services: str = "on",
              discovery: str | None = None, packet_path: str | None = None, env: dict | None = None) -> dict:
    """One launch; ``env``: the launcher's environment (a domain of its own is claimed when it names none)."""
    discovery = discovery or args.discovery.split(",")[0]
    out = Path(args.out) / f"n{n}{tag}"
    # --overwrite: a rerun of the benchmark replaces its earlier runs
    spec = LaunchSpec(n, args.steps, args.controller, "fair", str(out), overwrite=True, config=config or args.config,
                      model=model if args.controller == "lpac" else None, spawn=args.spawn, no_progress=True,
                      gnn=args.gnn, viz_rate_hz=viz_rate_hz, beacons=beacons, discovery=discovery,
                      node_services=None if node_services == "on" else node_services, packet_path=packet_path)
    t0 = time.monotonic()
    # One launcher process per run: each run's own domain claim and fork server.
    r = subprocess.run(spec.command(), capture_output=True, text=True, preexec_fn=set_parent_death_signal, env=env)
    if r.returncode != 0:
        raise SystemExit(f"bench_stack: launch_swarm.py failed for N={n} (code {r.returncode}):\n{r.stderr[-3000:]}")
    s = json.loads((out / "launch_summary.json").read_text())
    rounds, beacon_s, degrees, io, slowest = _traces(out, n)
    stalled, slowest_s = stalls(slowest)
    mem = s["memory_kib"]
    cpu = s["cpu_ms_per_step"]
    robot_rss = [mem[f"robot_{i}"].get("rss_kib", np.nan) for i in range(n)]
    robot_pss = [mem[f"robot_{i}"].get("pss_kib", np.nan) for i in range(n)]
    row = {"robots": n, "steps": args.steps, "steps_per_s": s["steps_per_s"], "discovery_s": s["discovery_s"],
           "round_median_ms": float(np.median(rounds) * 1e3) if len(rounds) else None,
           "round_p99_ms": float(np.percentile(rounds, 99) * 1e3) if len(rounds) else None,
           "beacon_median_ms": float(np.median(beacon_s) * 1e3), "beacons": beacons or "config",
           "stalled_steps": stalled, "slowest_step_s": slowest_s,
           "node_services": node_services, "label": tag[1:] or (beacons or "config"),
           "packet_path": packet_path or "config",
           "beacons_in_per_step": _per_step(io, "beacons_in"),
           "msgs_in_per_step": _per_step(io, "beacons_in", "packets_in", "world_in"),
           "msgs_out_per_step": _per_step(io, "beacons_out", "packets_out") + 1.0,     # + the command
           "mean_degree": float(degrees.mean()),
           "robot_rss_mib": float(np.median(robot_rss) / 1024), "robot_pss_mib": float(np.median(robot_pss) / 1024),
           "world_sim_rss_mib": mem["world_sim"].get("rss_kib", 0) / 1024,
           "world_sim_pss_mib": mem["world_sim"].get("pss_kib", 0) / 1024,
           "dual_pss_mib": mem["dual_coordinator"].get("pss_kib", 0) / 1024,
           "total_pss_mib": sum(m.get("pss_kib", 0) for m in mem.values()) / 1024,
           "world_sim_cpu_ms_per_step": cpu["world_sim"],
           "robot_cpu_ms_per_step": float(np.median([cpu[f"robot_{i}"] for i in range(n)])),
           "robot_main_cpu_ms_per_step": float(np.median([s["main_thread_cpu_ms_per_step"][f"robot_{i}"]
                                                          for i in range(n)])),
           # share of all cores busy in our processes during the steady steps (1.0: CPU-bound)
           "cpu_busy": sum(cpu.values()) * s["steps_per_s"] / 1e3 / os.cpu_count(),
           "wall_s": time.monotonic() - t0, "spawn": args.spawn, "killed": s["killed"], "shm_left": s["shm_left"]}
    row["controller"], row["discovery"] = args.controller, discovery
    difference = episode_difference(out, args.controller, model)   # (dcvt has no model)
    row["exact"] = difference is None
    if difference:
        print(f"N={n}: the run differs from the in-process Episode: {difference}", flush=True)
    print(json.dumps(row), flush=True)
    return row


def sized_config(cfg, n: int, out: Path):
    """The config with the world side scaled by sqrt(N / 32), rounded to whole pixels; written to
    OUT/config_n<N>.toml for the launcher."""
    from world_sim.config import dump_toml
    res = cfg.world.resolution_m_per_px
    side = max(res, round(cfg.world.size_m * (n / 32) ** 0.5 / res) * res)
    cfg = cfg.replace(**{"world.size_m": float(side)})
    (out / f"config_n{n}.toml").write_text(dump_toml(cfg))
    return cfg


# A /viz viewer, as RViz or Foxglove would subscribe; on SIGTERM it prints how many messages it got.
VIEWER = r"""
import json, signal, rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from nav_msgs.msg import OccupancyGrid
from visualization_msgs.msg import MarkerArray
stop, got = [], {"/viz/markers": 0, "/viz/phi_lambda": 0}
signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node("viz_viewer")
q = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
for topic, kind in (("/viz/markers", MarkerArray), ("/viz/phi_lambda", OccupancyGrid)):
    node.create_subscription(kind, topic, lambda m, t=topic: got.__setitem__(t, got[t] + 1), q)
print("ready", flush=True)
while not stop:
    rclpy.spin_once(node, timeout_sec=0.1)
print(json.dumps(got), flush=True)
node.destroy_node()
rclpy.shutdown()
import os; os._exit(0)
"""


def watched_run(n: int, args, model: str, tag: str) -> dict:
    """bench_one with the viz on and a viewer subscribed in the run's domain."""
    claim = ros_env.free_domain_id()
    env = ros_env.ros_environment(claim)
    viewer = subprocess.Popen([sys.executable, "-c", VIEWER], env=env, stdout=subprocess.PIPE, text=True,
                              preexec_fn=set_parent_death_signal)
    try:
        if viewer.stdout.readline().strip() != "ready":
            raise SystemExit(f"bench_stack: the /viz viewer did not start (code {viewer.poll()})")
        row = bench_one(n, args, model, args.viz_rate_hz, tag, env=env)
    finally:
        viewer.send_signal(signal.SIGTERM)
        try:
            out, _ = viewer.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            viewer.kill()
            out, _ = viewer.communicate()
        claim.release()
    lines = out.strip().splitlines()
    row["viz_seen"] = json.loads(lines[-1]) if lines else {}
    if not row["viz_seen"].get("/viz/markers"):
        raise SystemExit(f"bench_stack: the /viz viewer got no markers in {tag[1:]} ({row['viz_seen']})")
    return row


def compare_viz(n: int, args, model: str) -> dict:
    """Alternate viz off / on (watched), so drift in the machine's load hits both alike."""
    off, on, seen = [], [], []
    for k in range(args.repeats):
        off.append(bench_one(n, args, model, 0.0, f"_viz_off_{k}")["steps_per_s"])
        row = watched_run(n, args, model, f"_viz_on_{k}")
        on.append(row["steps_per_s"])
        seen.append(row["viz_seen"])
    return {"robots": n, "off": off, "on": on, "viz_seen": seen, "off_median": float(np.median(off)),
            "on_median": float(np.median(on)), "ratio": float(np.median(on) / np.median(off))}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", default="8,16,32")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--config", default=None)
    ap.add_argument("--spawn", default="fork", choices=("fork", "exec"))
    ap.add_argument("--gnn", default="exact", choices=("exact", "delayed"),
                    help="exact: the paper's L x K rounds per step (the target); delayed: one packet per step")
    ap.add_argument("--out", default="runs/bench_stack")
    ap.add_argument("--controller", default="lpac", choices=("lpac", "dcvt"),
                    help="every run is checked against the in-process Episode bit for bit ('exact'; LPAC "
                         "computed robot by robot, as the nodes do: scripts/swarm/exact.py)")
    ap.add_argument("--discovery", default="simple", help="comma-separated: simple (every participant meets "
                    "every other) and/or server (a Fast DDS Discovery Server on 127.0.0.1), e.g. simple,server: "
                    "each N with both, in one call")
    ap.add_argument("--beacons", default="cells", help="comma-separated beacon modes to run for each N "
                    "(cells: partitioned, the default; all: the one all-to-all topic), e.g. cells,all")
    ap.add_argument("--node-services", default="on", help="comma-separated: on (the nodes' parameter and "
                    "type-description services and /rosout) and/or off, e.g. on,off: each N with both, in one call")
    ap.add_argument("--packet-path", default="lean", help="comma-separated: lean (raw CDR GNN packets, nodes "
                    "spinning in the executor's loop; the default) and/or typed (the generated messages, one "
                    "spin_once per callback), e.g. typed,lean: alternated --repeats times per N in one call, with "
                    "the medians' ratio on the last line")
    ap.add_argument("--world-scale", action="store_true", help="world side x sqrt(N / 32): the density of 32 "
                    "robots on the config's world at every N")
    ap.add_argument("--compare-viz", action="store_true", help="each N with the /viz topics off and on")
    ap.add_argument("--viz-rate-hz", type=float, default=1.0, help="--compare-viz: the rate when on")
    ap.add_argument("--repeats", type=int, default=2, help="--compare-viz: off/on pairs per N; "
                    "--packet-path typed,lean: typed/lean pairs per N")
    args = ap.parse_args()
    if args.compare_viz and (args.repeats < 1 or not args.viz_rate_hz > 0):
        raise SystemExit("bench_stack: --repeats must be >= 1 and --viz-rate-hz > 0")
    sizes = [int(x) for x in args.robots.split(",")]
    modes = [m.strip() for m in args.beacons.split(",") if m.strip()]
    if not modes or set(modes) - {"cells", "all"}:
        raise SystemExit(f"bench_stack: --beacons takes cells and/or all, got {args.beacons!r}")
    services = [m.strip() for m in args.node_services.split(",") if m.strip()]
    if not services or set(services) - {"on", "off"}:
        raise SystemExit(f"bench_stack: --node-services takes on and/or off, got {args.node_services!r}")
    paths = [m.strip() for m in args.packet_path.split(",") if m.strip()]
    if not paths or set(paths) - {"lean", "typed"} or len(set(paths)) != len(paths):
        raise SystemExit(f"bench_stack: --packet-path takes lean and/or typed, got {args.packet_path!r}")
    if len(paths) > 1 and args.repeats < 1:
        raise SystemExit("bench_stack: --repeats must be >= 1")
    repeats = args.repeats if len(paths) > 1 else 1
    discoveries = [m.strip() for m in args.discovery.split(",") if m.strip()]
    if not discoveries or set(discoveries) - {"simple", "server"}:
        raise SystemExit(f"bench_stack: --discovery takes simple and/or server, got {args.discovery!r}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from robot_node.lpac import LpacPolicy
    from robot_node.registry import DEFAULT_MODEL
    rows, sized = [], {}
    for n in sizes:
        cfg = load_config(args.config, {"robots.num_robots": n})
        if args.world_scale:                    # same density as 32 robots on the config's world
            cfg = sized_config(cfg, n, out)
            sized[n] = str(out / f"config_n{n}.toml")
        model = None
        if DEFAULT_MODEL.exists():
            try:
                LpacPolicy.load(DEFAULT_MODEL, cfg)
                model = str(DEFAULT_MODEL)
            except Exception as exc:  # noqa: BLE001 - fall back to random weights, say so
                print(f"shipped model unusable for this config ({exc}); using random weights", flush=True)
        if model is None:
            import torch
            torch.manual_seed(0)
            model = str(out / "random_lpac.pt")
            LpacPolicy.new(cfg).save(model)
        if args.compare_viz:
            rows.append(compare_viz(n, args, model))
            continue
        for mode in modes:
            for svc in services:
                for disc in discoveries:
                    for rep in range(repeats):
                        for path in paths:          # alternated, so a drift of the machine's speed hits both
                            tag = f"_{mode}" + ("" if services == ["on"] else f"_services_{svc}") + \
                                ("" if len(discoveries) == 1 else f"_{disc}") + \
                                ("" if len(paths) == 1 else f"_{path}") + ("" if repeats == 1 else f"_r{rep}")
                            rows.append(bench_one(n, args, model, tag=tag, beacons=mode, config=sized.get(n),
                                                  node_services=svc, discovery=disc, packet_path=path))
                            rows[-1]["model"] = "shipped" if model == str(DEFAULT_MODEL) else "random weights"
                            rows[-1]["repeat"] = rep
    if args.compare_viz:
        (out / "bench_viz.json").write_text(json.dumps(rows, indent=2))
        print("| robots | steps/s viz off (runs) | steps/s viz on (runs) | on / off |\n|---|---|---|---|")
        for r in rows:
            print(f"| {r['robots']} | {r['off_median']:.2f} ({', '.join(f'{v:.2f}' for v in r['off'])}) | "
                  f"{r['on_median']:.2f} ({', '.join(f'{v:.2f}' for v in r['on'])}) | {r['ratio']:.3f} |")
        print(f"viz_rate_hz={args.viz_rate_hz} gnn={args.gnn} " + " ".join(
            f"steps_per_s_off_{r['robots']}={r['off_median']:.2f} steps_per_s_on_{r['robots']}={r['on_median']:.2f} "
            f"viz_ratio_{r['robots']}={r['ratio']:.3f}" for r in rows))
        return
    (out / "bench.json").write_text(json.dumps(rows, indent=2))
    lines = ["| robots | beacons | node services | discovery | steps/s | round median / p99 (ms) | beacon median (ms) | "
             "mean degree | "
             "beacons in / msgs in / msgs out per robot-step | discovery (s) | CPU per step: world_sim / robot "
             "all threads / robot main (ms) | cores busy | stalled steps / slowest (s) | robot PSS (MiB) | "
             "total PSS (MiB) | equals Episode |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]

    def f(v, fmt=".1f"):
        return "-" if v is None else format(v, fmt)
    for r in rows:
        lines.append(f"| {r['robots']} | {r['beacons']} | {r['node_services']} | {r['discovery']} | "
                     f"{r['steps_per_s']:.2f} | {f(r['round_median_ms'])} / "
                     f"{f(r['round_p99_ms'])} | {r['beacon_median_ms']:.1f} | {r['mean_degree']:.2f} | "
                     f"{r['beacons_in_per_step']:.1f} / {r['msgs_in_per_step']:.1f} / {r['msgs_out_per_step']:.1f} | "
                     f"{r['discovery_s']:.1f} | {r['world_sim_cpu_ms_per_step']:.0f} / "
                     f"{r['robot_cpu_ms_per_step']:.0f} / {r['robot_main_cpu_ms_per_step']:.0f} | "
                     f"{r['cpu_busy']:.0%} | {r['stalled_steps']} / {r['slowest_step_s']:.2f} | "
                     f"{r['robot_pss_mib']:.0f} | {r['total_pss_mib']:.0f} | {'yes' if r['exact'] else 'no'} |")
    comparison = path_comparison(rows, sizes) if len(paths) > 1 else None
    if comparison:
        lines += ["", comparison[0]]
    (out / "bench.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    if comparison:
        print(f"gnn={args.gnn} repeats={repeats} " + comparison[1])
        return
    print(f"gnn={args.gnn} " + " ".join(
        f"steps_per_s_{r['robots']}_{r['label']}={r['steps_per_s']:.2f} "
        f"discovery_s_{r['robots']}_{r['label']}={r['discovery_s']:.1f} "
        f"robot_cpu_ms_{r['robots']}_{r['label']}={r['robot_cpu_ms_per_step']:.1f} "
        f"beacons_in_{r['robots']}_{r['label']}={r['beacons_in_per_step']:.1f} "
        f"exact_{r['robots']}_{r['label']}={int(r['exact'])}" for r in rows))


def path_comparison(rows: list[dict], sizes: list[int]) -> tuple[str, str]:
    """Medians over the repeats of lean and typed runs per N, and lean / typed: a table and key=value."""
    table = ["| robots | path | runs | steps/s (median) | robot CPU all threads / main (ms, median) | "
             "world_sim CPU (ms) |", "|---|---|---|---|---|---|"]
    keys = []
    for n in sizes:
        med = {}
        for path in ("typed", "lean"):
            rs = [r for r in rows if r["robots"] == n and r["packet_path"] == path]
            med[path] = {k: float(np.median([r[k] for r in rs])) for k in
                         ("steps_per_s", "robot_cpu_ms_per_step", "robot_main_cpu_ms_per_step",
                          "world_sim_cpu_ms_per_step")}
            m = med[path]
            table.append(f"| {n} | {path} | {len(rs)} | {m['steps_per_s']:.2f} | {m['robot_cpu_ms_per_step']:.1f} / "
                         f"{m['robot_main_cpu_ms_per_step']:.1f} | {m['world_sim_cpu_ms_per_step']:.0f} |")
        lean, typed = med["lean"], med["typed"]
        keys.append(f"steps_per_s_{n}_typed={typed['steps_per_s']:.2f} steps_per_s_{n}_lean={lean['steps_per_s']:.2f} "
                    f"robot_cpu_ms_{n}_typed={typed['robot_cpu_ms_per_step']:.1f} "
                    f"robot_cpu_ms_{n}_lean={lean['robot_cpu_ms_per_step']:.1f} "
                    f"rate_ratio_{n}={lean['steps_per_s'] / typed['steps_per_s']:.3f} "
                    f"cpu_ratio_{n}={lean['robot_cpu_ms_per_step'] / typed['robot_cpu_ms_per_step']:.3f}")
    return "\n".join(table), " ".join(keys)


if __name__ == "__main__":
    main()
