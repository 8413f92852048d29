"""colcon builds the ROS packages; their installed executables run an episode equal to the in-repo run
(recorded with --record by the installed bag recorder).

A copy of the four packages' tracked files (msgs_spec, world_sim, dual_coordinator, robot_node and the
config/ files they install) is built with the pinned colcon (``pip install -e .[build]``) into a
temporary build base and install prefix (nothing is written into the source space).  Then, in a shell that
sources ``PREFIX/setup.bash`` (all it sources), the launcher starts every node as its installed ROS
executable (``--spawn exec --ros-prefix PREFIX``: ``PREFIX/robot_node/lib/robot_node/robot_node`` ...,
what ``ros2 run`` starts), and the 4-robot lockstep LPAC episode (the shipped model, installed as
package data) must equal, bit for bit, the same launch from the repo's modules (``python -m``).
"""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from scripts import ros_env
from scripts.swarm.spec import REPO, ROS_EXECUTABLES, LaunchSpec
from tests.stack_helpers import _check_hygiene, _shm
from tests.test_bus_flood import _rows, _same_episode

pytestmark = pytest.mark.ros

PACKAGES = ("msgs_spec", "world_sim", "dual_coordinator", "robot_node")
ROBOTS, STEPS = 4, 12
BIN = Path(sys.executable).parent


def _copy_sources(src: Path) -> None:
    files = subprocess.run(["git", "ls-files", "-z", *PACKAGES, "config"], cwd=REPO, capture_output=True,
                           check=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / rel, src / rel)


def _colcon_build(src: Path, ws: Path) -> Path:
    env = dict(os.environ, AMENT_PREFIX_PATH=sys.prefix, CMAKE_PREFIX_PATH=sys.prefix)
    cmd = [str(BIN / "colcon"), "--log-base", str(ws / "log"), "build",
           "--base-paths", *(str(src / p) for p in PACKAGES),
           "--build-base", str(ws / "build"), "--install-base", str(ws / "install"),
           "--event-handlers", "console_direct-",
           "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}", "-DBUILD_TESTING=OFF"]
    r = subprocess.run(cmd, cwd=ws, env=env, capture_output=True, text=True, timeout=900)
    logs = "".join(f"--- {f}\n{f.read_text()[-3000:]}" for f in sorted((ws / "log").glob("latest_build/*/stderr.log")))
    assert r.returncode == 0, f"colcon build failed:\n{r.stdout[-4000:]}\n{r.stderr[-4000:]}\n{logs}"
    for package in ("coverage_interfaces", "world_sim", "dual_coordinator", "robot_node"):
        assert f"Finished <<< {package}" in r.stdout, r.stdout[-2000:]
    return ws / "install"


def _sourced_environment(prefix: Path) -> dict:
    """os.environ after ``source PREFIX/setup.bash`` (the only thing sourced)."""
    r = subprocess.run(["bash", "-c", f'source "{prefix}/setup.bash" && env -0'], capture_output=True, check=True,
                       timeout=60)
    return dict(line.split("=", 1) for line in r.stdout.decode().split("\0") if "=" in line)


def _launch(out: Path, env_base: dict, extra: list[str]) -> dict:
    """The paper's config (the shipped model's), 4 robots, LPAC, lockstep, one process per node."""
    domain = ros_env.free_domain_id()
    try:
        env = ros_env.ros_environment(domain, base=env_base)
        spec = LaunchSpec(ROBOTS, STEPS, "lpac", "fair", str(out), seed=3, spawn="exec", no_progress=True)
        cmd = spec.command() + extra
        r = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=400)
    finally:
        domain.release()
    assert r.returncode == 0, f"launcher failed ({r.returncode}):\n{r.stdout}\n{r.stderr}\n" + "".join(
        f"--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted((out / "logs").glob("*.log")))
    return json.loads((out / "launch_summary.json").read_text())


def test_colcon_built_executables_run_the_in_repo_episode(tmp_path):
    src, ws = tmp_path / "src", tmp_path / "ws"
    src.mkdir(), ws.mkdir()
    _copy_sources(src)
    sources = sorted(src.rglob("*"))
    prefix = _colcon_build(src, ws)
    assert sorted(src.rglob("*")) == sources, "colcon wrote into the source space"

    # the ament layout: executables where `ros2 run` looks, the resource marker, package.xml, data files
    for package, exe in ROS_EXECUTABLES.values():
        assert os.access(prefix / package / "lib" / package / exe, os.X_OK), (package, exe)
    for package in ("world_sim", "dual_coordinator", "robot_node", "coverage_interfaces"):
        assert (prefix / package / "share" / "ament_index" / "resource_index" / "packages" / package).is_file()
        assert (prefix / package / "share" / package / "package.xml").is_file()
    for package in ("world_sim", "dual_coordinator", "robot_node"):
        assert (prefix / package / "share" / package / "config" / f"{package}.params.yaml").is_file()
    assert (prefix / "world_sim" / "share" / "world_sim" / "config" / "fastdds_loopback.xml").is_file()
    site = prefix / "robot_node" / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    shipped = site / "robot_node" / "models" / "lpac_cpu.pt"
    assert shipped.read_bytes() == (REPO / "robot_node" / "models" / "lpac_cpu.pt").read_bytes()
    assert not (site / "robot_node" / "setup.py").exists()

    # what the installed executables import: the install's modules and interfaces, not the repo's
    sourced = _sourced_environment(prefix)
    probe = ("import coverage_interfaces, dual_coordinator, robot_node, robot_node.registry, world_sim\n"
             "print(*[m.__file__ for m in (coverage_interfaces, dual_coordinator, robot_node, world_sim)])\n"
             "print(robot_node.registry.DEFAULT_MODEL)")
    r = subprocess.run([sys.executable, "-c", probe], env=sourced, cwd=tmp_path, capture_output=True, text=True,
                       check=True, timeout=120)
    files = r.stdout.split()
    assert all(f.startswith(str(prefix)) for f in files), files

    shm_before = _shm()
    # recorded too: the installed bag recorder finds the installed interfaces' .msg files
    installed = _launch(tmp_path / "installed", sourced, ["--ros-prefix", str(prefix), "--record"])
    _check_hygiene(tmp_path / "installed", shm_before, robots=ROBOTS, processes=ROBOTS + 3)
    assert installed["stop_reason"] == "completed" and not installed["dead_robots"], installed
    bag = installed["bag"]
    assert bag["closed"] and bag["dropped"] == {} and bag["type_hash_mismatch"] == {} and bag["missing_topics"] == []
    for name, exe in installed["executables"].items():
        kind = "robot" if name.startswith("robot_") else name
        package, executable = ROS_EXECUTABLES[kind]
        assert exe == str(prefix / package / "lib" / package / executable), (name, exe)

    in_repo = _launch(tmp_path / "in_repo", dict(os.environ), [])
    assert set(in_repo["executables"].values()) >= {"python -m robot_node.node", "python -m world_sim.node"}
    rows = _rows(tmp_path / "installed")
    assert len(rows) == STEPS + 1
    _same_episode(rows, _rows(tmp_path / "in_repo"))
    moved = sum(a != b for a, b in zip(rows[0]["positions_m"], rows[-1]["positions_m"]))
    assert moved > 0, "the robots never moved: the comparison would prove nothing"


def test_ros_prefix_is_checked_before_anything_starts(tmp_path, small_config, monkeypatch):
    from scripts.swarm.spec import LaunchError, resolve
    spec = LaunchSpec(2, 3, "dcvt", "fair", str(tmp_path / "out"), config=str(small_config), spawn="exec",
                      ros_prefix=str(tmp_path / "nowhere"))
    with pytest.raises(LaunchError, match="--ros-prefix: .* is not a colcon install"):
        resolve(spec)
    with pytest.raises(LaunchError, match="--ros-prefix: needs --spawn exec"):
        resolve(spec.replace(spawn="fork"))
    fake = tmp_path / "install"
    fake.mkdir()
    (fake / "setup.bash").write_text("")
    with pytest.raises(LaunchError, match="no executable world_sim of package world_sim"):
        resolve(spec.replace(ros_prefix=str(fake)))
    for package, exe in ROS_EXECUTABLES.values():
        path = fake / package / "lib" / package / exe
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("#!/bin/sh\n")
        path.chmod(0o755)
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(fake / "world_sim"))
    with pytest.raises(LaunchError, match="dual_coordinator' is not on AMENT_PREFIX_PATH: source .*setup.bash"):
        resolve(spec.replace(ros_prefix=str(fake)))
    assert not (tmp_path / "out").exists()
    packages = ("world_sim", "dual_coordinator", "robot_node")
    monkeypatch.setenv("AMENT_PREFIX_PATH", os.pathsep.join(str(fake / p) for p in packages))
    r = resolve(spec.replace(ros_prefix=str(fake)))
    lib = {p: fake / p / "lib" / p for p in packages}
    assert {p.name: p.command("py")[0] for p in r.processes} == {
        "world_sim": str(lib["world_sim"] / "world_sim"), "recorder": str(lib["world_sim"] / "recorder"),
        "dual_coordinator": str(lib["dual_coordinator"] / "dual_coordinator"),
        "robot_0": str(lib["robot_node"] / "robot_node"), "robot_1": str(lib["robot_node"] / "robot_node")}
