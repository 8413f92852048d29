"""launch/swarm.launch.py and launch/robot.launch.py describe what scripts/launch_swarm.py starts.

``launch_ros`` is not on PyPI, so these launch files are never run under a real ``ros2 launch``
here.  What is tested: each file loads with importlib from its path, ``generate_launch_description()``
runs on STAND-INS of ``launch``, ``launch.actions``, ``launch.substitutions`` and
``launch_ros.actions`` (below; installed into sys.modules for the test only, they record every
action's keyword arguments and mimic only what these files use: a declared argument's default or
"required", ``LaunchConfiguration.perform``, an ``OpaqueFunction`` called with the context), and the
nodes described (executable, node name, namespace, parameters, arguments, environment) equal the
launcher's ``resolve(spec).processes`` for the same arguments.  No DDS, no process is started.
"""
import importlib.util
import re
import sys
import tempfile
import types
from pathlib import Path

import pytest

from scripts import ros_env
from scripts.swarm.launch_description import NODE_ENV, read_params_file
from scripts.swarm.spec import NODE_MODULES, REPO, LaunchError, LaunchSpec, resolve

LAUNCH = REPO / "launch"
# (ROS package, executable) -> module: the console_scripts of each ament_python package's setup.py
ENTRY_MODULES = {(pkg, name): module for pkg in ("world_sim", "dual_coordinator", "robot_node")
                 for name, module in re.findall(r'"(\w+) = ([\w.]+):entry"', (REPO / pkg / "setup.py").read_text())}
# what launch_ros.actions.Node accepts (Jazzy), of which these files may use any
NODE_KWARGS = {"executable", "package", "name", "namespace", "exec_name", "parameters", "remappings",
               "ros_arguments", "arguments", "additional_env", "output", "respawn", "respawn_delay", "on_exit"}


# ---- stand-ins for launch / launch_ros (only what the launch files use) -----------------------------

class _Action:
    """Records its keyword arguments, like a launch action keeps them."""
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class DeclareLaunchArgument(_Action):
    def __init__(self, name, *, default_value=None, description=None, choices=None):
        super().__init__(name, default_value=default_value, description=description, choices=choices)
        self.name, self.default_value = name, default_value


class OpaqueFunction(_Action):
    def __init__(self, *, function, args=None, kwargs=None):
        super().__init__(function=function, args=args, kwargs=kwargs)


class SetEnvironmentVariable(_Action):
    def __init__(self, name, value):
        super().__init__(name=name, value=value)


class LaunchConfiguration:
    def __init__(self, variable_name, *, default=None):
        self.name, self.default = variable_name, default

    def perform(self, context):
        if self.name in context.launch_configurations:
            return context.launch_configurations[self.name]
        if self.default is None:
            raise RuntimeError(f"launch configuration '{self.name}' does not exist")     # SubstitutionFailure
        return self.default


class LaunchDescription:
    def __init__(self, initial_entities=None):
        self.entities = list(initial_entities or [])


class LaunchContext:
    def __init__(self):
        self.launch_configurations, self.environment = {}, {}


class Node(_Action):
    def __init__(self, **kwargs):
        assert set(kwargs) <= NODE_KWARGS, set(kwargs) - NODE_KWARGS
        assert "executable" in kwargs
        super().__init__(**kwargs)


@pytest.fixture
def stand_ins(monkeypatch):
    """The stand-in modules in sys.modules for this test only (monkeypatch restores them)."""
    mods = {name: types.ModuleType(name) for name in
            ("launch", "launch.actions", "launch.substitutions", "launch_ros", "launch_ros.actions")}
    mods["launch"].LaunchDescription, mods["launch"].LaunchContext = LaunchDescription, LaunchContext
    mods["launch"].actions, mods["launch"].substitutions = mods["launch.actions"], mods["launch.substitutions"]
    for cls in (DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable):
        setattr(mods["launch.actions"], cls.__name__, cls)
    mods["launch.substitutions"].LaunchConfiguration = LaunchConfiguration
    mods["launch_ros"].actions = mods["launch_ros.actions"]
    mods["launch_ros.actions"].Node = Node
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(f"launchfile_{path.name.split('.')[0]}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run_launch_file(path: Path, args: list[str]) -> tuple[list[Node], dict]:
    """What ``ros2 launch <path> name:=value ...`` would do up to starting processes: the nodes it
    would start, in order, and the environment it sets for them."""
    ld = _load(path).generate_launch_description()
    assert isinstance(ld, LaunchDescription)
    context = LaunchContext()
    context.launch_configurations = dict(a.split(":=", 1) for a in args)
    nodes = []

    def visit(entities):
        for e in entities:
            if isinstance(e, DeclareLaunchArgument):
                if e.name not in context.launch_configurations:
                    if e.default_value is None:
                        raise RuntimeError(f"Included launch description missing required argument '{e.name}'")
                    context.launch_configurations[e.name] = e.default_value
            elif isinstance(e, OpaqueFunction):
                visit(e.kwargs["function"](context, *(e.kwargs["args"] or []), **(e.kwargs["kwargs"] or {})) or [])
            elif isinstance(e, SetEnvironmentVariable):
                context.environment[e.kwargs["name"]] = e.kwargs["value"]
            elif isinstance(e, Node):
                nodes.append(e)
            else:
                raise AssertionError(f"unexpected entity {e!r}")
    visit(ld.entities)
    return nodes, context.environment


# ---- the comparison ---------------------------------------------------------------------------------

def _node_name(module: str) -> str:
    """The ROS node name that the node's module gives itself (``super().__init__("<name>"``)."""
    source = Path(importlib.util.find_spec(module).origin).read_text()
    return re.search(r'super\(\).__init__\("(\w+)"', source).group(1)


def _without_run_id(params: dict) -> dict:
    return {k: v for k, v in params.items() if k != "runtime.run_id"}


def _assert_same_node(node: Node, p, run_id=None):
    """A described node is the launcher's process p: entry point of p's module, the node's own name,
    its namespace, the arguments before --ros-args, the params file and its content."""
    k = node.kwargs
    assert ENTRY_MODULES[k["package"], k["executable"]] == NODE_MODULES[p.kind] == p.module, (k["executable"], p.module)
    assert k["name"] == _node_name(p.module)
    assert k.get("namespace") == (f"robot_{p.index}" if p.kind in ("robot", "standin") else None)
    assert k["additional_env"] == NODE_ENV
    if p.params:
        ros = p.argv[p.argv.index("--ros-args"):]
        assert ros == ["--ros-args", "--params-file", ros[-1]]
        assert k["arguments"] == p.argv[:p.argv.index("--ros-args")]
        assert k["parameters"] == [ros[-1]]                   # the launcher's own params file
        written = read_params_file(ros[-1])
        assert _without_run_id(written) == _without_run_id(p.params)       # run ids are fresh per launch
        if run_id is not None:
            assert written["runtime.run_id"] == run_id
    else:                                                      # the stand-in driver keeps its flags
        assert k["arguments"] == p.argv and "parameters" not in k
    # the command line launch_ros (Jazzy) builds from these: the node reads the same as from the launcher's
    from world_sim.ros_common import split_argv
    cmd = [k["executable"], *k["arguments"], "--ros-args", "-r", f"__node:={k['name']}"]
    cmd += [a for f in k.get("parameters", []) for a in ("--params-file", f)]
    cmd += ["-r", f"__ns:=/{k['namespace']}"] if "namespace" in k else []
    ours, ros_args = split_argv(cmd[1:])
    assert ours == split_argv(p.argv)[0]
    if p.kind == "robot":
        from robot_node.node import _robot_id                 # the namespace the node gives itself
        assert _robot_id(ros_args) == p.index


SPECS = {
    "3 robots dcvt": ["robots:=3", "steps:=12", "controller:=dcvt", "formulation:=fair", "seed:=4"],
    "2 robots dcvt, recorded": ["robots:=2", "steps:=5", "controller:=dcvt", "formulation:=fair", "record:=true"],
    "4 robots lpac, external 1": ["robots:=4", "steps:=9", "controller:=lpac", "formulation:=constrained",
                                  "external:=1", "realtime:=true", "rate_hz:=2", "gnn:=delayed",
                                  "step_timeout_s:=6.5", "trace_inputs:=false"],
}


def _launcher_argv(args: list[str]) -> list[str]:
    """The same options as the launcher's flags, written by hand (not through launch_description)."""
    argv = []
    for a in args:
        name, value = a.split(":=", 1)
        flag = "--" + name.replace("_", "-")
        argv += ([flag] if value == "true" else []) if value in ("true", "false") else [flag, value]
    return argv


@pytest.mark.parametrize("case", SPECS)
def test_swarm_launch_describes_the_launchers_processes(case, stand_ins, tmp_path, small_config, random_model):
    out = tmp_path / "run"
    args = SPECS[case] + [f"config:={small_config}", f"out:={out}"]
    if "controller:=lpac" in args:
        args.append(f"model:={random_model}")
    r = resolve(LaunchSpec.from_argv(_launcher_argv(args)))        # what launch_swarm.py would start
    nodes, env = run_launch_file(LAUNCH / "swarm.launch.py", args)

    assert [n.kwargs["name"] for n in nodes] and len(nodes) == len(r.processes)
    run_id = read_params_file(str(out / "params" / "world_sim.yaml"))["runtime.run_id"]
    for node, p in zip(nodes, r.processes):
        _assert_same_node(node, p, run_id)
    assert (out / "config.toml").is_file()
    kinds = [p.kind for p in r.processes]
    assert kinds.count("robot") == int(args[0].split(":=")[1]) and kinds.count("standin") == ("external:=1" in args)
    assert kinds.count("bag") == ("record:=true" in args)          # the bag recorder: a node of the launch too
    # the launcher's DDS environment (less the domain, which the launcher claims and the shell gives here)
    expected = ros_env.ros_environment(domain_id=7, base={})
    del expected["ROS_DOMAIN_ID"]
    assert env == expected and env["FASTRTPS_DEFAULT_PROFILES_FILE"] == ros_env.PROFILE_PATH

    # the run folder now holds a run: refused without overwrite, as the launcher does
    with pytest.raises(LaunchError, match="--out"):
        run_launch_file(LAUNCH / "swarm.launch.py", args)
    nodes, env = run_launch_file(LAUNCH / "swarm.launch.py", args + ["overwrite:=true", "dds_profile:=none"])
    assert env == {"RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}         # opted out: the shell's DDS settings
    assert [n.kwargs["name"] for n in nodes] == [_node_name(p.module) for p in r.processes]


def test_robot_launch_describes_the_launchers_robot(stand_ins, tmp_path, small_config, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))        # robot.launch.py's override files
    out = tmp_path / "run"
    args = SPECS["3 robots dcvt"] + [f"config:={small_config}", f"out:={out}", "external:=1"]
    r = resolve(LaunchSpec.from_argv(_launcher_argv(args)))
    run_launch_file(LAUNCH / "swarm.launch.py", args)             # writes params/robot_<i>.yaml
    robot_1 = next(p for p in r.processes if p.name == "robot_1")
    cfg = str(out / "config.toml")

    # the swarm host's params file of robot 1, an external robot: exactly the launcher's robot_1
    nodes, env = run_launch_file(LAUNCH / "robot.launch.py",
                                 ["robot_id:=1", f"params_file:={out / 'params' / 'robot_1.yaml'}", f"config:={cfg}"])
    assert len(nodes) == 1
    _assert_same_node(nodes[0], robot_1)
    assert env == {k: v for k, v in ros_env.ros_environment(domain_id=7, base={}).items() if k != "ROS_DOMAIN_ID"}

    # robot 2 made external, with another controller: the file's parameters with the two overrides
    robot_2 = next(p for p in r.processes if p.name == "robot_2")
    nodes, env = run_launch_file(LAUNCH / "robot.launch.py",
                                 ["robot_id:=2", f"params_file:={out / 'params' / 'robot_2.yaml'}",
                                  "controller:=lpac", "dds_profile:=none"])
    k = nodes[0].kwargs
    assert (k["package"], k["executable"], k["name"], k["namespace"], k["arguments"]) == \
        ("robot_node", "robot_node", "robot_node", "robot_2", [])
    [file] = k["parameters"]
    assert Path(file).parent != out / "params"                     # the run's own file is left alone
    assert _without_run_id(read_params_file(file)) == \
        _without_run_id(robot_2.params) | {"controller": "lpac", "runtime.external_robots": [1, 2]}
    assert env == {"RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}

    # by hand, no params file: the config's defaults and the robot's own options
    nodes, _ = run_launch_file(LAUNCH / "robot.launch.py", ["robot_id:=0", f"config:={cfg}", "external:=false"])
    assert nodes[0].kwargs["arguments"] == ["--config", cfg]
    assert read_params_file(nodes[0].kwargs["parameters"][0]) == {"robot_id": 0}

    with pytest.raises(RuntimeError, match="robot_id"):
        run_launch_file(LAUNCH / "robot.launch.py", [])


def test_bad_launch_arguments_are_the_launchers_errors(stand_ins, tmp_path):
    base = ["steps:=5", "controller:=dcvt", "formulation:=fair", f"out:={tmp_path / 'run'}"]
    with pytest.raises(RuntimeError, match="required argument 'robots'"):
        run_launch_file(LAUNCH / "swarm.launch.py", base)
    with pytest.raises(LaunchError, match="--external"):
        run_launch_file(LAUNCH / "swarm.launch.py", base + ["robots:=3", "external:=x"])
    with pytest.raises(LaunchError, match="bad launch arguments"):
        run_launch_file(LAUNCH / "swarm.launch.py", base + ["robots:=three"])
    with pytest.raises(LaunchError, match="realtime"):
        run_launch_file(LAUNCH / "swarm.launch.py", base + ["robots:=3", "realtime:=maybe"])
    assert not (tmp_path / "run").exists()                          # refused before anything is written


def test_launch_files_load_without_launch_ros(monkeypatch):
    """The repo never imports the launch files, and loading one needs no ``launch``/``launch_ros``."""
    for name in ("launch", "launch.actions", "launch.substitutions", "launch_ros", "launch_ros.actions"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    for path in sorted(LAUNCH.glob("*.launch.py")):
        assert callable(_load(path).generate_launch_description)
    assert sorted(p.name for p in LAUNCH.glob("*.launch.py")) == ["robot.launch.py", "swarm.launch.py"]
    for name in ("launch", "launch_ros"):
        assert name not in sys.modules
