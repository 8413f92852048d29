"""Launch the ROS 2 coverage stack: world_sim, dual_coordinator and N robot_node processes.

    python scripts/launch_swarm.py --robots 8 --steps 100 --controller dcvt --formulation fair --out runs/swarm

One config for every process: the resolved config (file + command-line overrides) is written to
OUT/config.toml and each node gets its path.  The launcher waits for discovery (world_sim starts
step 0 once every robot reports its endpoints matched), runs the episode with a progress bar and
writes OUT while running:
  episode.csv / episode.json  per step: normalised costs, max cost, lambda, positions (``RunLog``,
                              the in-process runner's columns, flushed per row); episode.png at the end
  episode_exact.jsonl         the same rows at full float64 precision, as received over DDS
  logs/<process>.log          one log per process
  robot_<i>.trace.jsonl       per robot and step: neighbours, subscriptions, dropped packets, timings
  launch_summary.json         discovery time, steps/s, memory (RSS/PSS) per process
It stops every process by PID (SIGTERM, wait, SIGKILL) on success, failure or Ctrl-C, and cleans
Fast DDS shared memory if a process had to be killed.

DDS stays on this host: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the repo's loopback profile
(``scripts.ros_env.ros_environment``; it refuses to start when the profile is missing), in a free
ROS_DOMAIN_ID unless the environment sets one.

Start-up: by default (--spawn fork) the launcher imports rclpy, numpy and (for lpac) torch once and
forks every node before any rclpy.init, so N processes do not each pay the imports; --spawn exec
starts `python -m <package>.node` per process instead (what one would run on a real robot).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import glob
import json
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scripts.ros_env import ros_environment, shm_clean  # noqa: E402
from world_sim.config import ConfigError, dump_toml, load_config  # noqa: E402

NODE_MODULES = {"world_sim": "world_sim.node", "dual_coordinator": "dual_coordinator.node",
                "robot": "robot_node.node", "standin": "world_sim.standin_node"}


class LaunchError(RuntimeError):
    """The stack could not start or did not finish; the message names the process or step."""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, required=True, help="number of robot processes N")
    ap.add_argument("--steps", type=int, required=True, help="episode length S")
    ap.add_argument("--controller", required=True, choices=("lpac", "dcvt"))
    ap.add_argument("--formulation", required=True, choices=("fair", "constrained"))
    ap.add_argument("--out", required=True, help="run folder")
    ap.add_argument("--config", default=None, help="TOML config (defaults: the paper's)")
    ap.add_argument("--seed", type=int, default=None, help="environment seed (default: the config's)")
    ap.add_argument("--model", default=None, help="LPAC checkpoint (default: robot_node/models/lpac_cpu.pt)")
    ap.add_argument("--spawn", default="fork", choices=("fork", "exec"))
    ap.add_argument("--realtime", action="store_true", help="world_sim steps at a fixed rate (not lockstep)")
    ap.add_argument("--rate-hz", type=float, default=None, help="real-time rate (default 1/dt)")
    ap.add_argument("--max-rate-hz", type=float, default=None,
                    help="lockstep: world_sim steps no faster than this (default: as fast as the robots answer)")
    ap.add_argument("--cmd-vel-type", default="twist_stamped", choices=("twist_stamped", "twist"))
    ap.add_argument("--step-timeout-s", type=float, default=20.0, help="lockstep: a robot silent this long is dead")
    ap.add_argument("--start-timeout-s", type=float, default=300.0, help="give up when step 0 has not come by then")
    ap.add_argument("--trace-inputs", action="store_true", help="robots log their LPAC input images (tests)")
    ap.add_argument("--no-progress", action="store_true")
    g = ap.add_argument_group("GNN exchange")
    g.add_argument("--gnn", default="exact", choices=("exact", "delayed"),
                   help="exact: L x K rounds per step; delayed: one packet of last step's hop values per step")
    g.add_argument("--packet-timeout-s", type=float, default=None,
                   help="a GNN round waits this long for a packet, then goes on without that link "
                        "(default: a quarter of --step-timeout-s)")
    g.add_argument("--gnn-loss", type=float, default=0.0, help="inject this GNN packet loss at every sender (0..1)")
    g.add_argument("--loss-seed", type=int, default=0)
    f = ap.add_argument_group("faults and real robots")
    f.add_argument("--respawn", action="store_true",
                   help="restart a robot or the dual coordinator that dies (as `python -m`; up to --respawn-max)")
    f.add_argument("--respawn-max", type=int, default=3)
    f.add_argument("--dual-wait-s", type=float, default=None,
                   help="lockstep robots wait this long for a due dual update, then keep the last weights "
                        "(default: a quarter of --step-timeout-s)")
    f.add_argument("--external", default="", help="comma-separated robots driven by their own driver (real robots): "
                                                  "world_sim reads their /<ns>/pose instead of integrating them")
    f.add_argument("--no-standin", action="store_true",
                   help="do not start stand-in drivers for --external robots (the real ones publish)")
    f.add_argument("--external-timeout-s", type=float, default=2.0, help="an external robot silent this long is dead")
    f.add_argument("--standin-latency-s", type=float, default=0.05)
    f.add_argument("--standin-noise-m", type=float, default=0.0)
    f.add_argument("--standin-cmd-timeout-s", type=float, default=1.0)
    return ap


def resolve_config(args):
    overrides = {"robots.num_robots": args.robots, "episode.num_steps": args.steps,
                 "dual.formulation": args.formulation}
    if args.seed is not None:
        overrides["episode.seed"] = args.seed
    return load_config(args.config, overrides)


@dataclass
class Child:
    name: str
    pid: int
    log: Path
    popen: subprocess.Popen | None = None
    returncode: int | None = None
    killed: bool = False
    kind: str = ""                 # key of NODE_MODULES
    index: int | None = None       # robot index

    def poll(self) -> int | None:
        if self.returncode is not None:
            return self.returncode
        if self.popen is not None:
            self.returncode = self.popen.poll()
            return self.returncode
        pid, status = os.waitpid(self.pid, os.WNOHANG)
        if pid:
            self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode


@dataclass
class Stack:
    children: list = field(default_factory=list)
    retired: list = field(default_factory=list)     # processes that died and were restarted

    def alive(self):
        return [c for c in self.children + self.retired if c.poll() is None]

    def stop(self, grace_s: float = 10.0) -> dict:
        """SIGTERM every child by PID, wait up to grace_s, SIGKILL the rest; never by name."""
        for c in self.alive():
            try:
                os.kill(c.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace_s
        while self.alive() and time.monotonic() < deadline:
            time.sleep(0.05)
        for c in self.alive():
            c.killed = True
            try:
                os.kill(c.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + 10.0
        while self.alive() and time.monotonic() < deadline:
            time.sleep(0.05)
        exits = {f"{c.name}#{k}": {"pid": c.pid, "returncode": c.returncode, "killed": c.killed}
                 for k, c in enumerate(c for c in self.retired)}
        return exits | {c.name: {"pid": c.pid, "returncode": c.returncode, "killed": c.killed} for c in self.children}


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _node_argv(kind: str, i: int | None, args, cfg_path: Path, out: Path) -> list[str]:
    common = ["--config", str(cfg_path)]
    if kind == "world_sim":
        argv = common + ["--run-dir", str(out), "--cmd-vel-type", args.cmd_vel_type,
                         "--step-timeout-s", str(args.step_timeout_s)]
        if args.realtime:
            argv += ["--realtime"] + (["--rate-hz", str(args.rate_hz)] if args.rate_hz else [])
        if args.max_rate_hz:
            argv += ["--max-rate-hz", str(args.max_rate_hz)]
        if args.external_robots:
            argv += ["--external", ",".join(map(str, args.external_robots)),
                     "--external-timeout-s", str(args.external_timeout_s)]
        return argv
    if kind == "dual_coordinator":
        return common + ["--state-file", str(out / "dual_state.json")]
    if kind == "standin":
        return common + ["--robot", str(i), "--latency-s", str(args.standin_latency_s), "--pose-noise-m",
                         str(args.standin_noise_m), "--cmd-timeout-s", str(args.standin_cmd_timeout_s),
                         "--cmd-vel-type", args.cmd_vel_type, "--seed", str(i)]
    # A robot gives up on a silent peer (beacon or GNN round) well before world_sim gives up on the
    # robot, so one dead robot cannot get its waiting neighbours marked dead too.
    argv = common + ["--robot", str(i), "--controller", args.controller, "--run-dir", str(out),
                     "--cmd-vel-type", args.cmd_vel_type, "--round-timeout-s", str(args.step_timeout_s / 4),
                     "--gnn", args.gnn, "--gnn-loss", str(args.gnn_loss), "--loss-seed", str(args.loss_seed)]
    if args.packet_timeout_s:
        argv += ["--packet-timeout-s", str(args.packet_timeout_s)]
    if args.dual_wait_s:
        argv += ["--dual-wait-s", str(args.dual_wait_s)]
    if i in args.external_robots:
        argv += ["--external-pose"]

    if args.model:
        argv += ["--model", str(args.model)]
    if args.realtime:
        argv += ["--realtime"]
    if args.trace_inputs:
        argv += ["--trace-inputs"]
    return argv


def _fork_child(name: str, module: str, argv: list[str], log: Path) -> int:
    """Fork a node process: it inherits the imported modules, then runs the node's main()."""
    import importlib
    mod = importlib.import_module(module)          # imported in the parent: shared pages after fork
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid:
        return pid
    code = 1
    try:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        sys.stdout = os.fdopen(1, "w", buffering=1)
        sys.stderr = os.fdopen(2, "w", buffering=1)
        sys.argv = [module] + argv
        code = mod.main(argv)
    except BaseException:  # noqa: BLE001 - the child must never return into the launcher
        import traceback
        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code if isinstance(code, int) else 1)


def _exec_child(module: str, argv: list[str], log: Path, env: dict) -> subprocess.Popen:
    from world_sim.ros_common import set_parent_death_signal
    f = open(log, "w")
    try:
        return subprocess.Popen([sys.executable, "-m", module] + argv, cwd=str(REPO), env=env, stdout=f,
                                stderr=subprocess.STDOUT, preexec_fn=set_parent_death_signal)
    finally:
        f.close()


def _teardown_hung(log: Path) -> bool:
    """The node finished, was stopped, and its watchdog ended a hung DDS teardown (see ros_common)."""
    from world_sim.ros_common import TEARDOWN_HUNG_MARK
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return False
    tail = text[text.rfind("teardown (watchdog"):] if "teardown (watchdog" in text else ""
    return TEARDOWN_HUNG_MARK in tail


def memory_kib(pid: int) -> dict:
    """RSS and PSS of a process from /proc/<pid>/smaps_rollup (KiB)."""
    out = {}
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            key, _, rest = line.partition(":")
            if key in ("Rss", "Pss"):
                out[key.lower() + "_kib"] = int(rest.split()[0])
    except OSError:
        pass
    return out


def cpu_s(pid: int) -> float:
    """User + system CPU seconds a process has used so far (/proc/<pid>/stat), NaN once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


_RCLPY_USED = False     # set once this process has initialised rclpy: forking it afterwards is unsafe


class _Interrupts:
    """SIGINT and SIGTERM raise KeyboardInterrupt (launch() then stops every PID), but not inside the
    recorder's spin: there the C++ executor is calling our callbacks, and an exception thrown through it
    can leave it unable to shut down (or a row half written).  There the signal waits for the spin's end."""
    deferring = False
    pending = False

    @classmethod
    def handler(cls, signum, frame):
        if cls.deferring:
            cls.pending = True
        else:
            raise KeyboardInterrupt

    @classmethod
    def deferred(cls, fn, *args):
        cls.deferring = True
        try:
            return fn(*args)
        finally:
            cls.deferring = False
            if cls.pending:
                cls.pending = False
                raise KeyboardInterrupt


class Recorder:
    """The launcher's own ROS node: writes episode.csv from /coverage/costs and the dual weights."""

    def __init__(self, cfg, out: Path, meta: dict):
        global _RCLPY_USED
        _RCLPY_USED = True
        import rclpy
        from rclpy.experimental import EventsExecutor
        from coverage_interfaces.msg import CoverageCosts, DualWeights, WorldInfo
        from world_sim import ros_common as rc
        from world_sim.run_log import RunLog
        self.cfg, self.out, self.meta = cfg, out, meta
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node("swarm_launcher", context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.costs: dict = {}
        self.updates: dict = {}
        self.info = None
        self.next_row = 0
        self.row_wall: list[float] = []
        self.log = None
        self._RunLog = RunLog
        s = cfg.episode.num_steps
        self.node.create_subscription(WorldInfo, rc.WORLD_INFO, self._on_info, rc.qos(1, latched=True))
        self.node.create_subscription(CoverageCosts, rc.COSTS, self._on_costs, rc.qos(s + 1, latched=True))
        self.node.create_subscription(DualWeights, rc.DUAL, self._on_dual,
                                      rc.qos(s // cfg.dual.period_steps + 2, latched=True))

    def _on_info(self, msg):
        if self.info is None:
            self.info = msg
            self.meta.update(cost_ref_m2=msg.cost_ref_m2, thresholds=list(msg.thresholds) or None)
            self.log = self._RunLog(self.out / "episode.csv", msg.num_fields, msg.num_robots,
                                    self.cfg.dynamics.dt_s, self.meta)
            self.exact = open(self.out / "episode_exact.jsonl", "w")

    def _on_costs(self, msg):
        self.costs[int(msg.step)] = msg

    def _on_dual(self, msg):
        import numpy as np
        self.updates[int(msg.update_index)] = (int(msg.valid_from_step), np.asarray(msg.lambdas, np.float64))

    def spin(self, timeout_s: float) -> int:
        """Spin once; write every row that is complete; return the number of rows written."""
        return _Interrupts.deferred(self._spin, timeout_s)

    def _spin(self, timeout_s: float) -> int:
        import numpy as np
        from robot_node.gnn_exchange import weights_for_step
        self.executor.spin_once(timeout_sec=timeout_s)
        while self.log is not None and self.next_row in self.costs:
            t = self.next_row
            lam = weights_for_step(self.updates, t, self.cfg.dual.period_steps, lockstep=True)
            if lam is None:
                break
            c = self.costs.pop(t)
            self.log.write(t, np.asarray(c.costs), lam, np.asarray(c.positions_m).reshape(-1, 2))
            # The same row at full float64 precision (JSON floats round-trip exactly), for comparisons.
            self.exact.write(json.dumps({"step": t, "costs": list(c.costs), "lambda": lam.tolist(),
                                         "positions_m": list(c.positions_m), "live": list(c.live)}) + "\n")
            self.exact.flush()
            self.row_wall.append(time.monotonic())
            self.last_costs = np.asarray(c.costs)
            self.next_row += 1
        return self.next_row

    def close(self):
        if self.log is not None:
            self.log.close()
            self.exact.close()
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def launch(args) -> dict:
    """Run one episode of the stack; returns the summary (also written to OUT/launch_summary.json)."""
    t_launch = time.monotonic()
    try:
        cfg = resolve_config(args)
    except ConfigError as exc:
        raise LaunchError(str(exc)) from exc
    if args.robots < 1:
        raise LaunchError(f"--robots must be >= 1, got {args.robots}")
    try:
        args.external_robots = sorted({int(x) for x in args.external.split(",") if x.strip()})
    except ValueError:
        raise LaunchError(f"--external must be comma-separated robot indices, got {args.external!r}") from None
    bad = [i for i in args.external_robots if not 0 <= i < args.robots]
    if bad:
        raise LaunchError(f"--external robots {bad} not in 0..{args.robots - 1}")
    if not 0.0 <= args.gnn_loss < 1.0:
        raise LaunchError(f"--gnn-loss must be in [0, 1), got {args.gnn_loss}")
    if args.max_rate_hz is not None and args.realtime:
        raise LaunchError("--max-rate-hz caps lockstep stepping; with --realtime the rate is --rate-hz")
    for name in ("packet_timeout_s", "dual_wait_s", "rate_hz", "max_rate_hz"):
        v = getattr(args, name)
        if v is not None and not v > 0:
            raise LaunchError(f"--{name.replace('_', '-')} must be > 0, got {v}")
    try:
        env = ros_environment()
    except FileNotFoundError as exc:
        raise LaunchError(f"refusing to start: {exc} (DDS would fall back to multicast on every interface)") from exc
    os.environ.update(env)           # the launcher's own node and forked children read these at rclpy.init
    out = Path(args.out)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    for stale in list(out.glob("robot_*.trace.jsonl")) + list(out.glob("logs/*.log")) + \
            list(out.glob("dual_state.json")):
        stale.unlink()
    cfg_path = out / "config.toml"
    cfg_path.write_text(dump_toml(cfg))

    if args.spawn == "fork":
        # Forked nodes must not inherit an intra-op thread pool (their first parallel torch op would
        # hang): keep torch single-threaded in this process, whoever imported it first.
        import torch
        torch.set_num_threads(1)
    if args.spawn == "fork" and _RCLPY_USED:
        # DDS threads of the earlier run would be copied mid-lock into the children, which then hang.
        raise LaunchError("--spawn fork needs a launcher process that has not run rclpy yet: start one "
                          "launcher process per run (scripts/bench_stack.py does)")
    if args.controller == "lpac":
        from robot_node.lpac import CheckpointError, LpacPolicy
        from robot_node.registry import DEFAULT_MODEL
        model = Path(args.model) if args.model else DEFAULT_MODEL
        try:
            LpacPolicy.load(model, cfg)          # fail here, not in N robot processes
        except CheckpointError as exc:
            raise LaunchError(str(exc)) from exc
        args.model = str(model)

    shm_before = set(glob.glob("/dev/shm/fastrtps_*"))
    stack = Stack()
    recorder = None
    summary = {"robots": args.robots, "steps": args.steps, "controller": args.controller,
               "formulation": args.formulation, "spawn": args.spawn, "domain_id": int(env["ROS_DOMAIN_ID"]),
               "lockstep": not args.realtime, "gnn": args.gnn, "gnn_loss": args.gnn_loss,
               "external": args.external_robots, "respawned": {}, "stop_reason": "running", "rows_written": 0}
    bar = None
    all_pids: dict = {}
    # Written now, rewritten at the end: the domain is what topic tools need to inspect the running swarm.
    (out / "launch_summary.json").write_text(json.dumps(summary, indent=2))
    print(f"launch_swarm: ROS_DOMAIN_ID={summary['domain_id']} (inspect: ROS_DOMAIN_ID={summary['domain_id']} "
          f"python scripts/topics.py list)", file=sys.stderr, flush=True)

    def spawn(name: str, kind: str, i, fork: bool) -> Child:
        argv = _node_argv(kind, i, args, cfg_path, out)
        log = out / "logs" / f"{name}.log"
        if fork:
            child = Child(name, _fork_child(name, NODE_MODULES[kind], argv, log), log)
        else:
            if log.exists():        # a restarted process keeps the log of the one before it
                log = log.with_name(f"{name}.restart{len(summary['respawned'].get(name, []))}.log")
            p = _exec_child(NODE_MODULES[kind], argv, log, env)
            child = Child(name, p.pid, log, popen=p)
        child.kind, child.index = kind, i
        earlier = [k for k in all_pids if k == name or k.startswith(name + "#")]
        if name in all_pids:
            all_pids[f"{name}#{len(earlier) - 1}"] = all_pids[name]
        all_pids[name] = child.pid
        (out / "pids.json").write_text(json.dumps(all_pids, indent=2))
        return child

    try:
        if args.spawn == "fork":
            import rclpy  # noqa: F401 - imported once here, shared by every forked node
            import world_sim.node, dual_coordinator.node, robot_node.node  # noqa: E401,F401
            if args.controller == "lpac":
                import torch  # noqa: F401
        t_spawn = time.monotonic()
        procs = [("world_sim", "world_sim", None), ("dual_coordinator", "dual_coordinator", None)] + \
                [(f"robot_{i}", "robot", i) for i in range(args.robots)]
        if not args.no_standin:
            procs += [(f"standin_{i}", "standin", i) for i in args.external_robots]
        for name, kind, i in procs:
            stack.children.append(spawn(name, kind, i, args.spawn == "fork"))
        summary["spawn_s"] = time.monotonic() - t_spawn

        meta = {"controller": args.controller, "seed": cfg.episode.seed, "runner": "ros", "config": cfg.to_dict()}
        recorder = Recorder(cfg, out, meta)
        if not args.no_progress:
            from tqdm import tqdm
            bar = tqdm(total=args.steps, desc=f"ros {args.controller} {args.formulation} N={args.robots}")
        rows, last_progress = 0, time.monotonic()
        t_first = None
        cpu_at_step1: dict = {}
        reported: set = set()
        while rows < args.steps + 1:
            rows_now = recorder.spin(0.05)
            now = time.monotonic()
            if rows_now > rows:
                if t_first is None:
                    t_first = now
                    summary["discovery_s"] = now - t_spawn
                if bar is not None:
                    bar.update((rows_now - 1) - bar.n)
                    bar.set_postfix(max_cost=f"{recorder.last_costs.max():.3f}")
                if rows_now >= 2 and not cpu_at_step1:
                    cpu_at_step1 = {c.name: cpu_s(c.pid) for c in stack.children}
                rows, last_progress = rows_now, now
            summary["rows_written"] = rows
            for k, c in enumerate(stack.children):
                if c.name == "world_sim" or c.poll() is None:
                    continue
                step = max(rows - 1, 0)
                done = len(summary["respawned"].get(c.name, []))
                if args.respawn and done < args.respawn_max:
                    # forking is unsafe once this process runs rclpy (the recorder): exec a fresh one
                    summary["respawned"].setdefault(c.name, []).append(step)
                    stack.children[k] = spawn(c.name, c.kind, c.index, fork=False)
                    stack.retired.append(c)
                    msg = (f"launch_swarm: {c.name} (pid {c.pid}) exited with code {c.returncode} at step {step}; "
                           f"restarted as pid {stack.children[k].pid} ({done + 1}/{args.respawn_max})")
                elif c.name not in reported and c.name != "dual_coordinator":
                    reported.add(c.name)
                    msg = (f"launch_swarm: warning: {c.name} (pid {c.pid}) exited with code {c.returncode} at "
                           f"step {step}; world_sim marks it dead after --step-timeout-s; see {c.log}")
                else:
                    continue
                (bar.write(msg, file=sys.stderr) if bar is not None else print(msg, file=sys.stderr))
            core_dead = [c for c in stack.children if c.poll() is not None
                         and (c.name == "world_sim" or (c.name == "dual_coordinator" and not args.respawn))]
            if core_dead:
                c = core_dead[0]
                raise LaunchError(f"{c.name} (pid {c.pid}) exited with code {c.returncode} at step "
                                  f"{max(rows - 1, 0)}; see {c.log}")
            if t_first is None and now - t_spawn > args.start_timeout_s:
                raise LaunchError(f"step 0 not reached {args.start_timeout_s:.0f} s after start "
                                  f"(discovery incomplete); see {out / 'logs'}")
            stall = max(3.0 * args.step_timeout_s, 60.0)
            if t_first is not None and now - last_progress > stall:
                raise LaunchError(f"no progress for {stall:.0f} s at step {rows - 1}; see {out / 'logs'}")
        if bar is not None:
            bar.close()
            bar = None
        wall = recorder.row_wall
        summary["episode_wall_s"] = wall[-1] - wall[0]
        # Steady rate over steps 1..S: step 0 also carries start-up work (first GNN subscriptions, warm-up).
        summary["first_step_s"] = wall[1] - wall[0]
        span = (wall[-1] - wall[1], args.steps - 1) if args.steps >= 2 else (wall[-1] - wall[0], args.steps)
        # Rows arrive when their dual weights do, so they can bunch up: the world's own step times
        # give the rate (its summary is written before the last row goes out).
        summary["rows_per_s"] = span[1] / span[0] if span[0] > 0 else float("inf")
        world = _read_json(out / "world_sim_summary.json")
        summary["steps_per_s"] = (world or {}).get("steps_per_s") or summary["rows_per_s"]
        summary["memory_kib"] = {c.name: memory_kib(c.pid) for c in stack.children}
        # CPU over the same span as steps_per_s: where the machine's time goes per step
        summary["cpu_ms_per_step"] = {c.name: 1e3 * (cpu_s(c.pid) - cpu_at_step1.get(c.name, float("nan"))) / span[1]
                                      for c in stack.children}
        summary["final_max_cost"] = float(recorder.last_costs.max())
        summary["dead_robots"] = [c.name for c in stack.children[2:] if c.poll() is not None]
        summary["stop_reason"] = "completed"
    except KeyboardInterrupt:
        summary["stop_reason"] = "interrupted (SIGINT or SIGTERM to the launcher)"
        raise
    except BaseException as exc:
        summary["stop_reason"] = f"error: {exc}"
        raise
    finally:
        _Interrupts.deferring = True            # a second Ctrl-C must not cut the teardown short
        if bar is not None:
            bar.close()
        # Children first: stopping them by PID must not wait on anything of ours.
        exits = stack.stop()
        if recorder is not None:
            recorder.close()
        summary["rows_written"] = recorder.next_row if recorder is not None else 0
        summary["exits"] = exits
        killed = [n for n, e in exits.items() if e["killed"]]
        hung = [c.name for c in stack.children if c.returncode not in (0, None) and not c.killed
                and _teardown_hung(c.log)]
        summary["teardown_hung"] = hung
        left = set(glob.glob("/dev/shm/fastrtps_*")) - shm_before
        if killed or hung or left:
            shm_clean(os.path.dirname(sys.executable))
            left = set(glob.glob("/dev/shm/fastrtps_*")) - shm_before
        summary["killed"] = killed
        summary["shm_left"] = sorted(left)
        summary["launcher_wall_s"] = time.monotonic() - t_launch
        (out / "launch_summary.json").write_text(json.dumps(summary, indent=2, default=str))
        _Interrupts.deferring = False
        if _Interrupts.pending:
            _Interrupts.pending = False
            raise KeyboardInterrupt
    from world_sim.run_log import plot_run
    summary["plot"] = str(plot_run(out / "episode.csv", out / "episode.png",
                                   f"ROS stack: {args.controller}, {args.formulation} coverage, "
                                   f"N={args.robots}, seed {cfg.episode.seed}"))
    summary["csv"] = str(out / "episode.csv")
    (out / "launch_summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # SIGTERM to the launcher behaves like Ctrl-C: unwind through launch()'s finally (stop every PID).
    signal.signal(signal.SIGINT, _Interrupts.handler)
    signal.signal(signal.SIGTERM, _Interrupts.handler)
    try:
        s = launch(args)
    except LaunchError as exc:
        print(f"launch_swarm: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        for sig in (signal.SIGINT, signal.SIGTERM):      # the teardown is done: more Ctrl-C changes nothing
            signal.signal(sig, signal.SIG_IGN)
        print("launch_swarm: interrupted; every process stopped", file=sys.stderr)
        return 130
    keys = ("robots", "steps", "controller", "formulation", "discovery_s", "steps_per_s", "final_max_cost", "csv",
            "plot")
    print(" ".join(f"{k}={round(s[k], 3) if isinstance(s[k], float) else s[k]}" for k in keys))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
