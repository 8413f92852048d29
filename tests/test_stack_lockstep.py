"""The ROS 2 stack end to end: real processes, real DDS, each run in its own domain.

- lockstep equivalence: a 6-robot, 30-step dcvt run with dual updates at steps 10, 20, 30 gives
  bit for bit the positions, costs and lambda of the in-process ``Episode`` from the same seed;
- decentralized GNN: every robot's LPAC action (its own perception, 5 layers x 3 hops of packets
  over topics) equals the batched ``LpacPolicy.act_batched`` on the same graph to 1e-5, and the run
  equals the in-process ``Episode`` with the network computed robot by robot bit for bit;
- in-range only: no robot holds a subscription to a peer beyond r_c + margin, every packet it used
  came from a peer within r_c, and its subscriptions follow the peers as they move;
- process hygiene: every PID gone and no /dev/shm/fastrtps_* left after a run, also after Ctrl-C;
  the launcher refuses to start without the loopback profile.
"""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tests.stack_helpers import N, REPO, SMALL, STEPS, _alive, _check_hygiene, _interrupt, _launch, _leaked_shm, _shm, _traces  # noqa: F401
from scripts import ros_env  # noqa: E402
from world_sim.config import load_config, subscription_margin_m  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]     # real processes over DDS


def _check_subscriptions(tr, positions, r_c, margin, steps):
    """Every robot, every step: neighbours = the exact in-range set, subscriptions = the peers within
    r_c + margin (never one beyond); returns the number of subscription changes after step 0."""
    from robot_node.gnn_exchange import subscription_targets
    from world_sim.world import comm_adjacency
    changes = 0
    for t in range(steps):
        pos = positions[t]
        adj = comm_adjacency(pos, r_c)
        peers = {j: pos[j] for j in range(len(pos))}
        for i in range(len(pos)):
            r = tr[i][t]
            np.testing.assert_array_equal(r["pos"], pos[i])
            assert r["neighbours"] == np.flatnonzero(adj[i]).tolist(), (t, i)
            assert set(r["subs"]) == subscription_targets(i, pos[i], peers, r_c, margin), (t, i)
            dist = np.sqrt(((pos[r["subs"]] - pos[i]) ** 2).sum(-1)) if r["subs"] else np.zeros(0)
            assert (dist <= r_c + margin).all() and r["max_sub_dist"] <= r_c + margin, (t, i, dist)
            if t > 0:                       # step 0 creates the first subscriptions
                changes += len(r["sub_created"]) + len(r["sub_dropped"])
    return changes


@pytest.fixture(scope="module")
def small_config(tmp_path_factory):
    d = tmp_path_factory.mktemp("stack")
    path = d / "small.toml"
    path.write_text(SMALL.format(seed=1))   # seed 1: pairs cross r_c + margin during the runs
    return path


def test_lockstep_dcvt_equals_in_process_episode(tmp_path, small_config):
    from robot_node.registry import make_controller
    from dual_coordinator.episode import Episode, EpisodeSetup
    shm_before = _shm()
    out = tmp_path / "dcvt"
    _launch(out, small_config, "dcvt", STEPS)
    summary = _check_hygiene(out, shm_before)
    assert summary["dead_robots"] == [] and summary["lockstep"]

    cfg = load_config(out / "config.toml")
    assert (cfg.robots.num_robots, cfg.episode.num_steps, cfg.dual.period_steps) == (N, STEPS, 10)
    records = Episode(EpisodeSetup.make(cfg), make_controller("dcvt", cfg)).run()
    rows = [json.loads(x) for x in (out / "episode_exact.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(STEPS + 1))
    ros_pos = np.array([r["positions_m"] for r in rows]).reshape(STEPS + 1, N, 2)
    ros_cost = np.array([r["costs"] for r in rows])
    ros_lam = np.array([r["lambda"] for r in rows])
    ref_pos = np.stack([r.positions_m for r in records])
    ref_cost = np.stack([r.costs for r in records])
    ref_lam = np.stack([r.lam for r in records])
    # The robots move (else equality would be trivial) and lambda changes at each dual update.
    assert np.abs(ref_pos[-1] - ref_pos[0]).max() > 5.0
    assert not np.array_equal(ref_lam[9], ref_lam[10]) and not np.array_equal(ref_lam[19], ref_lam[20])
    assert np.array_equal(ref_lam[10], ref_lam[19])
    # Bit-exact: same float64 operations in the same order (see docs/ros_stack.md).
    np.testing.assert_array_equal(ros_pos, ref_pos)
    np.testing.assert_array_equal(ros_cost, ref_cost)
    np.testing.assert_array_equal(ros_lam, ref_lam)
    # Its robots kept their GNN subscriptions to the peers within r_c + margin as they moved.
    tr = _traces(out)
    margin = subscription_margin_m(cfg)
    changes = _check_subscriptions(tr, ros_pos, cfg.comm.comm_radius_m, margin, STEPS)
    assert changes > 0, "no robot moved in or out of another's range: subscription changes untested"
    # The CSV has the in-process runner's columns, and the plot exists.
    header = (out / "episode.csv").read_text().splitlines()[0].split(",")
    assert header[:2] == ["step", "time_s"] and header[-1] == f"y_{N - 1}" and "lambda_3" in header
    assert (out / "episode.png").stat().st_size > 0
    assert all((out / "logs" / f"{name}.log").exists() for name in ["world_sim", "dual_coordinator"]
               + [f"robot_{i}" for i in range(N)])


@pytest.mark.parametrize("packet_path", ["lean", "typed"])
def test_lpac_decentralized_equals_batched_and_in_range_only(tmp_path, small_config, packet_path):
    """Both packet paths (runtime.packet_path: raw CDR and the executor's spin loop, or the generated
    messages and spin_once) give the batched network's actions, to 1e-5, and the same actions."""
    import torch
    from robot_node.lpac import LpacPolicy
    from robot_node.perception import num_channels
    from world_sim.world import comm_adjacency

    cfg = load_config(small_config, {"robots.num_robots": N})
    torch.manual_seed(0)
    model = tmp_path / "random_lpac.pt"
    policy = LpacPolicy.new(cfg)
    policy.net.action_std.fill_(10.0)      # random weights, but actions that mostly saturate: robots move
    policy.save(model)
    steps = 12
    shm_before = _shm()
    out = tmp_path / "lpac"
    _launch(out, small_config, "lpac", steps, extra=["--model", str(model), "--trace-inputs",
                                                       "--packet-path", packet_path])
    assert f'packet_path = "{packet_path}"' in (out / "config.toml").read_text()
    _check_hygiene(out, shm_before)

    policy = LpacPolicy.load(model, cfg)
    tr = _traces(out)
    r_c = cfg.comm.comm_radius_m
    margin = subscription_margin_m(cfg)
    rounds = cfg.model.gnn_layers * cfg.model.gnn_hops
    positions = np.array([[tr[i][t]["pos"] for i in range(N)] for t in range(steps)])
    sub_changes = _check_subscriptions(tr, positions, r_c, margin, steps)
    edges = band = 0
    worst = 0.0
    for t in range(steps):
        recs = [tr[i][t] for i in range(N)]
        pos = positions[t]
        adj = comm_adjacency(pos, r_c)
        edges += int(adj.sum())
        px = cfg.sensing.cnn_map_px
        inputs = np.array([r["input"] for r in recs], np.float32).reshape(N, num_channels(cfg), px, px)
        batched = policy.act_batched(inputs, adj)
        ros = np.array([r["action"] for r in recs])
        worst = max(worst, float(np.abs(ros - batched).max()))
        np.testing.assert_allclose(ros, batched, atol=1e-5, rtol=0, err_msg=f"step {t}")
        for i, r in enumerate(recs):
            dist = np.sqrt(((pos[r["subs"]] - pos[i]) ** 2).sum(-1)) if r["subs"] else np.zeros(0)
            band += int(((dist > r_c) & (dist <= r_c + margin)).sum())
            # packets used this step: exactly one per neighbour and round, i.e. only from within r_c
            assert r["used_packets"] == rounds * len(r["neighbours"]), (t, i, r["used_packets"])
            # every dropped packet was counted, none of them used (counters are cumulative)
            assert set(r["dropped"]) <= {"out_of_range", "not_neighbour", "stale_step", "after_unsubscribe",
                                         "duplicate", "wrong_step"}, r["dropped"]
    assert edges > 0, "no robot had a neighbour: the GNN exchange was not exercised"
    # robots moved: world positions follow the decentralized actions
    assert np.abs(positions[-1] - positions[0]).max() > 3.0
    actions = np.array([[tr[i][t]["action"] for i in range(N)] for t in range(steps)])
    (tmp_path.parent / f"lpac_actions_{packet_path}.npy").write_bytes(actions.tobytes())
    other = tmp_path.parent / f"lpac_actions_{'typed' if packet_path == 'lean' else 'lean'}.npy"
    if other.exists():           # the second of the two parametrised runs: the paths agree bit for bit
        assert other.read_bytes() == actions.tobytes()
    # The whole run equals the in-process Episode with the network computed robot by robot (lpac_staged):
    # positions, costs and lambda bit for bit.
    from scripts.swarm.exact import episode_difference
    assert episode_difference(out, "lpac", model) is None
    print(f"max |decentralized - batched| = {worst:.2e}; {edges} directed edges; {band} subscriptions "
          f"in the margin band; {sub_changes} subscription changes after step 0 (changes: see the dcvt test)")


def test_launcher_refuses_without_profile(tmp_path, small_config):
    env = dict(os.environ, COVERAGE_DDS_PROFILE=str(tmp_path / "missing.xml"), ROS_DOMAIN_ID="77")
    r = subprocess.run([sys.executable, str(REPO / "scripts" / "launch_swarm.py"), "--robots", "2", "--steps", "2",
                        "--controller", "dcvt", "--formulation", "fair", "--out", str(tmp_path / "x"),
                        "--config", str(small_config)], env=env, cwd=REPO, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 1 and "refusing to start" in r.stderr and "missing.xml" in r.stderr, r.stderr
    assert not (tmp_path / "x" / "pids.json").exists()


def test_ctrl_c_stops_every_process(tmp_path, small_config):
    """Ctrl-C, and a second one during the teardown: every process is stopped by PID, every finished
    row is kept and the summary says why the run stopped."""
    shm_before = _shm()
    out = tmp_path / "interrupted"
    proc, domain = _launch(out, small_config, "dcvt", 100000, background=True)
    try:
        deadline = time.monotonic() + 120
        csv = out / "episode.csv"
        while time.monotonic() < deadline and proc.poll() is None:
            if csv.exists() and len(csv.read_text().splitlines()) > 5:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()
    finally:
        err = _interrupt(proc, domain, again_after_s=0.3)      # an impatient user: Ctrl-C twice
    assert proc.returncode == 130, err
    pids = json.loads((out / "pids.json").read_text())
    assert not [n for n, pid in pids.items() if _alive(pid)]
    # every finished step is kept, with a record of why the run stopped
    summary = json.loads((out / "launch_summary.json").read_text())
    assert summary["stop_reason"].startswith("interrupted"), summary["stop_reason"]
    rows = (out / "episode.csv").read_text().splitlines()
    assert summary["rows_written"] >= 5 and len(rows) - 1 == summary["rows_written"], (summary["rows_written"], len(rows))
    assert _leaked_shm(shm_before) == set()


def test_plain_twist_commands_give_the_same_run(tmp_path, small_config):
    """--cmd-vel-type twist (robots that take geometry_msgs/Twist): lockstep attributes each command to
    the open step, and the run still equals the in-process episode.  The run is also capped at 20 steps/s
    (--max-rate-hz), which paces it and changes nothing else."""
    from robot_node.registry import make_controller
    from dual_coordinator.episode import Episode, EpisodeSetup
    shm_before = _shm()
    out = tmp_path / "twist"
    _launch(out, small_config, "dcvt", 12, extra=["--cmd-vel-type", "twist", "--max-rate-hz", "20"])
    summary = _check_hygiene(out, shm_before)
    world = json.loads((out / "world_sim_summary.json").read_text())
    assert world["step_wall_min_s"] >= 0.99 / 20 and summary["steps_per_s"] <= 20 * 1.02, world
    # CPU per steady step, for every process the run started (bench_stack's CPU columns)
    cpu = summary["cpu_ms_per_step"]
    assert set(cpu) == set(json.loads((out / "pids.json").read_text())), cpu
    # /proc counts CPU in 10 ms ticks: one process's 11 steps can round to 0 (world_sim did once, after the
    # idle wake-ups went), the run's total cannot
    assert all(np.isfinite(v) and v >= 0 for v in cpu.values()) and sum(cpu.values()) > 0, cpu
    cfg = load_config(out / "config.toml")
    records = Episode(EpisodeSetup.make(cfg), make_controller("dcvt", cfg)).run()
    rows = [json.loads(x) for x in (out / "episode_exact.jsonl").read_text().splitlines()]
    np.testing.assert_array_equal(np.array([r["positions_m"] for r in rows]).reshape(13, N, 2),
                                  np.stack([r.positions_m for r in records]))


def test_realtime_mode_runs_at_its_rate(tmp_path, small_config):
    shm_before = _shm()
    out = tmp_path / "realtime"
    _launch(out, small_config, "dcvt", 8, extra=["--realtime", "--rate-hz", "5"])
    summary = _check_hygiene(out, shm_before)
    assert not summary["lockstep"]
    assert 3.0 < summary["steps_per_s"] < 7.0, summary["steps_per_s"]      # fixed rate, not as fast as possible
    rows = [json.loads(x) for x in (out / "episode_exact.jsonl").read_text().splitlines()]
    pos = np.array([r["positions_m"] for r in rows])
    assert len(rows) == 9 and np.abs(pos[-1] - pos[0]).max() > 0.5


def test_killed_robot_is_marked_dead_and_the_run_goes_on(tmp_path, small_config):
    """SIGKILL one robot mid-run: world_sim marks it dead after the step timeout, its peers stop waiting
    for it, the episode finishes scored over the live robots, and its shared memory is cleaned."""
    shm_before = _shm()
    out = tmp_path / "killed"
    steps = 150          # capped at 30 steps/s: at least 5 s, so the run cannot end before the kill lands
    proc, domain = _launch(out, small_config, "dcvt", steps, extra=["--step-timeout-s", "3", "--max-rate-hz", "30"],
                           background=True)
    try:
        csv = out / "episode.csv"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if csv.exists() and len(csv.read_text().splitlines()) > 6:
                break
            time.sleep(0.1)
        victim = json.loads((out / "pids.json").read_text())["robot_2"]
        os.kill(victim, signal.SIGKILL)
        stdout, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        domain.release()
    assert proc.returncode == 0, err + "".join(p.read_text()[-2000:] for p in (out / "logs").glob("*.log"))
    world = json.loads((out / "world_sim_summary.json").read_text())
    assert list(world["dead"]) == ["2"], world
    died_at = world["dead"]["2"]
    rows = [json.loads(x) for x in (out / "episode_exact.jsonl").read_text().splitlines()]
    assert len(rows) == steps + 1
    assert all(len(r["live"]) == N for r in rows[:died_at + 1])
    assert all(r["live"] == [0, 1, 3, 4, 5] for r in rows[died_at + 1:])
    pos = np.array([r["positions_m"] for r in rows]).reshape(-1, N, 2)
    assert (pos[died_at:, 2] == pos[died_at, 2]).all()                 # a dead robot does not move
    assert np.abs(pos[-1, 0] - pos[died_at, 0]).max() > 1.0            # the others do
    summary = json.loads((out / "launch_summary.json").read_text())
    assert summary["dead_robots"] == ["robot_2"] and summary["killed"] == []
    pids = json.loads((out / "pids.json").read_text())
    assert not [n for n, pid in pids.items() if _alive(pid)]
    assert _leaked_shm(shm_before) == set(), "the killed robot's shared memory was not cleaned"


def test_exec_spawn_one_interpreter_per_node(tmp_path, small_config):
    """--spawn exec (`python -m <package>.node` per process, as on a real robot) gives the same run."""
    from robot_node.registry import make_controller
    from dual_coordinator.episode import Episode, EpisodeSetup
    shm_before = _shm()
    out = tmp_path / "exec"
    _launch(out, small_config, "dcvt", 5, extra=["--spawn", "exec"], robots=3)
    _check_hygiene(out, shm_before, robots=3)
    cfg = load_config(out / "config.toml")
    records = Episode(EpisodeSetup.make(cfg), make_controller("dcvt", cfg)).run()
    rows = [json.loads(x) for x in (out / "episode_exact.jsonl").read_text().splitlines()]
    np.testing.assert_array_equal(np.array([r["positions_m"] for r in rows]).reshape(6, 3, 2),
                                  np.stack([r.positions_m for r in records]))
    np.testing.assert_array_equal(np.array([r["costs"] for r in rows]), np.stack([r.costs for r in records]))


def test_main_job_runs_the_stack(tmp_path):
    """`make run`'s entry point (scripts/main.py: LPAC when the model ships, else dcvt; paper config),
    shortened: it imports torch before the launcher forks the nodes, which must not hang them."""
    shm_before = _shm()
    out = tmp_path / "main"
    domain = ros_env.free_domain_id()
    try:
        r = subprocess.run([sys.executable, str(REPO / "scripts" / "main.py"), "--robots", "3", "--steps", "3",
                            "--out", str(out), "--no-progress", "--start-timeout-s", "120"],
                           env=ros_env.ros_environment(domain), cwd=REPO, capture_output=True, text=True, timeout=240)
    finally:
        domain.release()
    assert r.returncode == 0, r.stderr[-3000:]
    _check_hygiene(out, shm_before, robots=3)
    rows = (out / "episode.csv").read_text().splitlines()
    assert len(rows) == 1 + 4 and (out / "episode.png").exists()
