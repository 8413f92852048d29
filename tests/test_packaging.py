"""Python packaging (pyproject.toml): exact pins, the console entry points, and no sys.path edits.

The packages import because `make` installs the repo with `pip install -e .[build,test]`; these tests
check that this stays the only mechanism: no `.pth` written by the Makefile, no `sys.path` edit in any
script or test, and every command of `[project.scripts]` installed, importable and callable."""
import importlib
import importlib.metadata
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
DIST = PYPROJECT["project"]["name"]
SCRIPTS = PYPROJECT["project"]["scripts"]
NODES = {"world-sim": "world_sim.node", "robot-node": "robot_node.node", "dual-coordinator": "dual_coordinator.node",
         "coverage-recorder": "world_sim.recorder_node", "standin-node": "world_sim.standin_node",
         "coverage-bag-recorder": "world_sim.bag_node"}


def _requirements():
    project = PYPROJECT["project"]
    reqs = list(project["dependencies"])
    for group in project["optional-dependencies"].values():
        reqs += group
    return reqs + PYPROJECT["build-system"]["requires"]


def test_every_dependency_pinned_exactly_torch_cpu_wheel():
    groups = PYPROJECT["project"]["optional-dependencies"]
    assert set(groups) == {"build", "test"}
    for req in _requirements():
        assert re.fullmatch(r"[A-Za-z0-9_.\-]+(\[[a-z0-9,]+\])?==[0-9][0-9A-Za-z.+]*", req), req
    assert "torch==2.13.0" in PYPROJECT["project"]["dependencies"]      # any other spec pulls CUDA
    assert "-e .[build,test]" in [line.strip() for line in (ROOT / "requirements.txt").read_text().splitlines()]


def test_no_pth_and_no_sys_path_edit():
    assert ".pth" not in (ROOT / "Makefile").read_text().replace("coverage_project.pth", "")
    offenders = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT)
        if rel.parts[0] in (".venv", "build", "runs", "data") or path == Path(__file__).resolve():
            continue
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if re.search(r"\bsys\.path\b", line):
                offenders.append(f"{rel}:{n}: {line.strip()}")
    assert not offenders, "\n".join(offenders)


def test_entry_points_installed_and_resolve():
    installed = {ep.name: ep.value for ep in importlib.metadata.distribution(DIST).entry_points
                 if ep.group == "console_scripts"}
    assert installed == SCRIPTS, "stale install: rerun `make setup` (pip install -e .)"
    for name, target in SCRIPTS.items():
        module, attr = target.split(":")
        assert callable(getattr(importlib.import_module(module), attr)), name
        assert (Path(sys.executable).parent / name).exists(), name
    for name, module in NODES.items():
        # a node's entry point must end in os._exit like `python -m <pkg>.node` (ros_common.exit_process)
        assert SCRIPTS[name] == f"{module}:entry"
        assert "rc.exit_process(main())" in Path(importlib.import_module(module).__file__).read_text()
    assert SCRIPTS["coverage-topics"] == "scripts.topics:entry"


@pytest.mark.parametrize("name", ["coverage-launch", "coverage-topics", "robot-node", "coverage-eval"])
def test_commands_run_from_anywhere(name, tmp_path):
    """An installed command runs from any folder (no cwd or sys.path trick), as `--help` shows."""
    exe = Path(sys.executable).parent / name
    r = subprocess.run([str(exe), "--help"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith("usage:")
