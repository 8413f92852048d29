"""The ROS stack in the field: faults, packet loss, bad input, the delayed GNN and the real-robot swap.

Real processes over real DDS, each run in its own domain (see tests/stack_helpers.py):
- a GNN with 10% injected packet loss finishes; rounds go on with the links that arrived;
- the delayed GNN (one packet per step) on the stack equals the in-process delayed filter (to 1e-5
  batched, bit for bit robot by robot);
- a dual_coordinator killed and restarted resumes from its last lambda: the run equals an
  uninterrupted in-process episode bit for bit;
- a robot node killed and restarted rejoins with maps rebuilt from fresh observations;
- (malformed, spoofed, out-of-range and foreign input: tests/test_bus_flood.py);
- a bad config or model fails in the launcher before any process starts;
- an external robot (a stand-in driver on /<ns>/pose and /<ns>/cmd_vel) is read, sensed and scored,
  and marked dead when its driver stops;
- no RTPS packet leaves loopback with the repo profile.
"""
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.stack_helpers import N, REPO, _check_hygiene, _launch, _leaked_shm, _reap, _shm, _traces
from scripts import ros_env
from world_sim.config import load_config

pytestmark = [pytest.mark.ros, pytest.mark.slow]     # real processes over DDS


# small_config and random_model: tests/conftest.py


def _rows(out: Path):
    return [json.loads(x) for x in (out / "episode_exact.jsonl").read_text().splitlines()]


def _wait_rows(proc, out: Path, rows: int, timeout_s: float = 120.0):
    csv = out / "episode.csv"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        if csv.exists() and len(csv.read_text().splitlines()) > rows:
            return
        time.sleep(0.05)
    raise AssertionError(f"the run did not reach {rows} rows: {proc.poll()} {proc.communicate()[1][-3000:]}")


def _finish(proc, domain, out: Path, timeout_s: float = 240.0):
    stdout, err = _reap(proc, domain, timeout_s)
    assert proc.returncode == 0, err[-3000:] + "".join(
        f"--- {p.name}\n{p.read_text()[-2500:]}" for p in sorted((out / "logs").glob("*.log")))
    return stdout, err


def _run_and_kill(out: Path, config: Path, controller: str, steps: int, extra: list, victim: str, after_rows: int,
                  robots: int = N):
    """Run the launcher; SIGKILL process ``victim`` (by its PID in pids.json) once ``after_rows`` rows exist."""
    proc, domain = _launch(out, config, controller, steps, background=True, robots=robots, extra=extra)
    try:
        _wait_rows(proc, out, after_rows)
        os.kill(json.loads((out / "pids.json").read_text())[victim], signal.SIGKILL)
    except BaseException:
        proc.kill()
        domain.release()
        raise
    return _finish(proc, domain, out)


def _in_process(cfg, controller="dcvt", model=None):
    from robot_node.registry import make_controller
    from dual_coordinator.episode import Episode, EpisodeSetup
    return Episode(EpisodeSetup.make(cfg), make_controller(controller, cfg, model)).run()


def test_gnn_with_10pct_packet_loss_finishes_with_the_links_that_arrived(tmp_path, small_config, random_model):
    steps = 8
    shm_before = _shm()
    lossless, lossy = tmp_path / "lossless", tmp_path / "lossy"
    _launch(lossless, small_config, "lpac", steps, extra=["--model", str(random_model)])
    _launch(lossy, small_config, "lpac", steps, extra=["--model", str(random_model), "--gnn-loss", "0.1",
                                                       "--loss-seed", "3", "--packet-timeout-s", "0.1"])
    _check_hygiene(lossy, shm_before)
    rows = _rows(lossy)
    assert len(rows) == steps + 1 and all(len(r["live"]) == N for r in rows)   # nobody was marked dead
    tr = _traces(lossy)
    final = {i: tr[i][steps - 1] for i in range(N)}
    injected = sum(r["dropped"].get("injected_loss", 0) for r in final.values())
    missing = sum(sum(r["missing_links"].values()) for r in final.values())
    sent = sum(len(tr[i][t]["neighbours"]) > 0 for i in range(N) for t in range(steps)) * 15
    assert injected > 0 and missing > 0, (injected, missing)
    assert 0.03 < injected / sent < 0.2, (injected, sent)        # about 10% of the packets sent
    # a lost packet is a link left out of one round, never a packet used twice or a stalled robot
    for i in range(N):
        for t in range(steps):
            r = tr[i][t]
            assert r["used_packets"] <= 15 * len(r["neighbours"])
    a = np.array([r["positions_m"] for r in _rows(lossless)])
    b = np.array([r["positions_m"] for r in rows])
    assert np.isfinite(b).all() and not np.array_equal(a, b)
    print(f"lossless final max cost {max(_rows(lossless)[-1]['costs']):.4f}, 10% loss "
          f"{max(rows[-1]['costs']):.4f}; {injected} packets lost, {missing} links left out")


def test_an_lpac_robot_killed_mid_run_costs_its_neighbours_no_step(tmp_path, small_config, random_model):
    """SIGKILL an LPAC robot while the swarm steps back to back, so most likely inside its GNN rounds:
    its neighbours leave it out of the step after runtime.gnn_silent_rounds missed rounds, and only it is
    marked dead. Waiting one packet timeout per round instead outlasted the step timeout, and a neighbour
    was marked dead with it (seen here; a kill between two steps costs one beacon timeout, and passes
    either way)."""
    out = tmp_path / "killed_lpac"
    steps = 400
    _run_and_kill(out, small_config, "lpac", steps, ["--model", str(random_model)], "robot_2", 8)
    world = json.loads((out / "world_sim_summary.json").read_text())
    assert list(world["dead"]) == ["2"], world["dead"]
    rows = _rows(out)
    assert len(rows) == steps + 1 and all(r["live"] == [0, 1, 3, 4, 5] for r in rows[world["dead"]["2"] + 1:])


def test_delayed_gnn_on_the_stack_equals_the_in_process_delayed_filter(tmp_path, small_config, random_model):
    from robot_node.lpac import LpacPolicy
    from robot_node.perception import num_channels
    from world_sim.world import comm_adjacency
    steps = 10
    shm_before = _shm()
    out = tmp_path / "delayed"
    _launch(out, small_config, "lpac", steps, extra=["--model", str(random_model), "--gnn", "delayed",
                                                     "--trace-inputs"])
    _check_hygiene(out, shm_before)
    cfg = load_config(out / "config.toml")
    policy = LpacPolicy.load(random_model, cfg)
    tr = _traces(out)
    previous, edges = None, 0
    px = cfg.sensing.cnn_map_px
    for t in range(steps):
        recs = [tr[i][t] for i in range(N)]
        pos = np.array([r["pos"] for r in recs])
        adj = comm_adjacency(pos, cfg.comm.comm_radius_m)
        edges += int(adj.sum())
        inputs = np.array([r["input"] for r in recs], np.float32).reshape(N, num_channels(cfg), px, px)
        batched, previous = policy.act_delayed(inputs, adj, previous)
        np.testing.assert_allclose(np.array([r["action"] for r in recs]), batched, atol=1e-5, rtol=0,
                                   err_msg=f"step {t}")
        for i, r in enumerate(recs):
            assert r["used_packets"] == len(r["neighbours"]), (t, i)      # one packet per neighbour per step
    assert edges > 0
    from scripts.swarm.exact import episode_difference            # robot by robot in process: bit for bit
    assert episode_difference(out, "lpac", random_model) is None


def test_delayed_gnn_in_real_time_keeps_the_control_rate(tmp_path, small_config, random_model):
    """Real time (world_sim at a fixed rate, robots on the newest state): with the delayed GNN a step is
    two network rounds, so the robots answer (nearly) every step and move."""
    steps = 15
    shm_before = _shm()
    out = tmp_path / "realtime_delayed"
    _launch(out, small_config, "lpac", steps, extra=["--model", str(random_model), "--gnn", "delayed", "--realtime",
                                                     "--rate-hz", "4"])
    summary = _check_hygiene(out, shm_before)
    # world_sim's own step times: the launcher's rows wait for their dual weights and can bunch up
    world = json.loads((out / "world_sim_summary.json").read_text())
    assert not summary["lockstep"] and summary["steps_per_s"] == world["steps_per_s"]
    assert 2.5 < world["steps_per_s"] < 5.5, world
    tr = _traces(out)
    acted = [len(tr[i]) for i in range(N)]
    assert min(acted) >= steps - 3, acted                     # a step is dropped only when the world moved on
    pos = np.array([r["positions_m"] for r in _rows(out)])
    assert np.abs(pos[-1] - pos[0]).max() > 1.0


def test_dual_coordinator_restart_resumes_from_its_last_lambda(tmp_path, small_config):
    """SIGKILL the coordinator after its first update; the launcher restarts it; it re-publishes its
    last update and continues from the cost history.  Robots wait for the due update, so the run is
    still bit-exact with an uninterrupted in-process episode."""
    steps = 30
    shm_before = _shm()
    out = tmp_path / "dual_restart"
    # paced at 10 Hz (3 s) so the kill lands mid-run however fast the machine (uncapped, 30 steps take < 1 s)
    _run_and_kill(out, small_config, "dcvt", steps, ["--respawn", "--dual-wait-s", "120", "--max-rate-hz", "10"],
                  "dual_coordinator", 12)
    summary = _check_hygiene(out, shm_before, processes=N + 3, sigkilled=["dual_coordinator#0"])
    assert list(summary["respawned"]) == ["dual_coordinator"], summary["respawned"]
    restart_log = (out / "logs" / "dual_coordinator.restart1.log").read_text()
    m = re.search(r"resuming from update (\d+) \(valid from step (\d+)\)", restart_log)
    assert m and int(m.group(1)) >= 1, restart_log[-2000:]
    cfg = load_config(out / "config.toml")
    ref = _in_process(cfg)
    rows = _rows(out)
    np.testing.assert_array_equal(np.array([r["lambda"] for r in rows]), np.stack([r.lam for r in ref]))
    np.testing.assert_array_equal(np.array([r["positions_m"] for r in rows]).reshape(steps + 1, N, 2),
                                  np.stack([r.positions_m for r in ref]))
    assert not np.array_equal(ref[19].lam, ref[20].lam)        # an update came from the restarted one


@pytest.mark.parametrize("step_timeout_s,steps,max_rate_hz", [("20", 60, 10.0), ("1", 200, 10.0)],
                         ids=["in_time", "marked_dead_first"])
def test_restarted_robot_rejoins_with_fresh_maps(tmp_path, small_config, step_timeout_s, steps, max_rate_hz):
    shm_before = _shm()
    out = tmp_path / "robot_restart"
    # world_sim waits up to 20 s for the step's command: time for the restarted process (a fresh
    # interpreter) to come up and answer the step, so the episode goes on with all six.  (If it takes
    # longer, world_sim marks it dead and takes it back once it reports ready: checked below.)
    # With a 1 s timeout it is marked dead first and taken back once it reports ready.  Its fresh
    # interpreter needs 3-9 s to come up; the cap paces the other five (20 s), so however fast the
    # machine, the episode cannot end before it is back.  The cap also paces the in-time run (6 s):
    # uncapped, 40 steps took 1.2 s and the kill landed after the victim's last step.
    cap = ["--max-rate-hz", str(max_rate_hz)] if max_rate_hz else []
    _run_and_kill(out, small_config, "dcvt", steps, ["--respawn", "--step-timeout-s", step_timeout_s, *cap],
                  "robot_2", 8)
    summary = _check_hygiene(out, shm_before, processes=N + 3, sigkilled=["robot_2#0"])
    assert list(summary["respawned"]) == ["robot_2"]
    rows = _rows(out)
    assert len(rows) == steps + 1 and rows[-1]["live"] == list(range(N))      # back in the swarm
    log = (out / "logs" / "robot_2.restart1.log").read_text()
    joined = int(re.search(r"joining the episode at step (\d+)", log).group(1))
    recs = [json.loads(x) for x in (out / "robot_2.trace.jsonl").read_text().splitlines()]
    before = [r for r in recs if not r.get("final") and r["step"] < joined]
    after = [r for r in recs if not r.get("final") and r["step"] >= joined]
    assert before and after and after[-1]["step"] == steps - 1
    # its maps start again from one fresh observation, then grow
    assert after[0]["map_seen_px"] < before[-1]["map_seen_px"]
    assert after[-1]["map_seen_px"] > after[0]["map_seen_px"]
    pos = np.array([r["positions_m"] for r in rows]).reshape(-1, N, 2)
    assert np.abs(pos[-1, 2] - pos[joined, 2]).max() > 1.0                     # it moves again
    world = json.loads((out / "world_sim_summary.json").read_text())
    if max_rate_hz:                              # the cap holds: never faster than it
        assert world["steps_per_s"] <= max_rate_hz * 1.02 and world["step_wall_min_s"] >= 0.99 / max_rate_hz, world
    if step_timeout_s == "1":
        assert "2" in world["dead"], world
    if "2" in world["dead"]:                     # marked dead before it came back: revived later
        # ("dead" holds the last time: a rejoined robot's slow first step may see it marked dead again)
        assert world["revived"]["2"][-1] > world["dead"]["2"]
        assert all(2 in r["live"] for r in rows[world["revived"]["2"][-1]:])


def test_bad_config_or_model_fails_before_any_process_starts(tmp_path, small_config):
    bad_cfg = tmp_path / "bad.toml"
    bad_cfg.write_text(small_config.read_text().replace("comm_radius_m = 96.0", "comm_radius_m = -5.0"))
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint" * 10)
    cases = [(["--controller", "dcvt", "--config", str(bad_cfg)], ["comm.comm_radius_m", "-5.0"]),
             (["--controller", "lpac", "--config", str(small_config), "--model", str(tmp_path / "none.pt")],
              ["none.pt", "does not exist"]),
             (["--controller", "lpac", "--config", str(small_config), "--model", str(corrupt)],
              ["corrupt.pt", "corrupt"]),
             (["--controller", "dcvt", "--config", str(small_config), "--external", "9"], ["--external", "[9]"]),
             (["--controller", "dcvt", "--config", str(small_config), "--max-rate-hz", "-2"],
              ["--max-rate-hz", "-2.0"])]
    for k, (extra, words) in enumerate(cases):
        out = tmp_path / f"x{k}"
        r = subprocess.run([sys.executable, str(REPO / "scripts" / "launch_swarm.py"), "--robots", "3", "--steps",
                            "2", "--formulation", "fair", "--out", str(out), *extra],
                           env=dict(os.environ, ROS_DOMAIN_ID="0"), cwd=REPO, capture_output=True, text=True,
                           timeout=120)
        assert r.returncode == 1 and all(w in r.stderr for w in words), (extra, r.stderr)
        assert not (out / "pids.json").exists()
    # a robot node started by hand (as on a real robot) with a missing model: a clear error at start
    cfg_path = tmp_path / "run.toml"
    from world_sim.config import dump_toml
    cfg_path.write_text(dump_toml(load_config(small_config, {"robots.num_robots": 3})))
    domain = ros_env.free_domain_id()
    shm_before = _shm()
    try:
        r = subprocess.run([sys.executable, "-m", "robot_node.node", "--config", str(cfg_path), "--ros-args",
                            "-p", "robot_id:=0", "-p", "controller:=lpac", "-p",
                            f"model_path:={tmp_path / 'none.pt'}"],
                           env=ros_env.ros_environment(domain), cwd=REPO, capture_output=True, text=True, timeout=120)
    finally:
        domain.release()
    assert r.returncode == 1 and "none.pt' does not exist" in r.stdout + r.stderr, r.stdout + r.stderr
    # its constructor failed after its DDS participant existed: the participant is destroyed all the same
    assert _leaked_shm(shm_before) == set(), "a node that failed to start left Fast DDS shared memory"


def test_external_robot_is_read_sensed_scored_and_dropped_when_its_driver_stops(tmp_path, small_config):
    """Robot 1 is "real": world_sim does not integrate it but reads the pose its (stand-in) driver
    publishes on /robot_1/pose, in real time; killing the driver gets it marked dead."""
    steps = 30
    shm_before = _shm()
    out = tmp_path / "external"
    _run_and_kill(out, small_config, "dcvt", steps, ["--realtime", "--rate-hz", "5", "--external", "1",
                                                     "--standin-noise-m", "0.05", "--standin-latency-s", "0.05",
                                                     "--external-timeout-s", "1.0"], "standin_1", 12, robots=4)
    summary = _check_hygiene(out, shm_before, robots=4, processes=7, sigkilled=["standin_1"])
    assert summary["external"] == [1] and summary["dead_robots"] == ["standin_1"]
    world = json.loads((out / "world_sim_summary.json").read_text())
    assert world["external"] == [1] and list(world["dead"]) == ["1"], world
    died = world["dead"]["1"]
    rows = _rows(out)
    pos = np.array([r["positions_m"] for r in rows]).reshape(-1, 4, 2)
    live = [r["live"] for r in rows]
    assert all(1 in lv for lv in live[:died + 1]) and all(1 not in lv for lv in live[died + 2:])
    moved = np.sqrt(((pos[died] - pos[0]) ** 2).sum(-1))
    assert moved[1] > 1.0 and (moved[[0, 2, 3]] > 1.0).all()        # the real robot moved on its commands
    # its pose is its driver's (noisy, its own clock), not world_sim's integration on the dt grid
    step = np.sqrt((np.diff(pos[:died, 1], axis=0) ** 2).sum(-1))
    assert not np.allclose(step, np.round(step / 0.5) * 0.5)
    standin_log = (out / "logs" / "standin_1.log").read_text()
    assert "stand-in robot 1" in standin_log
    tr = [json.loads(x) for x in (out / "robot_1.trace.jsonl").read_text().splitlines()]
    assert len([r for r in tr if not r.get("final")]) >= 5                    # its robot node acted


def test_no_rtps_packet_leaves_loopback(tmp_path, small_config):
    """A raw capture on every non-loopback interface during a run sees no DDS packet, while the same
    capture on loopback sees the run's traffic (the capture works)."""
    from scripts.capture_rtps import RtpsCapture, interfaces
    others = interfaces()
    try:
        cap = RtpsCapture(others + ["lo"]).start()
    except PermissionError:
        pytest.skip("raw packet capture needs CAP_NET_RAW")
    try:
        out = tmp_path / "capture"
        _launch(out, small_config, "dcvt", 10, robots=3)
    finally:
        counts = cap.stop()
    assert counts["lo"] > 100, counts
    assert all(counts[i] == 0 for i in others), counts
