"""The one config schema as ROS parameters: every key is a read-only parameter ``section.key`` of
every node, with its source as description and its schema range; ``-p`` and ``--params-file`` set it,
and a bad value is a ConfigError naming the key (run in a subprocess: rclpy.init once per process)."""
import json
import subprocess
import sys

import pytest

from tests.stack_helpers import REPO
from scripts import ros_env
from world_sim import ros_common as rc
from world_sim.config import flatten, load_config

pytestmark = pytest.mark.ros

PROBE = r"""
import json, sys
import rclpy
from world_sim import ros_common as rc
base, ros_args = rc.base_config(sys.argv[1:], "probe")
rclpy.init(args=["probe"] + ros_args)
node = rclpy.create_node("probe")
try:
    cfg = rc.declare_config(node, base)
    d = node.describe_parameters(["runtime.step_timeout_s", "robots.num_robots"])
    print(json.dumps({"step_timeout_s": cfg.runtime.step_timeout_s, "gnn_mode": cfg.runtime.gnn_mode,
                      "external": list(cfg.runtime.external_robots), "robots": cfg.robots.num_robots,
                      "size_m": cfg.world.size_m, "read_only": d[0].read_only,
                      "range": [d[0].floating_point_range[0].from_value, d[0].floating_point_range[0].to_value],
                      "int_range": [d[1].integer_range[0].from_value, d[1].integer_range[0].to_value],
                      "description": d[1].description}))
except Exception as exc:
    print("ERROR", type(exc).__name__, exc)
finally:
    node.destroy_node()
    rclpy.shutdown()
"""


def _probe(*argv):
    with ros_env.free_domain_id() as domain:
        r = subprocess.run([sys.executable, "-c", PROBE, *argv], env=ros_env.ros_environment(domain), cwd=REPO,
                           capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    line = r.stdout.strip().splitlines()[-1]
    return line if line.startswith("ERROR") else json.loads(line)


def test_params_file_and_dash_p_set_config_keys(tmp_path):
    toml = tmp_path / "run.toml"
    toml.write_text("[world]\nsize_m = 256.0\n[sensing]\nlocal_map_px = 128\ncnn_map_px = 16\n")
    params = tmp_path / "node.yaml"
    flat = flatten(load_config(toml, {"robots.num_robots": 7, "runtime.gnn_mode": "delayed",
                                      "runtime.external_robots": [1, 3]}))
    params.write_text(rc.params_file_text("probe", flat))
    got = _probe("--config", str(toml), "--ros-args", "--params-file", str(params), "-p",
                 "runtime.step_timeout_s:=3.5")
    assert got["robots"] == 7 and got["gnn_mode"] == "delayed" and got["external"] == [1, 3]
    assert got["step_timeout_s"] == 3.5 and got["size_m"] == 256.0          # -p wins; the TOML gives defaults
    assert got["read_only"] and got["range"] == [0.0, 86400.0] and got["int_range"][0] == 1
    assert "paper" in got["description"]


@pytest.mark.parametrize("arg,words", [("runtime.step_timeout_s:=0.0", "'runtime.step_timeout_s' must be > 0"),
                                       ("runtime.gnn_mode:=bogus", "'runtime.gnn_mode' must be one of"),
                                       ("robots.num_robots:=2.5", "'robots.num_robots'"),
                                       ("runtime.external_robots:=[40]", "'runtime.external_robots' ([40])")])
def test_a_bad_parameter_is_a_clear_config_error(arg, words):
    got = _probe("--ros-args", "-p", arg)
    assert isinstance(got, str) and "ConfigError" in got and words in got, got


SERVICES_PROBE = r"""
import json, sys
import rclpy
from world_sim import ros_common as rc
base, ros_args = rc.base_config(sys.argv[1:], "probe")
rclpy.init(args=["probe"] + ros_args)
node = rclpy.create_node("probe", **rc.node_kwargs(base))
try:
    own = sorted(name for name, _ in node.get_service_names_and_types() if name.startswith("/probe/"))
    publishers = sorted(name for name, _ in node.get_publisher_names_and_types_by_node("probe", "/"))
    try:
        rc.declare_config(node, base)
        error = ""
    except Exception as exc:
        error = f"{type(exc).__name__}: {exc}"
    print(json.dumps({"services": own, "publishers": publishers, "error": error}))
finally:
    node.destroy_node()
    rclpy.shutdown()
"""


def _services_probe(*argv):
    with ros_env.free_domain_id() as domain:
        r = subprocess.run([sys.executable, "-c", SERVICES_PROBE, *argv], env=ros_env.ros_environment(domain),
                           cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_node_services_off_drops_the_parameter_and_type_description_services_and_rosout(tmp_path):
    on = _services_probe()
    assert {"/probe/get_parameters", "/probe/set_parameters", "/probe/get_type_description"} <= set(on["services"])
    assert "/rosout" in on["publishers"] and on["error"] == ""
    off_toml = tmp_path / "off.toml"
    off_toml.write_text("[runtime]\nnode_services = false\n")
    off = _services_probe("--config", str(off_toml))
    assert off["services"] == [] and "/rosout" not in off["publishers"] and off["error"] == ""
    # it must be known before the node exists: a -p value that differs from the --config file is refused
    late = _services_probe("--ros-args", "-p", "runtime.node_services:=false")
    assert late["error"].startswith("ConfigError") and "runtime.node_services" in late["error"], late
