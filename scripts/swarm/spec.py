"""The launch spec: one dataclass for the CLI, the tests and the benchmarks.

``LaunchSpec.from_argv`` parses the launcher's command line, ``LaunchSpec.argv`` gives it back (tests
and benchmarks build a spec and run ``spec.command()``), and ``resolve`` checks every option and file
(config, model, output folder) and builds each process's argv and params once, before anything is
touched.  The flags are thin overrides of config keys (``OVERRIDES``); a flag left out keeps the
config file's value, and round / packet / dual-wait timeouts default to a quarter of the step timeout
(a robot gives up on a silent peer well before world_sim gives up on the robot).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import secrets
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

from world_sim.bag import BAG_DIR  # --record's rosbag2: removed by --overwrite (its writer creates it)
from world_sim.config import Config, ConfigError, config_from_dict, dump_toml, flatten, read_toml
from world_sim.position_noise import refuse_on_ros

REPO = Path(__file__).resolve().parents[2]
NODE_MODULES = {"world_sim": "world_sim.node", "dual_coordinator": "dual_coordinator.node",
                "robot": "robot_node.node", "standin": "world_sim.standin_node", "recorder": "world_sim.recorder_node",
                "bag": "world_sim.bag_node"}
# process kind -> (ROS package, executable): lib/<package>/<executable> of a colcon install, what
# `ros2 run <package> <executable>` and the launch files run (console_scripts of <package>/setup.py)
ROS_EXECUTABLES = {"world_sim": ("world_sim", "world_sim"), "recorder": ("world_sim", "recorder"),
                   "standin": ("world_sim", "standin_driver"), "robot": ("robot_node", "robot_node"),
                   "dual_coordinator": ("dual_coordinator", "dual_coordinator"), "bag": ("world_sim", "bag_recorder")}
# What an earlier run leaves in its folder: removed by --overwrite (other files are left alone).
RUN_FILES = ("episode.csv", "episode.json", "episode_exact.jsonl", "episode.png", "config.toml", "pids.json",
             "dual_state.json", "*_summary.json", "robot_*.trace.jsonl", "world.png", "episode.mp4", "episode.gif",
             ".world.tmp.png", ".episode.tmp.*")
RUN_DIRS = ("logs", "params", "dds")


class LaunchError(RuntimeError):
    """The stack could not start or did not finish; one line naming the option, file, process or step."""


# (field, flag, argparse kwargs); the group names a help section.
_OPTIONS = [
    ("robots", "--robots", dict(type=int, required=True, help="number of robot processes N")),
    ("steps", "--steps", dict(type=int, required=True, help="episode length S")),
    ("controller", "--controller", dict(required=True, choices=("lpac", "dcvt"))),
    ("formulation", "--formulation", dict(required=True, choices=("fair", "constrained"))),
    ("out", "--out", dict(required=True, help="run folder (must be empty or new; see --overwrite)")),
    ("overwrite", "--overwrite", dict(action="store_true", help="remove an earlier run's files from --out first")),
    ("config", "--config", dict(default=None, help="TOML config (defaults: the paper's)")),
    ("seed", "--seed", dict(type=int, default=None, help="environment seed (default: the config's)")),
    ("model", "--model", dict(default=None, help="LPAC model: a shipped variant (robot_node/model_files.py) "
                                                 "or a checkpoint file (default: the default variant)")),
    ("spawn", "--spawn", dict(default="fork", choices=("fork", "exec"),
                              help="fork: nodes forked from one pre-imported server; exec: python -m per node")),
    ("ros_prefix", "--ros-prefix", dict(default="", help="exec spawn: run each node's ROS executable "
                                        "(lib/<package>/<executable>) from this colcon install, sourced first")),
    ("realtime", "--realtime", dict(action="store_true", help="world_sim steps at a fixed rate (not lockstep)")),
    ("rate_hz", "--rate-hz", dict(type=float, default=None, help="real-time rate")),
    ("max_rate_hz", "--max-rate-hz", dict(type=float, default=None, help="lockstep: step no faster than this")),
    ("cmd_vel_type", "--cmd-vel-type", dict(default=None, choices=("twist_stamped", "twist"))),
    ("step_timeout_s", "--step-timeout-s", dict(type=float, default=None, help="a robot silent this long is dead")),
    ("start_timeout_s", "--start-timeout-s", dict(type=float, default=None, help="give up without step 0 by then")),
    ("trace_inputs", "--trace-inputs", dict(action="store_true", help="robots log their LPAC inputs (tests)")),
    ("record", "--record", dict(action="store_true", help="record every topic of the run to OUT/bag/ (rosbag2, "
                                                          "MCAP; replay with scripts/replay.py); sets runtime.record")),
    ("no_progress", "--no-progress", dict(action="store_true")),
    ("animate", "--animate", dict(action="store_true", help="at the end also write episode.mp4 (ffmpeg) or "
                                  "episode.gif: the map beside the cost curves (scripts/render.py)")),
    ("gnn", "--gnn", dict(default=None, choices=("exact", "delayed"), help="exact: L x K rounds per step; "
                          "delayed: one packet of last step's hop values per step")),
    ("packet_timeout_s", "--packet-timeout-s", dict(type=float, default=None,
                                                    help="a GNN round waits this long for a packet")),
    ("gnn_loss", "--gnn-loss", dict(type=float, default=None, help="injected GNN packet loss (0..1)")),
    ("loss_seed", "--loss-seed", dict(type=int, default=None)),
    ("respawn", "--respawn", dict(action="store_true", help="restart a robot or the dual coordinator that dies")),
    ("respawn_max", "--respawn-max", dict(type=int, default=3)),
    ("dual_wait_s", "--dual-wait-s", dict(type=float, default=None,
                                          help="lockstep robots wait this long for a due dual update")),
    ("external", "--external", dict(default="", help="comma-separated robots driven by their own driver")),
    ("no_standin", "--no-standin", dict(action="store_true", help="no stand-in drivers for --external robots")),
    ("external_timeout_s", "--external-timeout-s", dict(type=float, default=None)),
    ("standin_latency_s", "--standin-latency-s", dict(type=float, default=0.05)),
    ("standin_noise_m", "--standin-noise-m", dict(type=float, default=0.0)),
    ("standin_cmd_timeout_s", "--standin-cmd-timeout-s", dict(type=float, default=1.0)),
    ("discovery", "--discovery", dict(default="simple", choices=("simple", "server"),
                                      help="simple: every participant meets every other; server: a Fast DDS "
                                           "Discovery Server on 127.0.0.1 that every node is a client of")),
    ("beacons", "--beacons", dict(default=None, choices=("cells", "all"),
                                  help="cells: a robot hears its 3 x 3 block of beacon cells; all: one topic")),
    ("packet_path", "--packet-path", dict(default=None, choices=("lean", "typed"),
                                          help="lean: GNN packets as raw CDR and nodes spinning in the executor's "
                                               "loop (the default); typed: generated messages, one spin_once per "
                                               "callback")),
    ("node_services", "--node-services", dict(default=None, choices=("on", "off"),
                                              help="off: nodes without ROS's parameter and type-description "
                                                   "services and /rosout (fewer discovery endpoints; ros2 param "
                                                   "does not reach them)")),
    ("viz_rate_hz", "--viz-rate-hz", dict(type=float, default=None,
                                          help="world_sim's /viz topics (RViz, Foxglove) at most this often; 0 = off")),
    ("network", "--network", dict(default="loopback", choices=("loopback", "lan"),
                                  help="loopback: this host only (default); lan: the LAN profile on --peers")),
    ("peers", "--peers", dict(default="", help="lan: peer addresses or subnets, e.g. 10.77.0.1,10.77.0.2 or "
                                               "10.77.0.0/24")),
    ("netns", "--netns", dict(default="", help="lan, exec spawn: NS=process,...;NS=... start those processes with "
                                               "`ip netns exec NS` (hosts simulated on one machine)")),
]
FLAGS = {name: flag for name, flag, _ in _OPTIONS}
# spec field -> config key it overrides (None: the flag is not given)
OVERRIDES = {"robots": "robots.num_robots", "steps": "episode.num_steps", "formulation": "dual.formulation",
             "seed": "episode.seed", "rate_hz": "runtime.rate_hz", "max_rate_hz": "runtime.max_rate_hz",
             "cmd_vel_type": "runtime.cmd_vel_type", "step_timeout_s": "runtime.step_timeout_s",
             "start_timeout_s": "runtime.start_timeout_s", "gnn": "runtime.gnn_mode",
             "packet_timeout_s": "runtime.packet_timeout_s", "gnn_loss": "runtime.gnn_loss",
             "loss_seed": "runtime.loss_seed", "dual_wait_s": "runtime.dual_wait_s",
             "external_timeout_s": "runtime.external_timeout_s", "viz_rate_hz": "runtime.viz_rate_hz",
             "beacons": "runtime.beacon_mode", "packet_path": "runtime.packet_path"}
QUARTER_OF_STEP_TIMEOUT = ("round_timeout_s", "packet_timeout_s", "dual_wait_s")


@dataclass(frozen=True)
class LaunchSpec:
    robots: int
    steps: int
    controller: str
    formulation: str
    out: str
    overwrite: bool = False
    config: str | None = None
    seed: int | None = None
    model: str | None = None
    spawn: str = "fork"
    ros_prefix: str = ""
    realtime: bool = False
    rate_hz: float | None = None
    max_rate_hz: float | None = None
    cmd_vel_type: str | None = None
    step_timeout_s: float | None = None
    start_timeout_s: float | None = None
    trace_inputs: bool = False
    record: bool = False
    no_progress: bool = False
    animate: bool = False
    gnn: str | None = None
    packet_timeout_s: float | None = None
    gnn_loss: float | None = None
    loss_seed: int | None = None
    respawn: bool = False
    respawn_max: int = 3
    dual_wait_s: float | None = None
    external: str = ""
    no_standin: bool = False
    external_timeout_s: float | None = None
    standin_latency_s: float = 0.05
    standin_noise_m: float = 0.0
    standin_cmd_timeout_s: float = 1.0
    discovery: str = "simple"
    beacons: str | None = None
    packet_path: str | None = None
    node_services: str | None = None
    viz_rate_hz: float | None = None
    network: str = "loopback"
    peers: str = ""
    netns: str = ""

    @staticmethod
    def parser(description: str = "") -> argparse.ArgumentParser:
        ap = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
        for name, flag, kwargs in _OPTIONS:
            ap.add_argument(flag, dest=name, **kwargs)
        return ap

    @classmethod
    def from_argv(cls, argv: list[str] | None, description: str = "") -> "LaunchSpec":
        return cls(**vars(cls.parser(description).parse_args(argv)))

    def argv(self) -> list[str]:
        """The launcher command line that gives this spec (defaults left out)."""
        out = []
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value == f.default and f.default is not dataclasses.MISSING:
                continue
            out += [FLAGS[f.name]] if value is True else [FLAGS[f.name], str(value)]
        return out

    def command(self) -> list[str]:
        return [sys.executable, str(REPO / "scripts" / "launch_swarm.py")] + self.argv()

    def replace(self, **changes) -> "LaunchSpec":
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class Process:
    name: str                  # robot_3, world_sim, ...
    kind: str                  # key of NODE_MODULES
    index: int | None
    argv: list[str]            # after `python -m <module>` (or main(argv) in the fork server)
    params: dict               # the params file's content ({} for the stand-in: it keeps its flags)
    netns: str | None = None   # network namespace to start it in (--netns), None: the launcher's
    executable: str | None = None   # --ros-prefix: the installed ROS executable, run instead of python -m

    @property
    def module(self) -> str:
        return NODE_MODULES[self.kind]

    def command(self, python: str) -> list[str]:
        return ([self.executable] if self.executable else [python, "-m", self.module]) + self.argv


@dataclass(frozen=True)
class Resolved:
    spec: LaunchSpec
    cfg: Config                # with runtime.run_id
    out: Path
    model: Path | None
    processes: list[Process]

    @property
    def run_id(self) -> int:
        return self.cfg.runtime.run_id


def _fail(flag: str, what: str):
    raise LaunchError(f"{flag}: {what}")


def _config(spec: LaunchSpec, run_id: int) -> Config:
    data = {}
    if spec.config is not None:
        try:
            data = read_toml(spec.config)
        except ConfigError as exc:
            raise LaunchError(f"--config: {exc}") from None
    try:
        base = config_from_dict(data)
    except ConfigError as exc:
        raise LaunchError(f"--config {spec.config}: {exc}") from None
    try:
        external = tuple(sorted({int(x) for x in spec.external.split(",") if x.strip()}))
    except ValueError:
        _fail("--external", f"comma-separated robot indices, got {spec.external!r}")
    # config key -> (value, the flag that set it)
    flags = {OVERRIDES[k]: (getattr(spec, k), FLAGS[k]) for k in OVERRIDES if getattr(spec, k) is not None}
    flags |= {"runtime.external_robots": (external, "--external"),
              "runtime.lockstep": (not spec.realtime, "--realtime"), "runtime.run_id": (run_id, "run id")}
    if spec.node_services is not None:
        flags["runtime.node_services"] = (spec.node_services == "on", "--node-services")
    if spec.record:               # else the config file's runtime.record holds
        flags["runtime.record"] = (True, "--record")
    in_file = data.get("runtime", {}) if isinstance(data.get("runtime"), dict) else {}
    step_timeout_s = flags.get("runtime.step_timeout_s", (base.runtime.step_timeout_s,))[0]
    for key in QUARTER_OF_STEP_TIMEOUT:
        if f"runtime.{key}" not in flags and key not in in_file:
            flags[f"runtime.{key}"] = (step_timeout_s / 4, "--step-timeout-s")
    cfg = base
    for key, (value, flag) in flags.items():       # one key at a time: the error names its flag
        try:
            cfg = cfg.replace(**{key: value})
        except ConfigError as exc:
            raise LaunchError(f"{flag}: {exc}") from None
    try:
        refuse_on_ros(cfg)
    except ConfigError as exc:
        raise LaunchError(f"--config: {exc}") from None
    return cfg


def _check_launcher_options(spec: LaunchSpec) -> None:
    if spec.network == "lan" and not spec.peers.strip():
        _fail("--peers", "--network lan needs the peers' addresses or subnet, e.g. 10.77.0.0/24")
    if spec.network != "lan" and (spec.peers or spec.netns):
        _fail("--peers" if spec.peers else "--netns", "only with --network lan")
    if spec.netns and spec.spawn != "exec":
        _fail("--netns", "needs --spawn exec (a forked process cannot change its network namespace)")
    if spec.discovery == "server" and spec.network == "lan":
        _fail("--discovery", "server runs on 127.0.0.1: only with --network loopback")
    if spec.ros_prefix and spec.spawn != "exec":
        _fail("--ros-prefix", "needs --spawn exec (the fork server runs the modules it imported itself)")
    if spec.respawn_max < 0:
        _fail("--respawn-max", f"must be >= 0, got {spec.respawn_max}")
    for name, lo_open in (("standin_latency_s", False), ("standin_noise_m", False), ("standin_cmd_timeout_s", True)):
        v = getattr(spec, name)
        if not math.isfinite(v) or v < 0 or (lo_open and v == 0):
            _fail(FLAGS[name], f"must be a finite number {'>' if lo_open else '>='} 0, got {v}")


def _check_model(spec: LaunchSpec, cfg: Config) -> Path | None:
    """Load the checkpoint once here (a clear error), not in N robot processes."""
    if spec.controller != "lpac":
        return None
    from robot_node.lpac import CheckpointError, LpacPolicy
    from robot_node.model_files import ModelFileError, resolve_model
    try:
        model = resolve_model(spec.model)
        LpacPolicy.load(model, cfg)
    except (CheckpointError, ModelFileError) as exc:
        raise LaunchError(f"--model: {exc}") from None
    return model.resolve()


def _check_out(spec: LaunchSpec) -> Path:
    """--out must be a folder we can write, new or empty unless --overwrite."""
    from world_sim.atomic_file import folder_problem
    out = Path(spec.out).absolute()
    if (why := folder_problem(out)) is not None:
        _fail("--out", why)
    if out.is_dir() and any(out.iterdir()) and not spec.overwrite:
        _fail("--out", f"'{out}' holds files (an earlier run?); give --overwrite to replace that run")
    return out


def resolve(spec: LaunchSpec, launcher_pid: int | None = None) -> Resolved:
    """Check everything and build every process's argv and params; touches nothing (raises LaunchError)."""
    _check_launcher_options(spec)
    cfg = _config(spec, secrets.randbits(63) | 1)
    model = _check_model(spec, cfg)
    out = _check_out(spec)
    flat = {k: v for k, v in flatten(cfg).items() if v != []}   # an empty list has no type in a params file
    cfg_path = str(out / "config.toml")

    def node(name, kind, index=None, **options) -> Process:
        params = flat | options
        return Process(name, kind, index, ["--config", cfg_path, "--ros-args", "--params-file",
                                           str(out / "params" / f"{name}.yaml")], params)

    # The bag recorder starts first: it subscribes to each topic as it appears (world_sim waits for it).
    procs = [node("bag", "bag", run_dir=str(out))] if cfg.runtime.record else []
    procs += [node("world_sim", "world_sim", run_dir=str(out)),
             node("dual_coordinator", "dual_coordinator", state_file=str(out / "dual_state.json"))]
    procs += [node(f"robot_{i}", "robot", i, robot_id=i, controller=spec.controller,
                   model_path=str(model or ""), run_dir=str(out), trace_inputs=spec.trace_inputs)
              for i in range(spec.robots)]
    if not spec.no_standin:
        rt = cfg.runtime
        procs += [Process(f"standin_{i}", "standin", i, [
            "--config", cfg_path, "--robot", str(i), "--latency-s", str(spec.standin_latency_s), "--pose-noise-m",
            str(spec.standin_noise_m), "--cmd-timeout-s", str(spec.standin_cmd_timeout_s), "--cmd-vel-type",
            rt.cmd_vel_type, "--seed", str(i)], {}) for i in rt.external_robots]
    procs.append(node("recorder", "recorder", run_dir=str(out),
                      launcher_pid=os.getpid() if launcher_pid is None else launcher_pid))
    if spec.network == "lan":
        from scripts.swarm.lan import parse_netns, parse_peers
        parse_peers(spec.peers)
        hosts = parse_netns(spec.netns)
        unknown = sorted(set(hosts) - {p.name for p in procs})
        if unknown:
            _fail("--netns", f"no such process: {', '.join(unknown)}")
        procs = [dataclasses.replace(p, netns=hosts.get(p.name)) for p in procs]
    if spec.ros_prefix:
        procs = [dataclasses.replace(p, executable=ros_executable(spec.ros_prefix, p.kind)) for p in procs]
    return Resolved(spec, cfg, out, model, procs)


def ros_executable(prefix: str, kind: str, environ: dict | None = None) -> str:
    """A node kind's executable in a colcon install (isolated PREFIX/<pkg>/lib/<pkg>/<exe>, or merged
    PREFIX/lib/<pkg>/<exe>), checked to exist and to be on the sourced environment's AMENT_PREFIX_PATH
    (without `source PREFIX/setup.bash` it would import nothing of the install)."""
    package, exe = ROS_EXECUTABLES[kind]
    root = Path(prefix).absolute()
    if not (root / "setup.bash").is_file():
        _fail("--ros-prefix", f"'{root}' is not a colcon install (no setup.bash)")
    for pkg_prefix in (root / package, root):
        path = pkg_prefix / "lib" / package / exe
        if path.is_file():
            break
    else:
        _fail("--ros-prefix", f"no executable {exe} of package {package} under '{root}' (colcon build it)")
    if not os.access(path, os.X_OK):
        _fail("--ros-prefix", f"'{path}' is not executable")
    sourced = [Path(p).absolute() for p in (os.environ if environ is None else environ)
               .get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if pkg_prefix not in sourced:
        _fail("--ros-prefix", f"'{pkg_prefix}' is not on AMENT_PREFIX_PATH: source '{root / 'setup.bash'}' first")
    return str(path)


def prepare_out(r: Resolved) -> None:
    """Remove an earlier run's files (--overwrite was checked), write config.toml and the params files."""
    from world_sim.ros_common import params_file_text
    for pattern in RUN_FILES:
        for f in r.out.glob(pattern):
            f.unlink()
    for d in RUN_DIRS:
        shutil.rmtree(r.out / d, ignore_errors=True)
        (r.out / d).mkdir(parents=True)
    shutil.rmtree(r.out / BAG_DIR, ignore_errors=True)
    (r.out / "config.toml").write_text(dump_toml(r.cfg))
    for p in r.processes:
        if p.params:
            (r.out / "params" / f"{p.name}.yaml").write_text(params_file_text(p.name, p.params))
