"""Launch the ROS 2 coverage stack: world_sim, dual_coordinator, N robot_node processes and the recorder
(with --record also the bag recorder: every topic of the run into OUT/bag/, a rosbag2 with MCAP storage).

    python scripts/launch_swarm.py --robots 8 --steps 100 --controller dcvt --formulation fair --out runs/swarm

Before anything is touched, every option and file is checked (scripts/swarm/spec.py: the flags are
thin overrides of config keys), the domain is claimed for this launcher alone and must hold no
coverage node (scripts/swarm/domain.py).  Then OUT gets the resolved config (config.toml), one
params file per node (params/<process>.yaml, with this launch's random run id) and, while running:
  episode.csv / episode.json  per step: normalised costs, max cost, lambda, positions (the recorder
                              node, world_sim/recorder_node.py; validated input only); episode.png at the end
  episode_exact.jsonl         the same rows at full float64 precision, each with the run id
  world.png                   state 0 (fields, cells, graph, robots) before the nodes run, drawn from
                              config.toml by scripts/render.py --start in a process of its own at nice 19;
                              at the end the start and final states side by side (trajectories)
  episode.mp4 / episode.gif   --animate: at the end, the map beside the cost curves (gif without ffmpeg)
  logs/<process>.log          one log per process
  robot_<i>.trace.jsonl       per robot and step: neighbours, subscriptions, dropped packets, timings
  launch_summary.json         rewritten as rows come (rows written, last step, heartbeat, rejected
                              input, foreign publishers); at the end discovery time, steps/s, memory
  pids.json                   every process started, by name
  bag/, bag_summary.json      --record: the rosbag2 (metadata.yaml, bag.mcap) and what it holds and dropped;
                              scripts/replay.py rebuilds the episode files from it
A non-empty OUT is refused unless --overwrite is given.  Every process is stopped by PID (SIGTERM,
wait, SIGKILL) on success, failure or Ctrl-C, and only this run's unmapped shared memory is removed.

DDS stays on this host: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the repo's loopback profile
(``scripts.ros_env.ros_environment``; it refuses to start when the profile is missing), in a free
ROS_DOMAIN_ID unless the environment sets one.  --spawn fork (default) forks every node from one
pre-imported process (scripts/swarm/fork_server.py); --spawn exec starts `python -m <package>.node`,
or with --ros-prefix PREFIX the ROS executables of a colcon install (PREFIX/<package>/lib/<package>/...,
what `ros2 run` starts; source PREFIX/setup.bash first).
--discovery server starts a Fast DDS Discovery Server on 127.0.0.1 first and makes every node its
client (scripts/swarm/discovery.py).  --network lan --peers 10.77.0.0/24 gives every node the LAN
profile of its host instead (OUT/dds/, scripts/swarm/lan.py); --netns NS=process,... starts those
nodes in network namespace NS.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import json  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from scripts import ros_env  # noqa: E402
from scripts.swarm import domain, shm  # noqa: E402
from scripts.swarm.spec import REPO, LaunchError, LaunchSpec, Resolved, prepare_out, resolve  # noqa: E402
from scripts.swarm.supervisor import Supervisor, cpu_s, main_thread_cpu_s, memory_kib, teardown_hung  # noqa: E402
from world_sim.atomic_file import write_json_atomic  # noqa: E402
from world_sim.bag import merge_summary as merge_bag_summary  # noqa: E402
from world_sim.recorder import merge_summary  # noqa: E402


class Interrupted(Exception):
    """SIGINT or SIGTERM to the launcher: unwind through the teardown (stop every PID)."""


def _on_signal(signum, frame):
    raise Interrupted


def write_summary(out: Path, summary: dict) -> None:
    write_json_atomic(out / "launch_summary.json", summary)


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def environment() -> dict:
    given = os.environ.get("ROS_DOMAIN_ID", "")
    if given and not (given.isdigit() and 0 <= int(given) <= 232):
        raise LaunchError(f"ROS_DOMAIN_ID must be an integer in 0..232, got {given!r}")
    try:
        return ros_env.ros_environment()
    except FileNotFoundError as exc:
        raise LaunchError(f"refusing to start: {exc} (DDS would fall back to multicast on every interface)") from None


def host_participants(r: Resolved) -> int:
    """DDS participants this launch starts on this host: one per process, and the discovery server."""
    return sum(p.netns is None for p in r.processes) + (r.spec.discovery == "server")


# Simple discovery on one host: 130 probe participants dropped 12 M discovery datagrams in 100 s (full
# socket buffers) and had not all met after 60 s; 60 met in 9 s (docs/ros_stack.md).
SIMPLE_DISCOVERY_ADVISED = 100


def check_participants(r: Resolved, env: dict) -> None:
    """Refuse a run with more participants than the DDS profile lets discover each other: past the
    limit Fast DDS starts the extra processes alone, and the run would wait out its start timeout."""
    profile = env.get("FASTRTPS_DEFAULT_PROFILES_FILE", "")
    if r.spec.network == "lan" or not profile:      # a LAN profile is per host (scripts/swarm/lan.py)
        return
    try:
        limit = ros_env.profile_participant_limit(profile)
    except (OSError, ValueError) as exc:
        raise LaunchError(f"refusing to start: the Fast DDS profile {profile} does not parse: {exc}") from None
    n = host_participants(r)
    if limit is not None and n > limit:
        raise LaunchError(f"refusing to start: {n} DDS participants on this host, but the profile {profile} lets "
                          f"at most {limit} discover each other (maxInitialPeersRange and mutation_tries + 1)")
    if r.spec.discovery == "simple" and n > SIMPLE_DISCOVERY_ADVISED:
        print(f"launch_swarm: warning: {n} DDS participants with simple discovery: past about "
              f"{SIMPLE_DISCOVERY_ADVISED} on one host it may not converge; use --discovery server "
              f"(docs/ros_stack.md, \"Participants per host\")", file=sys.stderr, flush=True)


def lan_environments(r: Resolved, env: dict) -> dict:
    """--network lan: {netns or None (this host): the environment with that host's LAN profile}."""
    if r.spec.network != "lan":
        return {}
    from scripts.swarm.lan import parse_peers, write_profiles
    paths = write_profiles(r.out, parse_peers(r.spec.peers), {p.netns for p in r.processes})
    return {ns: ros_env.ros_environment(int(env["ROS_DOMAIN_ID"]), env, lan_profile=path) for ns, path in paths.items()}


class Run:
    """One episode: the supervisor's processes, the recorder's summary merged into launch_summary.json."""

    def __init__(self, r: Resolved, env: dict, host_envs: dict | None = None):
        self.r, self.spec, self.out, self.env, self.host_envs = r, r.spec, r.out, env, host_envs or {}
        s = self.spec
        self.summary = {"robots": s.robots, "steps": s.steps, "controller": s.controller, "formulation": s.formulation,
                        "spawn": s.spawn, "network": s.network, "discovery": s.discovery,
                        "domain_id": int(env["ROS_DOMAIN_ID"]),
                        "run_id": r.run_id, "ros_prefix": s.ros_prefix or None,
                        "executables": {p.name: p.executable or f"python -m {p.module}" for p in r.processes},
                        "launcher_pid": os.getpid(), "lockstep": r.cfg.runtime.lockstep,
                        "gnn": r.cfg.runtime.gnn_mode, "gnn_loss": r.cfg.runtime.gnn_loss,
                        "external": list(r.cfg.runtime.external_robots), "respawned": {}, "stop_reason": "running",
                        "rows_written": 0, "last_step": -1, "heartbeat_s": None,
                        "foreign_publishers": [], "recorder": {}}
        self.sup: Supervisor | None = None
        self.discovery_server = None
        self.rec: dict = {}
        self.bar = None

    def say(self, msg: str) -> None:
        if self.bar is not None:
            self.bar.write(msg, file=sys.stderr)
        else:
            print(msg, file=sys.stderr, flush=True)

    def poll_recorder(self) -> bool:
        """Merge the recorder's summary (if it is this run's); True when rows advanced."""
        rec = _read_json(self.out / "recorder_summary.json")
        if not rec or rec.get("run_id") != self.r.run_id or rec == self.rec:
            return False
        advanced = rec["rows_written"] > self.summary["rows_written"]
        self.rec = rec
        merge_summary(self.summary, rec)
        write_summary(self.out, self.summary)
        return advanced

    def start(self) -> None:
        s = self.spec
        if s.discovery == "server":            # before any node: each one is its client from the start
            from scripts.swarm.discovery import DiscoveryServer
            self.discovery_server = DiscoveryServer(self.out / "logs" / "discovery_server.log", self.env)
            address = self.discovery_server.start()
            self.env["ROS_DISCOVERY_SERVER"] = os.environ["ROS_DISCOVERY_SERVER"] = address
            self.summary["discovery_server"] = {"address": address, "pid": self.discovery_server.popen.pid}
        forker = None
        if s.spawn == "fork":
            from scripts.swarm.fork_server import ForkServer
            forker = ForkServer([p.module for p in self.r.processes], torch_too=s.controller == "lpac")
        self.sup = Supervisor(self.out, self.env, forker, respawned=self.summary["respawned"], host_envs=self.host_envs)
        t0 = time.monotonic()
        self.sup.start_all(self.r.processes)
        self.summary["spawn_s"] = time.monotonic() - t0
        self.t_spawn = t0

    def watch_children(self, rows: int) -> None:
        """Respawn or report dead robots / dual coordinator; a dead world_sim, recorder or bag recorder ends the run."""
        s, sup = self.spec, self.sup
        step = max(rows - 1, 0)
        for k, c in enumerate(sup.children):
            if c.poll() is None:
                continue
            if c.proc.kind in ("world_sim", "recorder", "bag") or (c.proc.kind == "dual_coordinator" and not s.respawn):
                raise LaunchError(f"{c.name} (pid {c.pid}) exited with code {c.returncode} at step {step}; "
                                  f"see {c.log}")
            done = len(self.summary["respawned"].get(c.name, []))
            if s.respawn and done < s.respawn_max:
                new = sup.respawn(k, step)
                self.say(f"launch_swarm: {c.name} (pid {c.pid}) exited with code {c.returncode} at step {step}; "
                         f"restarted as pid {new.pid} ({done + 1}/{s.respawn_max})")
            elif c.name not in self.reported:
                self.reported.add(c.name)
                self.say(f"launch_swarm: warning: {c.name} (pid {c.pid}) exited with code {c.returncode} at "
                         f"step {step}; world_sim marks it dead after the step timeout; see {c.log}")

    def episode(self) -> None:
        s, rt = self.spec, self.r.cfg.runtime
        if not s.no_progress:
            from tqdm import tqdm
            self.bar = tqdm(total=s.steps, desc=f"ros {s.controller} {s.formulation} N={s.robots}")
        self.reported: set = set()
        last_progress, cpu_at_step1 = time.monotonic(), {}
        stall_s = max(3.0 * rt.step_timeout_s, 60.0)
        while not self.rec.get("done"):
            time.sleep(0.05)
            now = time.monotonic()
            rows = self.summary["rows_written"]
            if self.poll_recorder():
                rows, last_progress = self.summary["rows_written"], now
                if self.bar is not None:
                    self.bar.update(max(rows - 1, 0) - self.bar.n)
                    self.bar.set_postfix(max_cost=f"{self.rec['final_max_cost']:.3f}")
                if rows >= 2 and not cpu_at_step1:
                    cpu_at_step1 = {c.name: (cpu_s(c.pid), main_thread_cpu_s(c.pid)) for c in self.sup.children}
            self.watch_children(rows)
            if rows == 0 and now - self.t_spawn > rt.start_timeout_s:
                raise LaunchError(f"step 0 not reached {rt.start_timeout_s:.0f} s after start (discovery "
                                  f"incomplete); see {self.out / 'logs'}")
            if rows and now - last_progress > stall_s:
                raise LaunchError(f"no progress for {stall_s:.0f} s at step {rows - 1}; see {self.out / 'logs'}")
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        self.finish_stats(cpu_at_step1)

    def finish_stats(self, cpu_at_step1: dict) -> None:
        su, s, children = self.summary, self.spec, self.sup.children
        t = self.rec["row_mono_s"]             # first, second and last row (CLOCK_MONOTONIC, system-wide)
        su["discovery_s"] = t[0] - self.t_spawn
        su["episode_wall_s"] = t[-1] - t[0]
        # Steady rate over steps 1..S: step 0 also carries start-up work (first GNN subscriptions, warm-up).
        su["first_step_s"] = t[1] - t[0] if len(t) > 1 else 0.0
        span = (t[-1] - t[1], s.steps - 1) if s.steps >= 2 else (t[-1] - t[0], s.steps)
        su["rows_per_s"] = span[1] / span[0] if span[0] > 0 else float("inf")
        # Rows arrive when their dual weights do, so they can bunch up: the world's own step times give the rate.
        su["steps_per_s"] = (_read_json(self.out / "world_sim_summary.json") or {}).get("steps_per_s") \
            or su["rows_per_s"]
        su["memory_kib"] = {c.name: memory_kib(c.pid) for c in children}
        nan2 = (float("nan"), float("nan"))
        su["cpu_ms_per_step"] = {c.name: 1e3 * (cpu_s(c.pid) - cpu_at_step1.get(c.name, nan2)[0]) / span[1]
                                 for c in children}
        # the main thread (executor and callbacks); the rest of cpu_ms_per_step is DDS's threads
        su["main_thread_cpu_ms_per_step"] = {
            c.name: 1e3 * (main_thread_cpu_s(c.pid) - cpu_at_step1.get(c.name, nan2)[1]) / span[1] for c in children}
        su["final_max_cost"] = self.rec["final_max_cost"]
        su["dead_robots"] = [c.name for c in children if c.proc.kind in ("robot", "standin") and c.poll() is not None]
        su["stop_reason"] = "completed"

    def teardown(self, shm_before: set) -> None:
        su = self.summary
        if self.bar is not None:
            self.bar.close()
        exits = self.sup.stop(last=("bag",)) if self.sup is not None else {}   # the bag hears everyone's last
        if self.discovery_server is not None:   # after the nodes: they may still talk while they stop
            self.summary["discovery_server"]["exit"] = self.discovery_server.stop()
        self.poll_recorder()                       # its final summary, written at its exit
        bag = _read_json(self.out / "bag_summary.json")
        if bag is not None and bag.get("run_id") == self.r.run_id:
            merge_bag_summary(su, bag)
        su["exits"] = exits
        su["killed"] = [n for n, e in exits.items() if e["killed"]]
        su["teardown_hung"] = [c.name for c in (self.sup.children if self.sup else []) if c.returncode not in
                               (0, None) and not c.killed and teardown_hung(c.log)]
        removed = shm.clean(shm_before)            # left by a killed or hung process of this run only
        su["shm_removed"] = len(removed)
        su["shm_left"] = sorted(shm.unmapped_new(shm_before))


class StartPicture:
    """OUT/world.png of state 0 from OUT/config.toml (``scripts/render.py --start``), beside the nodes'
    start-up: in a process of its own (the forked nodes share the launcher's memory, so the fields and
    matplotlib stay out of it) at nice 19, so it never takes CPU from a node.  Stopped by PID."""

    def __init__(self, out: Path):
        from world_sim.ros_common import set_parent_death_signal

        def lowest_priority_child():
            os.nice(19)
            set_parent_death_signal()
        self.log = out / "logs" / "render.log"
        with open(self.log, "w") as f:
            self.popen = subprocess.Popen([sys.executable, "-m", "scripts.render", str(out), "--start", "--no-progress"],
                                          cwd=str(REPO), stdout=f, stderr=subprocess.STDOUT,
                                          preexec_fn=lowest_priority_child)

    def record(self) -> dict:
        return {"pid": self.popen.pid, "returncode": self.popen.poll()}

    def wait(self, timeout_s: float = 300.0) -> dict:
        try:
            self.popen.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.stop()
        return self.record()

    def stop(self) -> None:
        for sig, wait_s in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 10.0)):
            if self.popen.poll() is not None:
                return
            try:
                os.kill(self.popen.pid, sig)
            except ProcessLookupError:
                pass
            try:
                self.popen.wait(wait_s)
            except subprocess.TimeoutExpired:
                pass


def launch(spec: LaunchSpec) -> dict:
    """Run one episode of the stack; returns the summary (also written to OUT/launch_summary.json)."""
    t_launch = time.monotonic()
    r = resolve(spec)                          # every option and file, nothing touched yet
    env = environment()
    check_participants(r, env)
    shm_before = shm.snapshot()
    claim = domain.claim(env, host_participants(r))
    run = picture = None
    done = False
    try:
        others = domain.check_empty(env)
        if others:
            print(f"launch_swarm: warning: publishers already on our topics: {', '.join(others)} (not this "
                  f"run's: their messages are dropped by run id)", file=sys.stderr, flush=True)
        os.environ.update(env)                 # forked children read these at rclpy.init
        prepare_out(r)
        run = Run(r, env, lan_environments(r, env))
        write_summary(r.out, run.summary)      # the domain: what topic tools need to inspect the swarm
        print(f"launch_swarm: ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} run id {r.run_id} (inspect: ROS_DOMAIN_ID="
              f"{env['ROS_DOMAIN_ID']} python scripts/topics.py list)", file=sys.stderr, flush=True)
        picture = StartPicture(r.out)
        try:
            run.start()
            run.episode()
        except Interrupted:
            run.summary["stop_reason"] = "interrupted (SIGINT or SIGTERM to the launcher)"
            raise
        except BaseException as exc:
            run.summary["stop_reason"] = f"error: {exc}"
            raise
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):     # a second Ctrl-C must not cut the teardown short
                signal.signal(sig, signal.SIG_IGN)
            run.teardown(shm_before)
            run.summary["launcher_wall_s"] = time.monotonic() - t_launch
            write_summary(r.out, run.summary)
        done = True
    finally:
        if picture is not None and not done:   # failed or interrupted: it stops too
            picture.stop()
            run.summary["start_picture"] = picture.record()
            write_summary(r.out, run.summary)
        if run is None:                        # refused: the probe's segments, if it had to be killed
            shm.clean(shm_before)
        claim.release()
    from scripts.render import render_folder
    from world_sim.render import RenderError
    from world_sim.run_log import plot_run
    s = run.summary
    s["plot"] = str(plot_run(r.out / "episode.csv", r.out / "episode.png", f"ROS stack: {spec.controller}, "
                             f"{spec.formulation} coverage, N={spec.robots}, seed {r.cfg.episode.seed}"))
    s["csv"] = str(r.out / "episode.csv")
    s["start_picture"] = picture.wait()        # before world.png is drawn again
    if s["start_picture"]["returncode"] != 0:
        print(f"launch_swarm: warning: the start picture failed (exit {s['start_picture']['returncode']}); see "
              f"{picture.log}", file=sys.stderr, flush=True)
    try:
        drawn = render_folder(r.out, animate=spec.animate, progress=not spec.no_progress)
        s |= {k: drawn[k] for k in ("world", "animation", "frames") if k in drawn}
    except RenderError as exc:
        raise LaunchError(f"drawing the run: {exc}") from None
    write_summary(r.out, s)
    return s


def main(argv: list[str] | None = None) -> int:
    try:
        spec = LaunchSpec.from_argv(argv, __doc__)
    except SystemExit as exc:                  # argparse already printed its one line
        return int(exc.code or 0)
    old = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        s = launch(spec)
    except LaunchError as exc:
        print(f"launch_swarm: error: {' '.join(str(exc).split())}", file=sys.stderr)     # one line
        return 1
    except Interrupted:
        old = dict.fromkeys(old, signal.SIG_IGN)        # the teardown is done: more Ctrl-C changes nothing
        print("launch_swarm: interrupted; every process stopped", file=sys.stderr)
        return 130
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    keys = ("robots", "steps", "controller", "formulation", "discovery_s", "steps_per_s", "final_max_cost", "csv",
            "plot", "world", "animation")
    print(" ".join(f"{k}={round(s[k], 3) if isinstance(s[k], float) else s[k]}" for k in keys if k in s))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
