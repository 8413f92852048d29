"""The launcher's own cases of issue 14 (scripts/launch_swarm.py, scripts/swarm/, the recorder).

- 1: a second launch in a domain that a run uses is refused (its launch lock; a domain holding a
  coverage node, by the graph check), the running run goes on with its own data, and a foreign
  publisher that appears mid-run is reported by name while its messages are dropped by run id;
- 3, 5: the recorder drops an empty or NaN costs message and malformed dual weights (counted), so
  every CSV row has the header's columns;
- 6, 8, 9: a bad option, file or model is refused with one line before any process starts or the
  run folder is touched; a non-empty --out needs --overwrite;
- 10: SIGKILL of the launcher leaves no process, a truthful summary and no unmapped shared memory;
- 11: clean-up removes only new segments that no live process maps.
"""
import json
import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.stack_helpers import REPO, _alive, _launch, _leaked_shm, _reap, _shm
from scripts import launch_swarm, ros_env
from scripts.swarm.spec import LaunchSpec, resolve
from scripts.swarm import domain, shm, supervisor
from world_sim.config import load_config

BASE = ["--robots", "4", "--steps", "5", "--controller", "dcvt", "--formulation", "fair", "--no-progress"]
PREVIOUS = {"config.toml": "[episode]\nseed = 3\n", "logs/world_sim.log": "old log\n",
            "robot_0.trace.jsonl": '{"step": 0}\n', "dual_state.json": '{"update_index": 2}\n',
            "episode.csv": "step,time_s\n0,0\n", "pids.json": '{"world_sim": 1}\n'}


def _previous_run(out: Path) -> dict:
    for name, text in PREVIOUS.items():
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text(text)
    return _files(out)


def _files(out: Path) -> dict:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


@pytest.fixture
def no_process(monkeypatch):
    """The launcher in this process, with every way to start a process or touch the folder a failure."""
    def forbidden(*a, **k):
        raise AssertionError("a process was started or the run folder touched")
    for obj, name in ((supervisor.Supervisor, "start"), (supervisor, "exec_child"), (domain, "probe"),
                      (domain, "claim"), (launch_swarm, "prepare_out"), (subprocess, "Popen")):
        monkeypatch.setattr(obj, name, forbidden)
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in handlers.items():
        signal.signal(s, h)


def _refused(argv, capsys, code=1) -> str:
    rc = launch_swarm.main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == code, err
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


@pytest.mark.parametrize("extra,words", [
    (["--step-timeout-s", "0"], ["--step-timeout-s", "> 0"]),
    (["--step-timeout-s", "nan"], ["--step-timeout-s", "nan"]),
    (["--max-rate-hz", "inf"], ["--max-rate-hz", "inf"]),
    (["--start-timeout-s", "-1"], ["--start-timeout-s", "-1"]),
    (["--steps", "5000000000"], ["--steps", "4294967295"]),
    (["--seed", str(2**64)], ["--seed", str(2**64)]),
    (["--robots", "0"], ["--robots", ">= 1"]),
    (["--packet-timeout-s", "-3"], ["--packet-timeout-s"]),
    (["--gnn-loss", "1.5"], ["--gnn-loss"]),
])
def test_case8_bad_options_are_refused_before_anything_starts(tmp_path, small_config, capsys, no_process, extra,
                                                              words):
    out = tmp_path / "run"
    before = _previous_run(out)
    err = _refused(BASE + ["--config", str(small_config), "--out", str(out), "--overwrite"] + extra, capsys)
    assert all(w in err for w in words), err
    assert _files(out) == before


def test_case9_bad_files_get_one_line_errors(tmp_path, small_config, capsys, no_process):
    binary, latin1 = tmp_path / "binary.toml", tmp_path / "latin1.toml"
    binary.write_bytes(bytes(range(256)))
    latin1.write_bytes("[episode]\n# caf\xe9\nseed = 1\n".encode("latin-1"))
    a_file = tmp_path / "file"
    a_file.write_text("x")
    out = tmp_path / "run"
    before = _previous_run(out)
    cases = [(["--config", str(binary), "--out", str(out), "--overwrite"], ["binary.toml", "binary"]),
             (["--config", str(latin1), "--out", str(out), "--overwrite"], ["latin1.toml", "UTF-8"]),
             (["--config", str(tmp_path / "none.toml"), "--out", str(out), "--overwrite"], ["does not exist"]),
             (["--config", str(small_config), "--out", str(a_file)], ["--out", "is a file"]),
             (["--config", str(small_config), "--out", str(a_file / "sub")], ["--out", "under", "which is a file"]),
             (["--config", str(small_config), "--out", "/proc/coverage_test/run"], ["--out", "not writable"])]
    for extra, words in cases:
        err = _refused(BASE + extra, capsys)
        assert all(w in err for w in words), (extra, err)
    assert _files(out) == before and a_file.read_text() == "x"


def test_case6_rejected_launch_keeps_the_previous_run(tmp_path, small_config, capsys, no_process):
    out = tmp_path / "run"
    before = _previous_run(out)
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint" * 10)
    lpac = ["--robots", "4", "--steps", "5", "--controller", "lpac", "--formulation", "fair", "--no-progress",
            "--config", str(small_config), "--out", str(out), "--overwrite"]
    assert "does not exist" in _refused(lpac + ["--model", str(tmp_path / "none.pt")], capsys)
    assert "corrupt" in _refused(lpac + ["--model", str(corrupt)], capsys)
    # a folder that holds a run is refused without --overwrite (resuming is never implicit)
    err = _refused(BASE + ["--config", str(small_config), "--out", str(out)], capsys)
    assert "--overwrite" in err
    assert _files(out) == before


def test_more_participants_than_the_profile_lets_discover_is_refused_before_anything_starts(
        tmp_path, small_config, capsys, no_process, monkeypatch):
    # the shipped profile: 160 (maxInitialPeersRange and mutation_tries + 1)
    assert ros_env.profile_participant_limit(ros_env.PROFILE_PATH) == 160
    # without mutation_tries, Fast DDS's default of 100 caps a domain at 101: what was measured
    tight = tmp_path / "tight.xml"
    text = Path(ros_env.PROFILE_PATH).read_text()
    tight.write_text(text.replace("<mutation_tries>160</mutation_tries>", ""))
    assert ros_env.profile_participant_limit(str(tight)) == 101
    bad = tmp_path / "bad.xml"
    bad.write_text(text[:200])
    out = tmp_path / "run"
    before = _previous_run(out)
    robots = ["--robots", "100", "--steps", "5", "--controller", "dcvt", "--formulation", "fair", "--no-progress",
              "--config", str(small_config), "--out", str(out), "--overwrite"]
    monkeypatch.setenv("COVERAGE_DDS_PROFILE", str(tight))
    err = _refused(robots, capsys)       # 100 robots, world_sim, the dual coordinator, the recorder
    assert "103 DDS participants" in err and "at most 101" in err, err
    monkeypatch.setenv("COVERAGE_DDS_PROFILE", str(bad))
    assert "does not parse" in _refused(robots, capsys)
    assert _files(out) == before


def test_a_run_past_one_domains_ports_claims_the_next_domain_too():
    assert list(ros_env.domains_spanned(7, 120)) == [7]          # the last user port: 7400 + 250 d + 249
    assert list(ros_env.domains_spanned(7, 121)) == [7, 8]
    assert list(ros_env.domains_spanned(7, 160)) == [7, 8]
    held = ros_env.free_domain_id()          # another run's domain
    below = int(held) - 1                    # a run there with 130 participants reaches into it
    try:
        with pytest.raises(ros_env.DomainBusy, match=f"domain {int(held)}"):
            ros_env.claim_for_launch(below, 130)
        ros_env.claim_for_launch(below, 10).release()         # within its own ports: no conflict
    finally:
        held.release()
    big = ros_env.claim_for_launch(below, 130)
    try:
        with pytest.raises(ros_env.DomainBusy):
            ros_env.claim_for_launch(below + 1, 1)            # now the big run's
    finally:
        big.release()
    ros_env.claim_for_launch(below + 1, 1).release()


def _world_info(cfg, run_id):
    from coverage_interfaces.msg import WorldInfo
    return WorldInfo(run_id=run_id, seed=1, formulation="fair", num_robots=cfg.robots.num_robots,
                     num_fields=cfg.fields.num_fields, size_m=cfg.world.size_m,
                     resolution_m_per_px=cfg.world.resolution_m_per_px, comm_radius_m=cfg.comm.comm_radius_m,
                     dt_s=cfg.dynamics.dt_s, cost_ref_m2=1.0e4)


def _costs(cfg, run_id, step, costs):
    from coverage_interfaces.msg import CoverageCosts
    n = cfg.robots.num_robots
    c = [float(x) for x in costs]
    return CoverageCosts(run_id=run_id, step=step, costs=c, max_cost=max(c) if c else 0.0, live_robots=n,
                         positions_m=[10.0 + k for k in range(2 * n)], live=list(range(n)))


def _weights(cfg, run_id, k, lambdas):
    from coverage_interfaces.msg import DualWeights
    return DualWeights(run_id=run_id, update_index=k, valid_from_step=k * cfg.dual.period_steps,
                       formulation="fair", lambdas=[float(x) for x in lambdas])


@pytest.fixture
def recorder(small_config):
    from world_sim.recorder import RecorderCore
    cfg = load_config(small_config, {"robots.num_robots": 6, "episode.num_steps": 12})
    core = RecorderCore(cfg, run_id=77)
    assert core.on_info(_world_info(cfg, 77)) is None and core.info is not None
    return cfg, core


def test_case3_empty_or_nan_costs_are_dropped_and_counted(recorder):
    cfg, core = recorder
    m = cfg.fields.num_fields
    assert core.on_weights(_weights(cfg, 77, 0, [1 / m] * m)) is None
    assert core.on_costs(_costs(cfg, 77, 0, [])).kind == "bad_costs"               # empty: crashed the recorder
    assert core.on_costs(_costs(cfg, 77, 0, [float("nan")] * m)) is None           # counted, logged once
    assert core.on_costs(_costs(cfg, 99, 0, [0.5] * m)).kind == "foreign_run"      # another run's
    assert core.rows() == []
    assert core.on_costs(_costs(cfg, 77, 0, [0.5] * m)) is None
    assert core.on_costs(_costs(cfg, 77, 0, [0.7] * m)).kind == "conflicting_duplicate"  # the first wins
    assert core.on_costs(_costs(cfg, 77, 0, [0.5] * m)) is None                     # a re-delivery is fine
    rows = core.rows()
    assert [r.step for r in rows] == [0] and np.array_equal(rows[0].costs, [0.5] * m)
    assert core.rejections.as_dict() == {"costs:bad_costs": 2, "costs:foreign_run": 1,
                                         "costs:conflicting_duplicate": 1}


def test_case5_malformed_dual_weights_never_reach_the_csv(tmp_path, recorder):
    from world_sim.run_log import RunLog
    cfg, core = recorder
    m, period = cfg.fields.num_fields, cfg.dual.period_steps
    forged = [_weights(cfg, 77, 1, [0.5] * (m - 2)), _weights(cfg, 77, 1, [float("nan")] + [0.25] * (m - 1)),
              _weights(cfg, 77, 1, [1 / m] * m)]
    forged[2].formulation = "constrained"
    log = RunLog(tmp_path / "episode.csv", m, cfg.robots.num_robots, cfg.dynamics.dt_s)
    core.on_weights(_weights(cfg, 77, 0, [1 / m] * m))
    for t in range(12):
        if t == 3:
            kinds = [core.on_weights(msg) for msg in forged]
            assert [k.kind for k in kinds if k] == ["bad_weights", "config_mismatch"]
        if t == period:
            core.on_weights(_weights(cfg, 77, 1, [0.4, 0.2, 0.2, 0.2]))
        core.on_costs(_costs(cfg, 77, t, [0.5 + 0.01 * t] * m))
        for r in core.rows():
            log.write(r.step, r.costs, r.lam, r.positions_m)
    log.close()
    header, *body = (tmp_path / "episode.csv").read_text().splitlines()
    assert len(body) == 12 and all(len(r.split(",")) == len(header.split(",")) == 23 for r in body)
    assert body[period].split(",")[7:11] == ["0.4", "0.2", "0.2", "0.2"]
    assert core.rejections.by_kind() == {"bad_weights": 2, "config_mismatch": 1}


def test_foreign_publishers_are_named_and_counted():
    from world_sim.recorder import expected_publishers, foreign_publishers
    pubs = {"/world/info": ["/world_sim", "/world_sim"], "/coverage/costs": ["/world_sim", "/bus_injector"],
            "/swarm/beacon": ["/robot_0/robot_node", "/robot_1/robot_node"]}
    assert foreign_publishers(pubs, expected_publishers(2)) == [
        {"node": "/bus_injector", "topic": "/coverage/costs", "publishers": 1, "expected": 0},
        {"node": "/world_sim", "topic": "/world/info", "publishers": 2, "expected": 1}]


def test_case11_clean_up_leaves_segments_that_a_live_process_maps(tmp_path):
    prefix = f"fastrtps_test_{secrets.token_hex(6)}"
    before = shm.snapshot(prefix)
    live, dead = f"{prefix}_live", f"{prefix}_dead"
    files = [live, dead, dead + "_el", f"sem.{dead}_mutex"]
    for name in files:
        Path("/dev/shm", name).write_bytes(b"\0" * 4096)
    helper = subprocess.Popen([sys.executable, "-c", "import mmap, sys, time\nf = open(sys.argv[1], 'r+b')\n"
                               "m = mmap.mmap(f.fileno(), 4096)\nprint('mapped', flush=True)\ntime.sleep(300)",
                               f"/dev/shm/{live}"], stdout=subprocess.PIPE, text=True)
    try:
        assert helper.stdout.readline().strip() == "mapped"
        assert shm.unmapped_new(before, prefix) == {dead}                  # shm_left counts only the dead one
        assert sorted(shm.clean(before, prefix)) == sorted([dead, dead + "_el", f"sem.{dead}_mutex"])
        assert Path("/dev/shm", live).exists() and not Path("/dev/shm", dead).exists()
    finally:
        helper.send_signal(signal.SIGTERM)
        helper.wait(timeout=30)
        for name in files:
            Path("/dev/shm", name).unlink(missing_ok=True)
    # an unmapped segment that was there before the run began is not the run's: left alone
    old = Path("/dev/shm", f"{prefix}_old")
    old.write_bytes(b"\0" * 64)
    try:
        assert shm.clean(shm.snapshot(prefix), prefix) == [] and old.exists()
    finally:
        old.unlink()


FAKE_NODE = """
import rclpy, sys
from rclpy.executors import ExternalShutdownException
from coverage_interfaces.msg import WorldInfo
from world_sim import ros_common as rc
rclpy.init()
node = rclpy.create_node("world_sim")
pub = node.create_publisher(WorldInfo, rc.WORLD_INFO, rc.qos(1, latched=True))
pub.publish(WorldInfo(run_id=12345, num_robots=4, num_fields=4, formulation="fair", size_m=256.0))
print("ready", flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
node.destroy_node()
rclpy.try_shutdown()
"""


def _fake_world_sim(env):
    p = subprocess.Popen([sys.executable, "-c", FAKE_NODE], env=env, cwd=REPO, stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready", p.poll()
    return p


def _stop(p):
    """SIGINT; SIGKILL after 30 s.  The fake has no watchdog against the known DDS teardown hang
    (docs/ros_stack.md): killed, it would leave the segments it maps, so those (and only those: a leak
    of the run under test still shows) are removed."""
    from scripts.swarm import shm
    from tests.test_loopback_sockets import mapped_shm_files
    mine = {os.path.basename(f) for f in mapped_shm_files(p.pid)}
    p.send_signal(signal.SIGINT)
    try:
        p.wait(timeout=30)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        shm.remove(mine)


def _wait_rows(out: Path, proc, rows: int, timeout_s: float = 120.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        if (out / "episode.csv").exists() and len((out / "episode.csv").read_text().splitlines()) > rows:
            return
        time.sleep(0.1)
    raise AssertionError(f"no {rows} rows: {proc.poll()} {proc.communicate()[1][-3000:] if proc.poll() else ''}")


@pytest.mark.ros
def test_case1_second_launch_in_a_used_domain_is_refused_and_the_run_keeps_its_own_data(tmp_path, small_config,
                                                                                       claimed_domain):
    from robot_node.registry import make_controller
    from dual_coordinator.episode import Episode, EpisodeSetup
    shm_before = _shm()
    a, b = tmp_path / "A", tmp_path / "B"
    env = ros_env.ros_environment(claimed_domain)           # as `export ROS_DOMAIN_ID=<d>` would give both
    proc, _ = _launch(a, small_config, "dcvt", 80, background=True, robots=4, domain=claimed_domain,
                      extra=["--max-rate-hz", "10"])
    fake = None
    try:
        _wait_rows(a, proc, 3)
        r = subprocess.run(launch_swarm.LaunchSpec(4, 80, "dcvt", "fair", str(b), config=str(small_config), seed=5,
                                                   no_progress=True).command(),
                           env=env, cwd=REPO, capture_output=True, text=True, timeout=120)
        assert r.returncode == 1 and "in use by another launcher" in r.stderr, r.stderr
        assert not b.exists()
        fake = _fake_world_sim(env)                          # an intruder mid-run: reported, its data dropped
        stdout, err = proc.communicate(timeout=240)
    finally:
        if fake is not None:
            _stop(fake)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    summary = json.loads((a / "launch_summary.json").read_text())
    assert summary["stop_reason"] == "completed"
    assert {"node": "/world_sim", "topic": "/world/info", "publishers": 2, "expected": 1} in \
        summary["foreign_publishers"], summary["foreign_publishers"]
    assert summary["recorder"]["bad_input"].get("world_info:foreign_run", 0) >= 1, summary["recorder"]
    rows = [json.loads(x) for x in (a / "episode_exact.jsonl").read_text().splitlines()]
    assert {r["run_id"] for r in rows} == {summary["run_id"]} and len(rows) == 81
    cfg = load_config(a / "config.toml")
    records = Episode(EpisodeSetup.make(cfg), make_controller("dcvt", cfg)).run()
    np.testing.assert_array_equal(np.array([r["positions_m"] for r in rows]).reshape(81, 4, 2),
                                  np.stack([r.positions_m for r in records]))
    assert _leaked_shm(shm_before) == set()


@pytest.mark.ros
def test_case1_domain_with_a_coverage_node_is_refused_by_the_graph_check(tmp_path, small_config, claimed_domain):
    """No launcher holds the domain, but a world_sim (started by hand) is on it."""
    shm_before = _shm()
    env = ros_env.ros_environment(claimed_domain)
    fake = _fake_world_sim(env)
    try:
        out = tmp_path / "run"
        r = subprocess.run(launch_swarm.LaunchSpec(4, 5, "dcvt", "fair", str(out), config=str(small_config),
                                                   no_progress=True).command(),
                           env=env, cwd=REPO, capture_output=True, text=True, timeout=120)
    finally:
        _stop(fake)
    assert r.returncode == 1 and "already has the coverage nodes /world_sim" in r.stderr, r.stderr
    assert not out.exists()
    assert _leaked_shm(shm_before) == set()


@pytest.mark.ros
def test_case10_sigkill_of_the_launcher_leaves_a_truthful_summary_and_no_shm(tmp_path, small_config):
    shm_before = _shm()
    out = tmp_path / "killed"
    proc, claim = _launch(out, small_config, "dcvt", 400, background=True, robots=4, extra=["--max-rate-hz", "20"])
    try:
        _wait_rows(out, proc, 6)
        proc.kill()                                          # SIGKILL: no teardown of its own
        proc.wait()
        pids = json.loads((out / "pids.json").read_text())
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and any(_alive(p) for p in pids.values()):
            time.sleep(0.2)
    finally:
        _reap(proc, claim, 10)
    assert not [n for n, p in pids.items() if _alive(p)], pids
    summary = json.loads((out / "launch_summary.json").read_text())
    csv_rows = len((out / "episode.csv").read_text().splitlines()) - 1
    exact_rows = [json.loads(x) for x in (out / "episode_exact.jsonl").read_text().splitlines()]
    assert 6 <= summary["rows_written"] == csv_rows == len(exact_rows) < 401, \
        (summary["rows_written"], csv_rows, len(exact_rows), summary["stop_reason"])
    assert summary["last_step"] == exact_rows[-1]["step"] == csv_rows - 1
    assert summary["stop_reason"].startswith("launcher gone"), summary["stop_reason"]
    assert _leaked_shm(shm_before) == set(), "the killed launcher's run left shared memory unmapped"


def test_launch_spec_round_trips_and_builds_each_nodes_params_once(tmp_path, small_config):
    from scripts.swarm.spec import LaunchSpec, resolve
    spec = LaunchSpec(3, 7, "dcvt", "fair", str(tmp_path / "run"), config=str(small_config), seed=4,
                      step_timeout_s=8.0, dual_wait_s=1.5, external="2", realtime=True, no_progress=True)
    assert LaunchSpec.from_argv(spec.argv()) == spec
    r = resolve(spec)
    rt = r.cfg.runtime
    assert not tmp_path.joinpath("run").exists()                       # resolving touches nothing
    assert (rt.step_timeout_s, rt.round_timeout_s, rt.packet_timeout_s, rt.dual_wait_s) == (8.0, 2.0, 2.0, 1.5)
    assert (r.cfg.episode.seed, rt.lockstep, rt.external_robots) == (4, False, (2,)) and rt.run_id % 2 == 1
    assert resolve(spec).run_id != r.run_id                            # a fresh run id per launch
    names = [p.name for p in r.processes]
    assert names == ["world_sim", "dual_coordinator", "robot_0", "robot_1", "robot_2", "standin_2", "recorder"]
    robot = r.processes[3]
    assert robot.argv == ["--config", str(r.out / "config.toml"), "--ros-args", "--params-file",
                          str(r.out / "params" / "robot_1.yaml")]
    assert robot.params["runtime.run_id"] == rt.run_id and robot.params["robot_id"] == 1
    assert {k: robot.params[k] for k in ("controller", "model_path", "run_dir", "trace_inputs")} == \
        {"controller": "dcvt", "model_path": "", "run_dir": str(r.out), "trace_inputs": False}
    assert r.processes[1].params["state_file"] == str(r.out / "dual_state.json")


def test_simple_discovery_past_a_hundred_participants_warns_and_the_server_does_not(tmp_path, small_config, capsys):
    env = launch_swarm.environment()
    for discovery, robots, warned in (("simple", 100, True), ("simple", 90, False), ("server", 100, False)):
        spec = LaunchSpec(robots, 5, "dcvt", "fair", str(tmp_path / f"out_{discovery}_{robots}"),
                          config=str(small_config), discovery=discovery)
        launch_swarm.check_participants(resolve(spec), env)
        err = capsys.readouterr().err
        assert ("participants with simple discovery" in err) == warned, (discovery, robots, err)
        assert not warned or "103 DDS participants" in err, err
        assert not (tmp_path / f"out_{discovery}_{robots}").exists()
