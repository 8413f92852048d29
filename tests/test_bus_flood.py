"""The bus is untrusted input: a hostile participant on a running swarm's domain, over real processes.

tests/bus_injector.py learns the run id and the step from the bus, as any participant can, and
publishes well-formed messages of every type whose values are invalid (NaN, inf, empty, huge, out of
range, wrong sender, past or far-future step) or whose run id is another run's.  Each run completes,
its recorded episode equals the uninjected run bit for bit, and every consumer counts what it dropped.
The one-shot modes are the issue's cases 2, 3, 4, 5 and 7 as they were found on the old main.
"""
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.stack_helpers import N, REPO, _check_hygiene, _launch, _reap, _shm, _traces
from scripts import ros_env
from world_sim.config import load_config

pytestmark = pytest.mark.ros


def _rows(out: Path):
    return [json.loads(x) for x in (out / "episode_exact.jsonl").read_text().splitlines()]


def _in_process_rows(cfg):
    from robot_node.registry import make_controller
    from dual_coordinator.episode import Episode, EpisodeSetup
    recs = Episode(EpisodeSetup.make(cfg), make_controller("dcvt", cfg, None)).run()
    return [{"costs": r.costs.tolist(), "lambda": r.lam.tolist(), "positions_m": r.positions_m.ravel().tolist()}
            for r in recs]


def _same_episode(rows, reference):
    assert len(rows) == len(reference), (len(rows), len(reference))
    for t, (a, b) in enumerate(zip(rows, reference)):
        for key in ("costs", "lambda", "positions_m"):
            assert a[key] == b[key], f"step {t} {key}: {a[key]} != {b[key]}"


def _start_injector(domain, robots, inj_args):
    inj = subprocess.Popen([sys.executable, str(REPO / "tests" / "bus_injector.py"), "--robots", str(robots),
                            *inj_args], env=ros_env.ros_environment(domain), cwd=REPO, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    assert inj.stdout.readline().strip() == "injector: ready", inj.poll()
    return inj


def _wait_for(path: Path, proc, timeout_s: float = 120.0):
    """Until the launcher has passed its domain check and started the nodes (it writes pids.json)."""
    deadline = time.monotonic() + timeout_s
    while not path.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)


def _with_injector(out, config, controller, steps, inj_args, extra=(), robots=N, during=None):
    """Launch in a fresh domain; once the nodes are starting (the launcher refuses a domain that
    already has foreign nodes), start the injector there.  Returns the injector's output."""
    domain = ros_env.free_domain_id()
    inj = None
    try:
        proc, _ = _launch(out, config, controller, steps, background=True, domain=domain, robots=robots,
                          extra=list(extra))
        _wait_for(out / "pids.json", proc)
        inj = _start_injector(domain, robots, inj_args)
        if during is not None:
            during(proc, out)
        stdout, err = _reap(proc, domain, 400)
        assert proc.returncode == 0, err[-3000:] + "".join(
            f"--- {p.name}\n{p.read_text()[-2500:]}" for p in sorted((out / "logs").glob("*.log")))
    finally:
        inj_out = ""
        if inj is not None:
            if inj.poll() is None:
                inj.send_signal(signal.SIGTERM)
            inj_out = inj.communicate(timeout=30)[0]
        domain.release()
    assert inj is not None and inj.returncode == 0, inj_out
    assert "injected:" in inj_out, inj_out
    return inj_out


def _kinds(counts: dict) -> dict:
    out = {}
    for key, n in counts.items():
        kind = key.rsplit(":", 1)[1]
        out[kind] = out.get(kind, 0) + n
    return out


def _robot_rejections(out: Path, robots=N) -> dict:
    total = {}
    for i in range(robots):
        lines = [json.loads(x) for x in (out / f"robot_{i}.trace.jsonl").read_text().splitlines()]
        last = [r for r in lines if "bad_input" in r][-1]
        for k, v in last["bad_input"].items():
            total[k] = total.get(k, 0) + v
    return total


def _summary(out: Path, name: str) -> dict:
    return json.loads((out / name).read_text())


def test_flood_of_invalid_messages_changes_nothing_and_every_rejection_is_counted(tmp_path, small_config,
                                                                                  random_model):
    steps = 16
    cfg = load_config(small_config, {"robots.num_robots": N, "episode.num_steps": steps})
    shm_before = _shm()
    clean, flooded = tmp_path / "clean", tmp_path / "flooded"
    _launch(clean, small_config, "lpac", steps, extra=["--model", str(random_model)])
    _with_injector(flooded, small_config, "lpac", steps,
                   ["--mode", "flood", "--features", str(cfg.model.cnn_feature_dim)],
                   extra=["--model", str(random_model), "--max-rate-hz", "1.5"])     # paced: the flood lasts
    summary = _check_hygiene(flooded, shm_before)
    assert summary["stop_reason"] == "completed"
    _same_episode(_rows(flooded), _rows(clean))

    robots = _kinds(_robot_rejections(flooded))
    for kind in ("foreign_run", "config_mismatch", "step_out_of_range", "bad_live_set", "wrong_length",
                 "non_finite", "spoofed_sender", "unknown_sender", "outside_world", "bad_round", "wrong_size",
                 "off_grid_stamp", "bad_weights", "bad_schedule", "bad_cells"):
        assert robots.get(kind, 0) > 0, (kind, robots)
    world = _kinds(_summary(flooded, "world_sim_summary.json")["bad_input"])
    for kind in ("foreign_run", "unknown_sender", "spoofed_sender", "bad_status", "non_finite_velocity",
                 "off_grid_stamp", "step_out_of_range"):
        assert world.get(kind, 0) > 0, (kind, world)
    dual = _kinds(_summary(flooded, "dual_summary.json")["bad_input"])
    for kind in ("foreign_run", "config_mismatch", "bad_costs"):
        assert dual.get(kind, 0) > 0, (kind, dual)
    recorder = _kinds(summary["recorder"]["bad_input"])
    for kind in ("foreign_run", "config_mismatch", "bad_costs", "bad_weights", "bad_schedule"):
        assert recorder.get(kind, 0) > 0, (kind, recorder)
    # the injector is reported by name, and did not stop the run
    assert any("bus_injector" in p["node"] for p in summary["foreign_publishers"]), summary["foreign_publishers"]
    # logged once per source and kind, however many arrived
    for i in range(N):
        log = (flooded / "logs" / f"robot_{i}.log").read_text()
        lines = [json.loads(x) for x in (flooded / f"robot_{i}.trace.jsonl").read_text().splitlines()]
        for key in [r for r in lines if "bad_input" in r][-1]["bad_input"]:
            src, kind = key.rsplit(":", 1)
            assert log.count(f"dropped {kind} input from {src}:") == 1, (i, key)


@pytest.mark.parametrize("mode,at_step", [("forged-info", 20), ("bad-costs", 5), ("bad-weights", 3)])
def test_one_forged_message_is_dropped_and_the_run_equals_the_in_process_episode(tmp_path, small_config, mode,
                                                                                 at_step):
    """Cases 2, 3 and 5: a WorldInfo with num_robots = N+1 at step 20 used to kill every robot; a NaN or
    empty CoverageCosts killed the dual coordinator and the recorder; a malformed DualWeights reached
    the CSV with the wrong number of columns."""
    steps = 30
    cfg = load_config(small_config, {"robots.num_robots": N, "episode.num_steps": steps})
    out = tmp_path / mode
    _with_injector(out, small_config, "dcvt", steps, ["--mode", mode, "--at-step", str(at_step)],
                   extra=["--max-rate-hz", "8"])
    summary = _summary(out, "launch_summary.json")
    assert summary["stop_reason"] == "completed" and not summary["dead_robots"], summary
    _same_episode(_rows(out), _in_process_rows(cfg))
    header, *body = (out / "episode.csv").read_text().splitlines()
    assert all(len(r.split(",")) == len(header.split(",")) for r in body)
    recorder = _kinds(summary["recorder"]["bad_input"])
    if mode == "forged-info":
        assert _kinds(_robot_rejections(out)).get("config_mismatch", 0) == N
    elif mode == "bad-costs":
        assert _kinds(_summary(out, "dual_summary.json")["bad_input"]).get("bad_costs", 0) == 2
        assert recorder.get("bad_costs", 0) == 2, recorder
    else:
        assert recorder.get("bad_weights", 0) == 1, recorder


def test_real_time_robots_survive_a_tick_from_the_far_future(tmp_path, small_config):
    """Case 4: one forged StepTick(step=1e9) froze every real-time robot for good, while the simulated
    robots drove open loop and the run still said "completed"."""
    steps = 24
    out = tmp_path / "future_tick"
    _with_injector(out, small_config, "dcvt", steps, ["--mode", "future-tick", "--at-step", "3"],
                   extra=["--realtime", "--rate-hz", "4"])
    tr = _traces(out)
    for i in range(N):
        acted = sorted(tr[i])
        assert acted[-1] >= steps - 4, (i, acted)        # still acting at the end of the episode
    assert _kinds(_robot_rejections(out)).get("step_out_of_range", 0) >= N


def test_forged_readiness_of_a_dead_robot_cannot_stall_the_swarm(tmp_path, small_config):
    """Case 7: a forged RobotStatus(ready) for a dead robot once a second revived it each time, and
    each revival cost the swarm a full step timeout."""
    steps = 40
    out = tmp_path / "revive"

    def kill_robot_2(proc, out):
        csv = out / "episode.csv"
        deadline = time.monotonic() + 200
        while not (csv.exists() and len(csv.read_text().splitlines()) > 4) and proc.poll() is None \
                and time.monotonic() < deadline:
            time.sleep(0.05)
        os.kill(json.loads((out / "pids.json").read_text())["robot_2"], signal.SIGKILL)

    _with_injector(out, small_config, "dcvt", steps, ["--mode", "revive", "--robot", "2"],
                   extra=["--step-timeout-s", "2", "--max-rate-hz", "4"], during=kill_robot_2)
    world = _summary(out, "world_sim_summary.json")
    revivals = len(world["revived"].get("2", []))
    # without a rate limit it is revived about once a step timeout for the rest of the episode
    assert revivals <= math.log2(steps) + 1, world["revived"]
    kinds = _kinds(world["bad_input"])
    assert kinds.get("revive_rate_limited", 0) + kinds.get("foreign_publisher", 0) > 0, world["bad_input"]
    rows = _rows(out)
    assert len(rows) == steps + 1 and 2 not in rows[-1]["live"]
    assert np.isfinite(np.array([r["positions_m"] for r in rows])).all()
