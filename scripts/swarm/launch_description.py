"""What the ROS 2 launch files describe, as plain data (no ``launch`` import): one source for both.

``describe(resolve(spec))`` turns the launcher's processes (``scripts/swarm/spec.py``) into the ROS
nodes that ``launch/swarm.launch.py`` hands to ``launch_ros.actions.Node``: package and executable (the
ROS package's, colcon-built: ``lib/<package>/<executable>``), node name, namespace, parameters (the
process's params file, written by ``spec.prepare_out``, and its content), the arguments before
``--ros-args`` and the environment. ``robot_node_launch`` does the same for one robot's computer
(``launch/robot.launch.py``).
The launch arguments are the launcher's flags (``LaunchSpec``), spelled ``name:=value``;
``spec_argv`` turns them back into the launcher's command line, so both parse and check them alike.

Environment (``dds_environment``): by default the launcher's, ``RMW_IMPLEMENTATION=rmw_fastrtps_cpp``,
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and ``FASTRTPS_DEFAULT_PROFILES_FILE`` = the repo's
loopback profile; ``dds_profile:=<path>`` another profile; ``dds_profile:=none`` opts out of both
the profile and LOCALHOST (a robot that talks across hosts), leaving them as the shell has them.
``ROS_DOMAIN_ID`` is the shell's (the launcher claims a free one; a launch file does not).
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path

from scripts import ros_env
from scripts.swarm.spec import FLAGS, ROS_EXECUTABLES, LaunchError, LaunchSpec, Resolved

# process kind -> ROS node name, in robot_<i>?  (package and executable: spec.ROS_EXECUTABLES)
NODE_NAMES = {"world_sim": ("world_sim", False), "dual_coordinator": ("dual_coordinator", False),
              "robot": ("robot_node", True), "standin": ("standin_driver", True), "recorder": ("recorder", False),
              "bag": ("bag_recorder", False)}
# per process, as the launcher runs them (it sets these for itself, its children inherit them)
NODE_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
# launcher-only flags: a launch file always starts one process per node, never respawns, draws nothing
# and uses the shell's discovery
LAUNCHER_ONLY = ("spawn", "no_progress", "respawn", "respawn_max", "animate", "discovery")
REQUIRED = ("robots", "steps", "controller", "formulation", "out")


@dataclass(frozen=True)
class NodeLaunch:
    process: str               # the launcher's process name: robot_3, world_sim, standin_1, ...
    kind: str                  # key of spec.NODE_MODULES
    package: str               # the ROS package that owns the node (= its Python package)
    executable: str            # lib/<package>/<executable> (console_scripts of <package>/setup.py)
    name: str                  # ROS node name
    namespace: str             # "" (root) or robot_<i>
    parameters: dict           # every ROS parameter the description sets ({} for the stand-in)
    params_file: str | None    # a file holding exactly ``parameters`` (None: pass the dict)
    arguments: list[str]       # before --ros-args
    env: dict = field(default_factory=dict)

    def ros_parameters(self) -> list:
        """``launch_ros.actions.Node(parameters=...)``: the file (launch_ros would re-type string values
        of a dict through YAML), else the dict, else nothing."""
        return [self.params_file] if self.params_file else [self.parameters] if self.parameters else []


@dataclass(frozen=True)
class SwarmLaunch:
    environment: dict          # SetEnvironmentVariable, for every process of the launch
    nodes: list[NodeLaunch]


def dds_environment(dds_profile: str = "") -> dict:
    """'' (default): the loopback profile; 'none': neither a profile nor LOCALHOST; else a profile path."""
    env = {"RMW_IMPLEMENTATION": ros_env.RMW}
    if dds_profile.strip().lower() == "none":
        return env
    profile = dds_profile.strip() or ros_env.PROFILE_PATH
    if not os.path.isfile(profile):
        raise LaunchError(f"dds_profile: Fast DDS profile not found: {profile}")
    return env | {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                  "FASTRTPS_DEFAULT_PROFILES_FILE": os.path.abspath(profile)}


def _node(proc_name: str, kind: str, index: int | None, parameters: dict, params_file: str | None,
          arguments: list[str]) -> NodeLaunch:
    package, executable = ROS_EXECUTABLES[kind]
    name, namespaced = NODE_NAMES[kind]
    return NodeLaunch(proc_name, kind, package, executable, name, f"robot_{index}" if namespaced else "",
                      dict(parameters), params_file, list(arguments), dict(NODE_ENV))


def describe(r: Resolved, dds_profile: str = "") -> SwarmLaunch:
    """The launcher's processes as ROS nodes: same executables' modules, names, namespaces, params."""
    nodes = []
    for p in r.processes:
        if "--ros-args" in p.argv:         # <args> --ros-args --params-file F (spec.resolve's one form)
            k = p.argv.index("--ros-args")
            rest = p.argv[k + 1:]
            if rest[:1] != ["--params-file"] or len(rest) != 2:
                raise LaunchError(f"{p.name}: unexpected ROS arguments {rest}")
            nodes.append(_node(p.name, p.kind, p.index, p.params, rest[1], p.argv[:k]))
        else:
            nodes.append(_node(p.name, p.kind, p.index, p.params, None, p.argv))
    return SwarmLaunch(dds_environment(dds_profile), nodes)


# ---- launch arguments: the launcher's flags, name:=value -------------------------------------------

def _is_bool(f: dataclasses.Field) -> bool:
    return f.default is False


def launch_arguments() -> list[tuple[str, str | None, str]]:
    """(name, default or None when required, description) for swarm.launch.py's DeclareLaunchArgument."""
    out = []
    for f in dataclasses.fields(LaunchSpec):
        if f.name in LAUNCHER_ONLY:
            continue
        if f.name in REQUIRED:
            default = None
        elif _is_bool(f):
            default = "false"
        else:
            default = "" if f.default is None else str(f.default)
        out.append((f.name, default, f"the launcher's {FLAGS[f.name]} ('' = its default)"))
    return out + [("dds_profile", "", "'' = the repo's loopback profile and LOCALHOST, 'none' = neither, "
                                      "else a Fast DDS profile path")]


def parse_bool(name: str, value: str) -> bool:
    v = value.strip().lower()
    if v in ("true", "1"):
        return True
    if v in ("false", "0", ""):
        return False
    raise LaunchError(f"{name}: true or false, got {value!r}")


def spec_argv(values: dict[str, str]) -> list[str]:
    """Launch argument values (strings) -> the launcher's command line for the same run."""
    fields = {f.name: f for f in dataclasses.fields(LaunchSpec)}
    argv = []
    for name, value in values.items():
        if name == "dds_profile":
            continue
        if name not in fields or name in LAUNCHER_ONLY:
            raise LaunchError(f"unknown launch argument {name!r}")
        if _is_bool(fields[name]):
            argv += [FLAGS[name]] if parse_bool(name, value) else []
        elif value != "":
            argv += [FLAGS[name], value]
    return argv


def spec_from_launch_arguments(values: dict[str, str]) -> LaunchSpec:
    argv = spec_argv(values)
    try:
        return LaunchSpec.from_argv(argv)
    except SystemExit:                       # argparse printed its one line
        raise LaunchError(f"bad launch arguments: {' '.join(argv)}") from None


# ---- one robot's computer ---------------------------------------------------------------------------

def read_params_file(path: str) -> dict:
    """The ``ros__parameters`` of every section of a params file (YAML; ours are JSON, a subset)."""
    import yaml
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise LaunchError(f"params_file: cannot read {path}: {exc}") from None
    params = {}
    for section in data.values():
        params |= (section or {}).get("ros__parameters", {})
    return params


def robot_node_launch(robot_id: int, params_file: str = "", config: str = "", controller: str = "",
                      model: str = "", run_dir: str = "", external: bool = True,
                      params: dict | None = None) -> NodeLaunch:
    """robot_<i>'s node: the given params file's parameters (``params``: its content, read by the
    caller), then each option that is given; ``external``: its pose comes from its driver
    (``runtime.external_robots`` gets ``robot_id``).  With no override the file itself is passed."""
    base = dict(params or {})
    overrides = {"robot_id": robot_id}
    if controller:
        overrides["controller"] = controller
    if model:
        overrides["model_path"] = str(Path(model).resolve())
    if run_dir:
        overrides["run_dir"] = run_dir
    if external:
        overrides["runtime.external_robots"] = sorted(set(base.get("runtime.external_robots", [])) | {robot_id})
    merged = base | overrides
    file = params_file if params_file and merged == base else None
    return _node(f"robot_{robot_id}", "robot", robot_id, merged, file, ["--config", config] if config else [])


def write_params(node: NodeLaunch, folder: str) -> str:
    """Write a node's parameters to ``folder/<process>.yaml`` (the launcher's layout) and return the path."""
    from world_sim.ros_common import params_file_text
    path = Path(folder) / f"{node.process}.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(params_file_text(node.name, node.parameters))
    return str(path)

