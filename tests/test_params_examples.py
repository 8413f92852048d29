"""The example params files in config/ (one per node kind, ``/**: ros__parameters:``): every key is a
real parameter of its node with a value the schema accepts (so the examples cannot rot), and a
hand-started stack run on edited copies of them shows their values take effect."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

from tests.stack_helpers import REPO, _leaked_shm, _shm
from scripts import ros_env
from scripts.swarm import shm
from world_sim import ros_common as rc
from world_sim.bus_validation import BusRules
from world_sim.scenario import EpisodeSetup
from world_sim.stepper import WorldStepper
from world_sim.config import Config, ConfigError, config_from_flat, flatten, key_specs

EXAMPLES = {"world_sim": REPO / "config" / "world_sim.params.yaml",
            "dual_coordinator": REPO / "config" / "dual_coordinator.params.yaml",
            "robot_node": REPO / "config" / "robot_node.params.yaml"}

# The keys every node checks the bus against (BusRules, but the run id): equal in every example.
SHARED = ("robots.num_robots", "fields.num_fields", "world.size_m", "world.resolution_m_per_px",
          "comm.comm_radius_m", "dynamics.dt_s", "episode.num_steps", "dual.period_steps", "dual.formulation",
          "sensing.sensor_window_px", "dual.objective_field", "runtime.beacon_mode", "dynamics.max_speed_m_per_s")


def _options(kind: str) -> dict:
    """The node's own parameters {name: (default, description)}."""
    if kind == "world_sim":
        from world_sim.node import OPTIONS
    elif kind == "dual_coordinator":
        from dual_coordinator.node import OPTIONS
    else:
        from robot_node.node import OPTIONS
    return OPTIONS


def _flat(tree: dict, prefix: str = "") -> dict:
    """Nested maps to dotted names, as rcl reads a params file."""
    out = {}
    for k, v in tree.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, name + "."))
        else:
            out[name] = v
    return out


def _load(path) -> dict:
    data = yaml.safe_load(path.read_text())
    assert list(data) == ["/**"] and list(data["/**"]) == ["ros__parameters"], f"{path.name}: not /**: ros__parameters:"
    return _flat(data["/**"]["ros__parameters"])


def _lines(path) -> dict:
    """{dotted name: the 0-based line of its key} (from the YAML node marks)."""
    out = {}

    def walk(node, prefix):
        for k, v in node.value:
            name = f"{prefix}{k.value}"
            if isinstance(v, yaml.MappingNode):
                walk(v, name + ".")
            else:
                out[name] = k.start_mark.line
    root = yaml.compose(path.read_text())
    walk(root.value[0][1].value[0][1], "")
    return out


@pytest.mark.parametrize("kind", sorted(EXAMPLES))
def test_every_example_key_is_a_real_parameter_with_a_valid_value(kind):
    path = EXAMPLES[kind]
    values = _load(path)
    specs = {s.name: s for s in key_specs()}
    options = _options(kind)
    unknown = sorted(set(values) - set(specs) - set(options))
    assert not unknown, f"{path.name}: not parameters of {kind}: {unknown}"
    for name, value in values.items():
        want = specs[name].type if name in specs else type(options[name][0])
        if want is tuple:
            ok = isinstance(value, list) and value and all(type(v) is int for v in value)
        else:
            ok = type(value) is want           # rcl types a YAML 1 as an integer: a double key needs 1.0
        assert ok, f"{path.name}: {name}: {value!r} is not a {want.__name__} parameter"
    config = {k: v for k, v in values.items() if k in specs}
    try:
        config_from_flat(flatten(Config()) | config)
    except ConfigError as exc:
        pytest.fail(f"{path.name}: {exc}")
    # Each value is the default unless its line (or the one above) says why.
    defaults = flatten(Config()) | {k: v[0] for k, v in options.items()}
    text, lines = path.read_text().splitlines(), _lines(path)
    for name, value in values.items():
        if value != defaults[name]:
            k = lines[name]
            assert "#" in text[k] or text[k - 1].strip().startswith("#"), \
                f"{path.name}: {name} = {value!r} differs from the default {defaults[name]!r} without a comment"
    assert values.get("runtime.run_id") == 0, f"{path.name}: runtime.run_id 0 (drawn or bound at start)"


def test_examples_agree_on_the_keys_every_node_checks():
    # BusRules' beacon_cells derives from two keys of their own (beacon_mode, max speed) and shared ones
    assert len(SHARED) == len([f for f in BusRules.__dataclass_fields__ if f != "run_id"]) + 1
    loaded = {kind: _load(p) for kind, p in EXAMPLES.items()}
    for name in SHARED:
        got = {kind: v.get(name, "<missing>") for kind, v in loaded.items()}
        assert len(set(map(repr, got.values()))) == 1 and "<missing>" not in got.values(), (name, got)


# -- the examples take effect ----------------------------------------------------------------------
SMALL = {"world.size_m": 256.0, "comm.comm_radius_m": 96.0, "robots.num_robots": 2, "episode.num_steps": 4}
ROBOTS, STEPS = 2, 4


def _edited(kind: str, out, name: str, changes: dict):
    """A copy of the example with ``changes`` (every key must be in the example already)."""
    data = yaml.safe_load(EXAMPLES[kind].read_text())
    params = data["/**"]["ros__parameters"]
    for key, value in changes.items():
        *sections, leaf = key.split(".")
        node = params
        for s in sections:
            node = node[s]
        assert leaf in node, f"{EXAMPLES[kind].name} has no {key}"
        node[leaf] = value
    path = out / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _read_json(path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _stop(procs: dict, grace_s: float = 30.0) -> dict:
    """SIGTERM every process by PID, wait, SIGKILL what is left; returns {name: returncode}."""
    for p in procs.values():
        if p.poll() is None:
            os.kill(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    codes = {}
    for name, p in procs.items():
        try:
            codes[name] = p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.kill(p.pid, signal.SIGKILL)
            codes[name] = p.wait()
    return codes


@pytest.mark.ros
def test_params_files_take_effect(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    files = {"world_sim": _edited("world_sim", tmp_path, "world_sim", SMALL | {"run_dir": str(run)}),
             "dual_coordinator": _edited("dual_coordinator", tmp_path, "dual_coordinator",
                                         SMALL | {"state_file": str(run / "dual_state.json")})}
    for i in range(ROBOTS):
        files[f"robot_{i}"] = _edited("robot_node", tmp_path, f"robot_{i}",
                                      SMALL | {"sensing.local_map_px": 128, "sensing.cnn_map_px": 16,
                                               "robot_id": i, "controller": "dcvt", "run_dir": str(run)})
    module = {"world_sim": "world_sim.node", "dual_coordinator": "dual_coordinator.node"}
    shm_before = _shm()
    try:
        domain = ros_env.free_domain_id()
        procs, logs = {}, {}
        try:
            env = ros_env.ros_environment(domain)
            for name, params in files.items():
                logs[name] = tmp_path / f"{name}.log"
                with open(logs[name], "w") as log:
                    procs[name] = subprocess.Popen(
                        [sys.executable, "-m", module.get(name, "robot_node.node"), "--ros-args", "--params-file",
                         str(params)], env=env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)

            def tails():
                return "".join(f"\n--- {n}\n{p.read_text()[-3000:]}" for n, p in logs.items())

            def wait_for(what, ready, timeout_s):
                deadline = time.monotonic() + timeout_s
                while not ready():
                    dead = {n: p.returncode for n, p in procs.items() if p.poll() is not None}
                    assert not dead, f"exited while waiting for {what}: {dead}{tails()}"
                    assert time.monotonic() < deadline, f"no {what} within {timeout_s} s{tails()}"
                    time.sleep(0.5)

            summary_path = run / "world_sim_summary.json"
            wait_for("finished world_sim summary", lambda: (_read_json(summary_path) or {}).get("finished"), 300)

            def final_lines():
                out = {}
                for i in range(ROBOTS):
                    p = run / f"robot_{i}.trace.jsonl"
                    lines = [json.loads(x) for x in p.read_text().splitlines()] if p.exists() else []
                    if not any(r.get("final") for r in lines):
                        return None
                    out[i] = lines
                return out
            wait_for("final robot trace lines", final_lines, 60)
            traces = final_lines()
        finally:
            codes = _stop(procs)
            domain.release()
        text = {n: p.read_text() for n, p in logs.items()}
        bad = {n: c for n, c in codes.items() if c != 0 and not (c == 1 and rc.TEARDOWN_HUNG_MARK in text[n])}
        assert not bad, f"bad exits {bad}" + "".join(f"\n--- {n}\n{text[n][-3000:]}" for n in bad)

        ws = json.loads(summary_path.read_text())
        assert ws["finished"] and ws["num_steps"] == STEPS and ws["dead"] == {} and ws["bad_input"] == {}, ws
        # the world of the edited files (a 256 m square, 2 robots), not the defaults: the same J_ref
        small = config_from_flat(flatten(Config()) | SMALL)
        assert ws["cost_ref_m2"] == WorldStepper.from_setup(EpisodeSetup.make(small)).cost_ref
        run_id = ws["run_id"]
        assert run_id != 0                                                  # drawn by world_sim
        dual = json.loads((run / "dual_summary.json").read_text())
        # bound by the dual, which saw the costs of every step (its summary is rewritten at exit)
        assert dual["run_id"] == run_id and dual["last_step"] == STEPS and dual["bad_input"] == {}, dual
        assert json.loads((run / "dual_state.json").read_text())["run_id"] == run_id
        for i in range(ROBOTS):
            steps = [r["step"] for r in traces[i] if not r.get("final")]
            final = [r for r in traces[i] if r.get("final")]
            assert steps == list(range(STEPS)) and [r["step"] for r in final] == [STEPS], (i, steps, final)
            assert final[0]["bad_input"] == {}, final
            assert all(0.0 <= x <= 256.0 for r in traces[i] if not r.get("final") for x in r["pos"])
            assert f"bound to run {run_id}" in text[f"robot_{i}"], text[f"robot_{i}"][-3000:]
        assert f"run id {run_id}" in text["world_sim"] and "N=2" in text["world_sim"]
    finally:
        leaked = _leaked_shm(shm_before)
        if leaked:
            shm.clean(shm_before)
    assert leaked == set(), f"Fast DDS shared-memory files left behind: {sorted(leaked)}"
