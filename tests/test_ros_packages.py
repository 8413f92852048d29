"""The ament_python packages' metadata agrees with their code (no build; tests/test_colcon_build.py builds).

- every package.xml parses (catkin_pkg), is ament_python and names its folder;
- what a package's modules import is what its package.xml declares: our packages (world_sim is the
  base every node depends on; the graph has no cycle) and the third-party keys (numpy -> python3-numpy);
- setup.py's console_scripts are the launcher's ROS executables (scripts/swarm/spec.py), each the
  ``entry`` of the node's module; its data files exist; the versions are the pyproject's.
"""
import ast
import re
import sys
import tomllib

import pytest
from catkin_pkg.package import parse_package

from scripts.swarm.spec import NODE_MODULES, REPO, ROS_EXECUTABLES

PACKAGES = ("world_sim", "dual_coordinator", "robot_node")
OURS = set(PACKAGES) | {"scripts"}
# a top-level import -> the package.xml key that provides it (rosdep keys for the Python libraries)
KEYS = {"numpy": "python3-numpy", "scipy": "python3-scipy", "torch": "python3-torch", "yaml": "python3-yaml",
        "matplotlib": "python3-matplotlib", "rclpy": "rclpy", "rcl_interfaces": "rcl_interfaces",
        "geometry_msgs": "geometry_msgs", "rosgraph_msgs": "rosgraph_msgs", "std_msgs": "std_msgs",
        "coverage_interfaces": "coverage_interfaces", "nav_msgs": "nav_msgs",
        "visualization_msgs": "visualization_msgs", "builtin_interfaces": "builtin_interfaces",
        "rosbags": "python3-rosbags-pip"}


def _imports(package: str) -> set[str]:
    """Top-level names every module of the package imports (also inside functions), but its own."""
    names = set()
    for path in (REPO / package).rglob("*.py"):
        if path.name == "setup.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names - {package}


def _exec_depends(package: str) -> set[str]:
    return {d.name for d in parse_package(str(REPO / package / "package.xml")).exec_depends}


@pytest.mark.parametrize("package", PACKAGES)
def test_package_xml_declares_what_the_code_imports(package):
    pkg = parse_package(str(REPO / package / "package.xml"))
    assert pkg.name == package and pkg.get_build_type() == "ament_python"
    assert pkg.version == tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]
    imported = _imports(package)
    third_party = {m for m in imported - OURS if m not in sys.stdlib_module_names}
    unknown = third_party - set(KEYS)
    assert not unknown, f"{package} imports {sorted(unknown)}: add its key to KEYS and package.xml"
    needed = {KEYS[m] for m in third_party} | (imported & OURS)
    declared = _exec_depends(package)
    assert "scripts" not in imported, f"{package} imports scripts, which no ROS package installs"
    assert needed - declared == set(), f"{package}/package.xml lacks {sorted(needed - declared)}"
    assert declared - needed == set(), f"{package}/package.xml declares unused {sorted(declared - needed)}"


def test_package_graph_has_world_sim_at_its_base_and_no_cycle():
    deps = {p: _exec_depends(p) & set(PACKAGES) for p in PACKAGES}
    assert deps == {"world_sim": set(), "dual_coordinator": {"world_sim"}, "robot_node": {"world_sim"}}
    assert "coverage_interfaces" in _exec_depends("world_sim")
    msgs = parse_package(str(REPO / "msgs_spec" / "package.xml"))
    assert msgs.name == "coverage_interfaces" and msgs.get_build_type() == "ament_cmake"


@pytest.mark.parametrize("package", PACKAGES)
def test_setup_py_installs_the_launchers_executables_and_existing_data(package):
    setup = (REPO / package / "setup.py").read_text()
    tree = ast.parse(setup)
    call = next(n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "setup")
    kw = {k.arg: ast.literal_eval(k.value) for k in call.keywords}
    assert kw["name"] == package and kw["package_dir"][package] == "."
    scripts = dict(s.split(" = ") for s in kw["entry_points"]["console_scripts"])
    expected = {exe: f"{NODE_MODULES[kind]}:entry" for kind, (pkg, exe) in ROS_EXECUTABLES.items() if pkg == package}
    assert scripts == expected
    for module in expected.values():       # each entry ends the process like `python -m` (os._exit)
        assert "rc.exit_process(main())" in (REPO / (module.split(":")[0].replace(".", "/") + ".py")).read_text()
    files = {dest: srcs for dest, srcs in kw["data_files"]}
    assert files["share/ament_index/resource_index/packages"] == [f"resource/{package}"]
    assert files[f"share/{package}"] == ["package.xml"]
    for srcs in files.values():
        for src in srcs:
            assert (REPO / package / src).is_file(), src
    assert (REPO / package / "resource" / package).read_text() == ""
    cfg = (REPO / package / "setup.cfg").read_text()
    assert re.search(rf"install_scripts=\$base/lib/{package}\b", cfg)
    assert re.search(rf"script_dir=\$base/lib/{package}\b", cfg)


def test_importing_a_setup_py_as_a_module_does_nothing():
    import importlib
    for package in PACKAGES:
        importlib.import_module(f"{package}.setup")      # pip's tree holds it: must not run setup()
