"""The in-process entry points end to end on a tiny world: outputs, last lines, resumption."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from world_sim.run_log import RunLog, read_run

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "data" / "tiny.toml"


def run(*args):
    out = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout.strip().splitlines()


def test_run_episode_writes_csv_and_plot(tmp_path):
    last = run("scripts/run_episode.py", "--config", str(TINY), "--controller", "dcvt", "--steps", "6",
               "--robots", "4", "--fields", "2", "--out", str(tmp_path))[-1]
    kv = dict(item.split("=", 1) for item in last.split())
    assert kv["controller"] == "dcvt" and kv["steps"] == "6"
    run_data = read_run(tmp_path / "episode.csv")
    assert len(run_data["step"]) == 7 and (tmp_path / "episode.png").stat().st_size > 0
    np.testing.assert_allclose(run_data["lambda_0"] + run_data["lambda_1"], 1.0)
    assert float(kv["final_max_cost"]) == round(run_data["max_cost"][-1], 4)


def test_evaluate_resumes_and_prints_headline(tmp_path):
    args = ["scripts/evaluate.py", "--config", str(TINY), "--envs", "2", "--robots", "4", "--fields", "2",
            "--steps", "6", "--controllers", "clairvoyant,ccvt,sfcc", "--workers", "1", "--out", str(tmp_path)]
    first = run(*args)
    assert first[-1].startswith("envs=2 formulation=fair clairvoyant_ratio=1.000")
    assert len(list((tmp_path / "results").glob("*.npz"))) == 6
    again = run(*args)
    assert "(6 resumed)" in again[-2] and again[-1].split("wall_s")[0] == first[-1].split("wall_s")[0]
    assert (tmp_path / "cost_curves.png").exists() and (tmp_path / "table.md").read_text().count("|") > 10
    constrained = run(*args[:-2], "--out", str(tmp_path / "c"), "--formulation", "constrained", "--mu", "0.5,0.9")
    assert "infeasible_fields_pct" in constrained[-1] and (tmp_path / "c" / "infeasibility.png").exists()


def test_run_log_is_readable_while_incomplete(tmp_path):
    log = RunLog(tmp_path / "r.csv", 2, 1, 0.5)
    log.write(0, [1.0, 2.0], [0.5, 0.5], [[1.0, 2.0]])
    log.write(1, [0.9, 1.5], [0.4, 0.6], [[1.5, 2.0]])
    data = read_run(tmp_path / "r.csv")            # still open: rows are flushed per step
    np.testing.assert_allclose(data["max_cost"], [2.0, 1.5])
    np.testing.assert_allclose(data["time_s"], [0.0, 0.5])
    log.close()


def test_dataset_generation_and_cpu_training_resume_and_feed_dagger(tmp_path):
    from robot_node.lpac import LpacPolicy
    from world_sim.config import load_config

    data, run_dir = tmp_path / "data", tmp_path / "run"
    gen = ["scripts/generate_dataset.py", "--config", str(TINY), "--out", str(data), "--envs", "3", "--robots", "4",
           "--fields", "1", "--gaussians", "2", "--steps", "8", "--sample-every", "4", "--late-from-step", "4",
           "--late-sample-every", "2", "--workers", "1"]
    assert run(*gen)[-1].startswith("envs_written=3 envs_skipped=0 shards=3")
    with np.load(data / "shard_00000.npz") as shard:
        assert shard["step"].tolist() == [0, 4, 6]                       # sparse, then dense from step 4
        assert shard["inputs"].shape == (3, 4, 4, 16, 16) and shard["actions"].shape == (3, 4, 2)
        assert int(shard["env_seed"]) == 1000
    assert run(*gen)[-1].startswith("envs_written=0 envs_skipped=3")    # resumes: nothing redone

    train = ["scripts/train.py", "--config", str(TINY), "--data", str(data), "--out", str(run_dir),
             "--max-minutes", "0", "--val-fraction", "0.34", "--threads", "1"]
    first = run(*train, "--epochs", "2")
    assert "epochs_done=2" in first[-1] and first[-1].startswith("best_val_loss=")
    resumed = run(*train, "--epochs", "3")
    assert any(line.startswith("resumed from") and "at epoch 2, batch 0," in line for line in resumed)
    assert len((run_dir / "loss.csv").read_text().splitlines()) == 1 + 3 and (run_dir / "loss.png").exists()

    cfg = load_config(TINY)
    policy = LpacPolicy.load(run_dir / "best.pt", cfg)                  # the checkpoint drives a DAgger round
    assert np.isfinite(policy.act_batched(np.zeros((4, 4, 16, 16), np.float32), ~np.eye(4, dtype=bool))).all()
    dagger = run(*gen[:4], str(tmp_path / "dagger"), *gen[5:], "--policy", str(run_dir / "best.pt"), "--expert-prob", "0.5")
    assert dagger[-1].startswith("envs_written=3")
    bad = subprocess.run([sys.executable, *gen, "--late-sample-every", "0"], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode != 0 and "--late-sample-every must be >= 1" in bad.stderr


def test_training_stopped_mid_epoch_resumes_as_if_never_stopped(tmp_path):
    """SIGTERM mid-epoch saves the state after the current batch (exit 143); the rerun finishes with
    the same weights, losses and best model as a run that was never stopped."""
    import os
    import signal
    import time
    import torch
    data = tmp_path / "data"
    run(*["scripts/generate_dataset.py", "--config", str(TINY), "--out", str(data), "--envs", "3", "--robots", "4",
          "--fields", "1", "--gaussians", "2", "--steps", "16", "--sample-every", "2", "--workers", "1"])
    train = ["scripts/train.py", "--config", str(TINY), "--data", str(data), "--max-minutes", "0", "--epochs", "6",
             "--batch-graphs", "1", "--val-fraction", "0.34", "--threads", "1", "--checkpoint-minutes", "0"]
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    run(*train, "--out", str(whole))
    proc = subprocess.Popen([sys.executable, *train, "--out", str(parts)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (parts / "loss.csv").exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.005)                  # loss.csv: training began (state is saved after every batch)
    time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, (out, err[-2000:])
    assert "interrupted (SIGTERM) at epoch" in out and "rerun the same command to resume" in out
    stopped = torch.load(parts / "last.pt", weights_only=False)["run"]
    assert stopped["epoch"] < 6 and not stopped["finished"]
    assert not [f for f in os.listdir(parts) if f.endswith(".partial")]
    resumed = run(*train, "--out", str(parts))
    assert any(line.startswith("resumed from") for line in resumed) and "epochs_done=6" in resumed[-1]
    a, b = (torch.load(d / "last.pt", weights_only=False) for d in (whole, parts))
    assert all(torch.equal(a["net"][k], b["net"][k]) for k in a["net"])
    assert a["rng"] == b["rng"]
    rows = [[r.split(",")[:3] for r in (d / "loss.csv").read_text().splitlines()] for d in (whole, parts)]
    assert rows[0] == rows[1] and len(rows[0]) == 7         # epoch, train and validation loss, every epoch
    best = [torch.load(d / "best.pt", weights_only=False) for d in (whole, parts)]
    assert all(torch.equal(best[0]["state_dict"][k], best[1]["state_dict"][k]) for k in best[0]["state_dict"])
    again = run(*train, "--out", str(parts))                  # a finished run trains no more
    assert "epochs_done=6" in again[-1] and not any(line.startswith("epoch=") for line in again)
    other = subprocess.run([sys.executable, *train, "--out", str(parts), "--val-fraction", "0.5"], cwd=ROOT,
                           capture_output=True, text=True, timeout=300)
    assert other.returncode != 0 and "trained on other data or another split (val_fraction differ)" in other.stderr


def test_imitation_fit_scores_a_policy_against_the_label(tmp_path):
    from robot_node.imitation import LabelledStep
    from robot_node.lpac import LpacPolicy
    from scripts.imitation_fit import step_row
    from world_sim.config import load_config

    # One step by hand: robot 0's policy action is the label, robot 1's is perpendicular at half speed.
    view = type("View", (), {"positions_m": np.array([[10.0, 10.0], [50.0, 50.0]]),
                             "adjacency": np.array([[False, True], [True, False]]),
                             "field_weights": np.array([0.7, 0.3])})()
    step = LabelledStep(step=7, view=view, expert_goals_m=np.array([[13.0, 14.0], [50.0, 150.0]]),
                        expert_velocity=np.array([[0.6, 0.8], [0.0, 1.0]]), inputs=None,
                        policy_velocity=np.array([[0.6, 0.8], [0.5, 0.0]]), expert_drives=False)
    # Robot 0's own goal points the label's way (its goal is within a pixel), robot 1's opposite.
    own = np.array([[16.0, 18.0], [50.0, 40.0]])
    row = step_row(3, step, half_crop_m=64.0, cnn_pixel_m=8.0, comm_radius_m=100.0, nbr_px=32, own_goals_m=own)
    assert row[:3] == [3, 7, 0]
    # ... degree 1 each (p90 1), lambda max 0.7; the two neighbours' deposits land on different pixels.
    np.testing.assert_allclose(row[3:], [1.0, 0.75, 0.5, (0.0 + np.hypot(0.5, 1.0)) / 2, 52.5, 52.5, 0.5, 0.5, 1.0, 0.0,
                                         1.0, 1.0, 0.7, 0.0, 1.0, -1.0])
    assert np.isnan(step_row(3, step, 64.0, 8.0, 100.0, 32)[-2:]).all()          # no own goals given

    cfg = load_config(TINY)
    LpacPolicy.new(cfg).save(tmp_path / "tiny.pt")
    out = tmp_path / "fit"
    last = run("scripts/imitation_fit.py", "--config", str(TINY), "--model", str(tmp_path / "tiny.pt"), "--envs", "2",
               "--robots", "4", "--fields", "2", "--gaussians", "2", "--steps", "6", "--bucket-steps", "3",
               "--workers", "1", "--out", str(out))[-1]
    kv = dict(item.split("=", 1) for item in last.split())
    assert kv["envs"] == "2" and -1.0 <= float(kv["cos_last"]) <= 1.0 and float(kv["expert_speed_last"]) > 0
    rows = (out / "imitation_fit.csv").read_text().splitlines()
    assert rows[0].startswith("env,step,expert_drives") and len(rows) == 1 + 2 * 6
    assert (out / "imitation_fit.png").stat().st_size > 0
    bad = subprocess.run([sys.executable, "scripts/imitation_fit.py", "--expert-prob", "1.0", "--out", str(out)],
                         cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode != 0 and "--expert-prob must be in [0, 1)" in bad.stderr


def test_imitation_fit_finds_the_unseen_mass_of_each_cell_as_pixel_labelling_does():
    from scripts.imitation_fit import pixel_owners, unseen_cell_mass
    from world_sim.geometry import cell_intervals, to_pixel_units
    from world_sim.sensing import ObservationMaps

    rng = np.random.default_rng(7)
    size, n = 24, 4
    positions = rng.uniform(0, size, (n, 2))
    # a chain 0 - 1 - 2 and robot 3 alone: robot 0's two hops reach robot 2, its one hop does not
    adjacency = np.zeros((n, n), bool)
    adjacency[0, 1] = adjacency[1, 0] = adjacency[1, 2] = adjacency[2, 1] = True
    maps = []
    for i in range(n):
        m = ObservationMaps(2, size, 4)
        m.seen[:] = rng.random((size, size)) < 0.4
        m.importance[:] = rng.random((2, size, size)) * m.seen        # seen pixels hold what was seen ...
        m.importance[:, :, :3] = 0.0                                   # ... and a seen-zero strip
        maps.append(m)
    lam = np.array([0.25, 0.75])
    phi = rng.random((size, size))
    phi[:5] = 0.0
    intervals = cell_intervals(to_pixel_units(positions, 1.0), size, size)
    view = type("View", (), {"positions_m": positions, "adjacency": adjacency, "robot_maps": maps,
                             "field_weights": lam, "intervals": intervals})()

    # pixel labelling: the nearest robot to each pixel centre
    yy, xx = np.mgrid[0:size, 0:size]
    centres = np.stack([xx + 0.5, yy + 0.5], -1)
    owner = np.argmin(((centres[:, :, None, :] - positions) ** 2).sum(-1), axis=-1)
    np.testing.assert_array_equal(pixel_owners(intervals), owner)
    reach = {1: [[0, 1], [0, 1, 2], [1, 2], [3]], 2: [[0, 1, 2], [0, 1, 2], [0, 1, 2], [3]]}
    want = []
    for i in range(n):
        cell = owner == i
        unseen = [~maps[i].seen] + [~np.any([maps[j].seen for j in reach[h][i]], axis=0) for h in (1, 2)] \
            + [~np.any([m.seen for m in maps], axis=0)]
        want.append([phi[cell & u].sum() / phi[cell].sum() for u in unseen])
    crop = []
    for i, (c, r) in enumerate(np.floor(positions).astype(int)):
        rows, cols = slice(max(r - 4, 0), min(r + 4, size)), slice(max(c - 4, 0), min(c + 4, size))
        own = lam[0] * maps[i].importance[0] + lam[1] * maps[i].importance[1]
        crop.append(((own == 0) & maps[i].seen)[rows, cols].mean())
    got = unseen_cell_mass(view, phi, 1.0, local_map_px=8)
    np.testing.assert_allclose(got, np.mean(want, axis=0).tolist() + [np.mean(crop)], rtol=1e-12)
    assert got[0] >= got[1] >= got[2] >= got[3] and got[4] > 0       # more robots have seen more


def test_takeover_rules_replace_the_part_of_the_action_they_name():
    from robot_node.imitation import takeover_velocity
    expert = np.array([[3.0, 4.0], [0.0, 2.0], [1.0, 0.0], [0.0, 0.0]])
    policy = np.array([[0.0, 1.0], [1.0, 0.0], [0.0, 0.0], [0.5, 0.0]])
    offset = np.array([[1.0, 1.0], [30.0, 0.0], [0.0, 7.9], [0.0, 8.0]])      # within 8 m: robots 0 and 2
    rule = lambda r: takeover_velocity(r, expert, policy, offset, 8.0)  # noqa: E731
    np.testing.assert_array_equal(rule("none"), policy)
    np.testing.assert_array_equal(rule("within_pixel"), [expert[0], policy[1], expert[2], policy[3]])
    np.testing.assert_array_equal(rule("beyond_pixel"), [policy[0], expert[1], policy[2], expert[3]])
    # the policy's direction at the label's speed (a standing policy keeps the label); and the converse
    np.testing.assert_allclose(rule("expert_speed"), [[0.0, 5.0], [2.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    np.testing.assert_allclose(rule("expert_direction"), [[0.6, 0.8], [0.0, 1.0], [0.0, 0.0], [0.0, 0.0]])
    with pytest.raises(ValueError, match="takeover rule must be one of"):
        rule("half")


def test_takeover_none_drives_as_the_lpac_controller_and_the_script_resumes(tmp_path):
    from dual_coordinator.episode import Episode, EpisodeSetup
    from robot_node.imitation import TakeoverDriver
    from robot_node.lpac import LpacPolicy
    from robot_node.registry import make_controller
    from world_sim.config import load_config

    cfg = load_config(TINY).replace(**{"robots.num_robots": 4, "fields.num_fields": 2})
    LpacPolicy.new(cfg).save(tmp_path / "tiny.pt")
    costs = {}
    for name, controller in (("lpac", make_controller("lpac", cfg, tmp_path / "tiny.pt")),
                             ("none", TakeoverDriver(LpacPolicy.load(tmp_path / "tiny.pt", cfg), "none", 8.0))):
        costs[name] = np.stack([r.costs for r in Episode(EpisodeSetup.make(cfg, seed=3), controller).run(5)])
    np.testing.assert_allclose(costs["none"], costs["lpac"], rtol=1e-6)

    args = ["scripts/takeover.py", "--config", str(TINY), "--model", str(tmp_path / "tiny.pt"), "--envs", "2",
            "--robots", "4", "--fields", "2", "--steps", "6",
            "--rules", "within_pixel,expert_speed,before_step_100,from_step_100",
            "--workers", "1", "--out", str(tmp_path / "t")]
    first = run(*args)
    kv = dict(item.split("=", 1) for item in first[-1].split())
    assert {"none_over_ccvt", "within_pixel_over_ccvt", "expert_speed_over_ccvt"} <= set(kv)
    assert len(list((tmp_path / "t" / "results").glob("*.npz"))) == 2 * 7          # 5 rules + C-CVT + clairvoyant
    assert (tmp_path / "t" / "takeover.png").stat().st_size > 0
    table = (tmp_path / "t" / "table.csv").read_text().splitlines()
    head, none = table[0].split(","), dict(zip(table[0].split(","), table[1].split(",")))
    assert head[0] == "rule" and [r.split(",")[0] for r in table[1:]] == \
        ["none", "within_pixel", "expert_speed", "before_step_100", "from_step_100", "clairvoyant"]
    assert none["over_none_ratio_of_means"] == "1.000" and float(none["gap_closed_pct"]) == 0.0
    floor = dict(zip(head, table[-1].split(",")))
    assert float(floor["over_clairvoyant"]) == 1.0 and float(floor["gap_closed_pct"]) == 100.0
    # 6 steps are all before step 100: the label drives the whole episode in one, none of it in the other
    cost = lambda env, name: np.load(tmp_path / "t" / "results" / f"env{env:04d}_{name}.npz")["costs"]  # noqa: E731
    for env in (0, 1):
        np.testing.assert_array_equal(cost(env, "before_step_100"), cost(env, "clairvoyant"))
        np.testing.assert_array_equal(cost(env, "from_step_100"), cost(env, "none"))
    again = run(*args)
    assert again[-1].split("wall_s")[0] == first[-1].split("wall_s")[0]
    other = subprocess.run([sys.executable, *args[:-2], "--steps", "5", "--out", str(tmp_path / "t")], cwd=ROOT,
                           capture_output=True, text=True, timeout=300)
    assert other.returncode != 0 and "was made with other settings" in other.stderr


def test_takeover_driver_is_freed_with_its_episode_without_the_cyclic_gc(tmp_path):
    """A worker runs episode after episode: a driver in a reference cycle kept each one's world alive
    until the cyclic GC ran (16 GB in one worker at 64 robots)."""
    import gc
    import weakref
    from dual_coordinator.episode import Episode, EpisodeSetup
    from robot_node.imitation import TakeoverDriver
    from robot_node.lpac import LpacPolicy
    from world_sim.config import load_config

    cfg = load_config(TINY).replace(**{"robots.num_robots": 4, "fields.num_fields": 2})
    LpacPolicy.new(cfg).save(tmp_path / "tiny.pt")
    gc.collect()
    gc.disable()
    try:
        for rule in ("none", "from_step_100"):
            driver = TakeoverDriver(LpacPolicy.load(tmp_path / "tiny.pt", cfg), rule, 8.0)
            Episode(EpisodeSetup.make(cfg, seed=3), driver).run(3)
            last_step = weakref.ref(driver._latest.step.view)
            gone = weakref.ref(driver)
            del driver
            assert gone() is None and last_step() is None, rule
    finally:
        gc.enable()


def test_training_mixes_swarm_sizes_one_size_per_batch(tmp_path):
    from robot_node.lpac import LpacPolicy
    from scripts.train import Graphs
    from world_sim.config import load_config

    folders = []
    for robots, first in ((4, 0), (6, 10)):
        out = tmp_path / f"n{robots}"
        gen = ["scripts/generate_dataset.py", "--config", str(TINY), "--out", str(out), "--envs", "2", "--first-env",
               str(first), "--robots", str(robots), "--fields", "1", "--gaussians", "2", "--steps", "8",
               "--sample-every", "4", "--workers", "1"]
        assert run(*gen)[-1].startswith("envs_written=2")
        folders.append(str(out))
    graphs = Graphs(sorted(f for d in folders for f in Path(d).glob("shard_*.npz")))
    assert graphs.sizes == [4, 6] and len(graphs) == 8
    batches = graphs.batches(np.arange(len(graphs)), 3, np.random.default_rng(0))
    assert sorted(np.concatenate(batches).tolist()) == list(range(8))           # each graph once
    assert all(len(set(graphs.group[b])) == 1 and len(b) <= 3 for b in batches)    # one size per batch
    assert {graphs.get("inputs", b).shape[1] for b in batches} == {4, 6}
    run_dir = tmp_path / "run"
    last = run("scripts/train.py", "--config", str(TINY), "--data", ",".join(folders), "--out", str(run_dir),
               "--max-minutes", "0", "--epochs", "1", "--val-fraction", "0.25", "--threads", "1", "--batch-graphs", "3")
    assert "epochs_done=1" in last[-1]
    policy = LpacPolicy.load(run_dir / "best.pt", load_config(TINY))
    assert policy.meta["swarm_sizes"] == [4, 6]
    # the aimed loss: shards carry the label goals, so the far mask is known; validation reports its MSE too
    with np.load(Path(folders[0]) / "shard_00000.npz") as shard:
        assert shard["goals"].shape == shard["positions"].shape == shard["actions"].shape
    aimed = run("scripts/train.py", "--config", str(TINY), "--data", ",".join(folders), "--out", str(tmp_path / "aim"),
                "--max-minutes", "0", "--epochs", "1", "--val-fraction", "0.25", "--threads", "1",
                "--batch-graphs", "3", "--far-weight", "3", "--direction-weight", "0.5")
    assert "epochs_done=1" in aimed[-1] and any("val_mse=" in line for line in aimed)
    meta = LpacPolicy.load(tmp_path / "aim" / "best.pt", load_config(TINY)).meta
    assert meta["args"]["far_weight"] == 3.0 and meta["val_mse"] > 0


def _shard(path, states, robots, channels, seed, inputs_dtype=np.float16):
    rng = np.random.default_rng(seed)
    np.savez(path, step=np.arange(states),
             inputs=rng.normal(size=(states, robots, channels, 8, 8)).astype(inputs_dtype),
             adjacency=(rng.random((states, robots, robots)) < 0.5).astype(np.uint8),
             actions=rng.normal(size=(states, robots, 2)).astype(np.float32),
             positions=np.zeros((states, robots, 2), np.float32), env_seed=np.int64(seed))


def test_training_loader_keeps_the_shards_values_and_only_the_channels_asked_for(tmp_path):
    from scripts.train import Graphs, shard_shapes

    for i, (states, robots) in enumerate(((3, 4), (2, 6), (4, 4))):
        _shard(tmp_path / f"shard_{i:05d}.npz", states, robots, 6, 100 + i)
    shards = sorted(tmp_path.glob("shard_*.npz"))
    assert shard_shapes(shards[1])["inputs"] == (2, 6, 6, 8, 8)
    graphs = Graphs(shards, channels=4)
    assert graphs.sizes == [4, 6] and len(graphs) == 9 and graphs.groups[0]["inputs"].shape == (7, 4, 4, 8, 8)
    with np.load(shards[0]) as a, np.load(shards[2]) as c:       # both 4-robot shards, in file order
        want = np.concatenate([a["inputs"][:, :, :4], c["inputs"][:, :, :4]])
        assert np.array_equal(graphs.groups[0]["inputs"], want)
        assert np.array_equal(graphs.groups[0]["actions"], np.concatenate([a["actions"], c["actions"]]))
    assert graphs.env.tolist() == [100] * 3 + [102] * 4 + [101] * 2
    assert np.array_equal(Graphs(shards).groups[1]["inputs"], np.load(shards[1])["inputs"])   # all 6 channels
    with pytest.raises(ValueError, match="some shards have only 6"):
        Graphs(shards, channels=7)
    _shard(tmp_path / "shard_00003.npz", 2, 4, 4, 103)
    with pytest.raises(ValueError, match="mix input channels"):
        Graphs(sorted(tmp_path.glob("shard_*.npz")))
    bad = tmp_path / "bad" / "shard_00000.npz"
    bad.parent.mkdir()
    _shard(bad, 2, 4, 6, 104, inputs_dtype=np.float32)
    with pytest.raises(SystemExit, match="inputs is float32"):
        Graphs([bad])


def test_imitation_loss_is_the_mse_by_default_and_aims_at_far_goals_and_direction():
    import torch
    from scripts.train import imitation_loss

    torch.manual_seed(0)
    pred, label = torch.randn(3, 5, 2), torch.randn(3, 5, 2)
    torch.testing.assert_close(imitation_loss(pred, label), ((pred - label) ** 2).mean(), rtol=0, atol=0)
    # far robots count far_weight times
    p, y = torch.tensor([[[1.0, 0.0], [0.0, 0.0]]]), torch.zeros(1, 2, 2)      # errors 0.5 and 0 per robot
    far = torch.tensor([[True, False]])
    torch.testing.assert_close(imitation_loss(p, y, far, far_weight=3.0), torch.tensor(3 * 0.5 / 4))
    torch.testing.assert_close(imitation_loss(p, y, ~far, far_weight=3.0), torch.tensor(0.5 / 4))
    with pytest.raises(ValueError, match="far mask"):
        imitation_loss(p, y, None, far_weight=3.0)
    # the direction term: 0 for a parallel action of any length, 2 x weight for the opposite one,
    # nothing where the label does not move
    y = torch.tensor([[[2.0, 0.0], [0.0, 0.0]]])
    longer, opposite = torch.tensor([[[3.0, 0.0], [0.0, 0.0]]]), torch.tensor([[[-2.0, 0.0], [0.0, 0.0]]])
    torch.testing.assert_close(imitation_loss(longer, y, direction_weight=0.7), imitation_loss(longer, y))
    torch.testing.assert_close(imitation_loss(opposite, y, direction_weight=0.7),
                               imitation_loss(opposite, y) + torch.tensor(0.7 * 2 / 2))
    still = torch.tensor([[[0.0, 0.0], [1.0, 1.0]]])
    torch.testing.assert_close(imitation_loss(still, torch.zeros(1, 2, 2), direction_weight=0.7),
                               imitation_loss(still, torch.zeros(1, 2, 2)))


def test_bf16_check_reads_the_cpu_flags(tmp_path):
    from scripts.train import cpu_has_bf16

    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse avx2 avx512f\n")
    assert cpu_has_bf16(str(info)) is False
    info.write_text("processor\t: 0\nflags\t\t: fpu avx512f avx512_bf16\n")
    assert cpu_has_bf16(str(info)) is True
    info.write_text("processor\t: 0\n")
    assert cpu_has_bf16(str(info)) is None and cpu_has_bf16(str(tmp_path / "none")) is None


def test_training_loader_marks_far_goals_and_refuses_shards_without_goals(tmp_path):
    from scripts.train import Graphs

    _shard(tmp_path / "shard_00000.npz", 2, 3, 4, 7)
    with pytest.raises(SystemExit, match="no label goals"):
        Graphs([tmp_path / "shard_00000.npz"], pixel_m=8.0)
    with np.load(tmp_path / "shard_00000.npz") as d:
        fields = dict(d)
    fields["positions"] = np.full((2, 3, 2), 100.0, np.float32)
    fields["goals"] = fields["positions"] + np.array([[[8.5, 0.0], [0.0, 7.9], [-6.0, -6.0]]], np.float32)
    np.savez(tmp_path / "shard_00001.npz", **fields)
    graphs = Graphs([tmp_path / "shard_00001.npz"], pixel_m=8.0)
    assert graphs.groups[0]["far"].tolist() == [[True, False, True]] * 2      # 8.5 and 8.49 m beyond 8 m
    fields["goals"][0, 0, 0] = np.nan
    np.savez(tmp_path / "shard_00002.npz", **fields)
    with pytest.raises(SystemExit, match="must be finite"):
        Graphs([tmp_path / "shard_00002.npz"], pixel_m=8.0)


def test_widened_lr_scale_multiplies_the_step_of_the_new_input_weights_only():
    """Adam steps each weight by about lr on its first step whatever its gradient's size: with the
    scale, the widened channels' first-layer weights step scale x lr, every other weight as without."""
    import torch
    from scripts.train import ScaledNewWeights

    def one_step(scale):
        torch.manual_seed(0)
        conv = torch.nn.Conv2d(6, 3, 3)
        with torch.no_grad():
            conv.weight[:, 4:] = 0.0                      # widened: zero on the new channels
        before = conv.weight.detach().clone()
        opt = torch.optim.Adam(conv.parameters(), lr=1e-3)
        hook = ScaledNewWeights([(conv.weight, (slice(None), slice(4, None)))], scale)
        conv(torch.randn(2, 6, 5, 5)).square().mean().backward()
        hook.before_step()
        opt.step()
        hook.after_step()
        return conv.weight.detach() - before, conv.bias.detach().clone()

    (d1, b1), (d10, b10) = one_step(1.0), one_step(10.0)
    torch.testing.assert_close(d10[:, :4], d1[:, :4], rtol=0, atol=0)
    torch.testing.assert_close(b10, b1, rtol=0, atol=0)
    torch.testing.assert_close(d10[:, 4:], 10 * d1[:, 4:])
    assert d1[:, 4:].abs().max() > 0


def test_widened_lr_scale_covers_the_new_perception_features():
    """Wider messages: the new head rows and the first graph filter's new columns step scale x lr; the
    weights copied from the narrow network step as without the scale."""
    import torch
    from robot_node.lpac import LpacPolicy, widen_to
    from scripts.train import ScaledNewWeights, widened_weights
    from world_sim.config import load_config

    cfg = load_config(TINY)
    wide_cfg = cfg.replace(**{"model.cnn_feature_dim": cfg.model.cnn_feature_dim + 8})

    def one_step(scale):
        torch.manual_seed(0)
        policy = widen_to(LpacPolicy.new(cfg), wide_cfg)
        net = policy.net.train()
        before = {k: v.detach().clone() for k, v in net.named_parameters()}
        opt = torch.optim.Adam(net.parameters(), lr=1e-3)
        hook = ScaledNewWeights(widened_weights(policy), scale)
        x = torch.randn(1, 5, 4, cfg.sensing.cnn_map_px, cfg.sensing.cnn_map_px)
        net(x, torch.ones(1, 5, 5, dtype=torch.bool)).square().mean().backward()
        hook.before_step()
        opt.step()
        hook.after_step()
        return {k: v.detach() - before[k] for k, v in net.named_parameters()}

    d1, d10 = one_step(1.0), one_step(10.0)
    f = cfg.model.cnn_feature_dim
    new = {"perception.head.1.weight": (slice(f, None),), "perception.head.1.bias": (slice(f, None),)}
    new |= {f"gnn.0.taps.{k}.weight": (slice(None), slice(f, None)) for k in range(cfg.model.gnn_hops + 1)}
    for name in d1:
        if name in new:
            torch.testing.assert_close(d10[name][new[name]], 10 * d1[name][new[name]])
            mask = torch.ones_like(d1[name], dtype=torch.bool)
            mask[new[name]] = False
            torch.testing.assert_close(d10[name][mask], d1[name][mask], rtol=0, atol=0)
        else:
            torch.testing.assert_close(d10[name], d1[name], rtol=0, atol=0)
    assert d1["gnn.0.taps.1.weight"][:, f:].abs().max() > 0


def test_multiscale_dagger_warm_start_and_evaluation_from_a_4_channel_checkpoint(tmp_path):
    """sensing.fine_map_px > 0: a 4-channel checkpoint drives DAgger rollouts (widened, it acts as
    itself) that record 6-channel inputs, warm-starts training, and the trained model evaluates; the
    4-channel model alone is refused by the evaluator, and data of the wrong channels by training."""
    from robot_node.lpac import LpacPolicy
    from world_sim.config import load_config

    multiscale = tmp_path / "multiscale.toml"
    multiscale.write_text(TINY.read_text().replace("cnn_map_px = 16\n", "cnn_map_px = 16\nfine_map_px = 32\n"))
    paper = tmp_path / "paper.pt"
    LpacPolicy.new(load_config(TINY)).save(paper)
    data, run_dir = tmp_path / "data", tmp_path / "run"
    gen = ["scripts/generate_dataset.py", "--config", str(multiscale), "--out", str(data), "--envs", "2", "--robots",
           "4", "--fields", "1", "--gaussians", "2", "--steps", "6", "--sample-every", "3", "--workers", "1",
           "--policy", str(paper), "--expert-prob", "0.5"]
    assert run(*gen)[-1].startswith("envs_written=2")
    with np.load(data / "shard_00000.npz") as shard:
        assert shard["inputs"].shape == (2, 4, 6, 16, 16) and shard["inputs"][:, :, 4].any()
    train = ["scripts/train.py", "--data", str(data), "--out", str(run_dir), "--max-minutes", "0", "--epochs", "1",
             "--val-fraction", "0.5", "--threads", "1"]
    assert "epochs_done=1" in run(*train, "--config", str(multiscale), "--init", str(paper))[-1]
    trained = LpacPolicy.load(run_dir / "best.pt", load_config(multiscale))
    assert trained.net.in_channels == 6 and trained.meta["args"]["init"] == str(paper)
    # the new channels' first-layer weights learn faster with --widened-lr-scale, nothing else changes
    fast = run(*train[:4], str(tmp_path / "fast"), *train[5:], "--config", str(multiscale), "--init", str(paper),
               "--widened-lr-scale", "30")
    assert "epochs_done=1" in fast[-1]
    w_fast = LpacPolicy.load(tmp_path / "fast" / "best.pt", load_config(multiscale)).net.perception.convs[0].weight
    w_slow = trained.net.perception.convs[0].weight
    assert w_fast[:, 4:].abs().sum() > 10 * w_slow[:, 4:].abs().sum() > 0
    evaluate = ["scripts/evaluate.py", "--config", str(multiscale), "--envs", "1", "--robots", "4", "--fields", "2",
                "--steps", "4", "--controllers", "lpac,lpac_delayed", "--workers", "1"]
    assert run(*evaluate, "--model", str(run_dir / "best.pt"), "--out", str(tmp_path / "eval"))[-1].startswith("envs=1")
    refused = subprocess.run([sys.executable, *evaluate, "--model", str(paper), "--out", str(tmp_path / "e2")],
                             cwd=ROOT, capture_output=True, text=True)
    assert refused.returncode != 0 and "sensing.fine_map_px: checkpoint 0 vs config 32" in refused.stderr
    # A 4-channel run on the same 6-channel data takes the paper's channels 0-3 (the same remedy-2 data)...
    four = run(*train[:4], str(tmp_path / "r4"), *train[5:], "--config", str(TINY), "--init", str(paper))
    assert "epochs_done=1" in four[-1]
    assert LpacPolicy.load(tmp_path / "r4" / "best.pt", load_config(TINY)).net.in_channels == 4
    unwidened = subprocess.run([sys.executable, *train[:4], str(tmp_path / "r4s"), *train[5:], "--config", str(TINY),
                                "--init", str(paper), "--widened-lr-scale", "30"], cwd=ROOT, capture_output=True,
                               text=True)
    assert unwidened.returncode != 0 and "--widened-lr-scale: --init must be" in unwidened.stderr
    # ... but 4-channel data cannot feed a 6-channel network.
    data4 = tmp_path / "data4"
    assert run(*gen[:2], str(TINY), gen[3], str(data4), *gen[5:], "--envs", "1")[-1].startswith("envs_written=1")
    wrong = subprocess.run([sys.executable, *train[:2], str(data4), train[3], str(tmp_path / "r6"), *train[5:],
                            "--config", str(multiscale)], cwd=ROOT, capture_output=True, text=True)
    assert wrong.returncode != 0 and "the shards' inputs have [4] channels, the config's network takes 6" in wrong.stderr


def test_bench_stack_counts_the_steps_whose_slowest_robot_waited():
    from scripts.bench_stack import stalls
    steady = {t: 0.2 + 0.01 * (t % 5) for t in range(1, 60)}
    assert stalls(steady) == (0, max(steady.values()))
    waited = dict(steady) | {17: 2.1, 40: 0.95}          # one GNN round waiting for a new peer's history
    assert stalls(waited) == (2, 2.1)
    assert stalls(dict(steady) | {17: 0.7}) == (0, 0.7)  # under 4x the median step: not a stall
    n, slowest = stalls({})
    assert n == 0 and np.isnan(slowest)


def _fair_folder(folder, finals, seed=7, envs=3):
    """An evaluate.py --out folder: args.json and each controller's results, with the given final max costs."""
    (folder / "results").mkdir(parents=True)
    (folder / "args.json").write_text(
        f'{{"envs": {envs}, "seed": {seed}, "robots": 4, "fields": 2, "steps": 1, "formulation": "fair"}}')
    for controller, values in finals.items():
        for e, v in enumerate(values):
            np.savez(folder / "results" / f"env{e:04d}_{controller}.npz", costs=np.array([[9.0, 9.0], [v / 2, v]]))


def test_compare_models_pairs_the_environments_and_refuses_other_ones(tmp_path):
    _fair_folder(tmp_path / "ref" / "n4", {"lpac": [1.0, 2.0, 3.0], "ccvt": [2.0, 2.0, 2.0]})
    _fair_folder(tmp_path / "new" / "n4", {"lpac": [0.5, 2.5, 2.4], "ccvt": [2.0, 2.0, 2.0]})
    _fair_folder(tmp_path / "new" / "only_here", {"lpac": [1.0] * 3, "ccvt": [1.0] * 3})
    out = tmp_path / "cmp"
    lines = run("scripts/compare_models.py", f"ref={tmp_path / 'ref'}", f"new={tmp_path / 'new'}", "--out", str(out))
    assert lines[-1] == "n4_new_paired=0.900"                       # (0.5 + 2.5 + 2.4) / (1 + 2 + 3)
    assert "| n4 | new | 3 | 0.900 (0.900) | 33% | 0.900 | 2 / 3 |" in lines   # 0.25, 1.25, 1.2 over C-CVT
    assert "| n4 | ref | 3 | 1.000 (1.000) | 33% | reference |  |" in lines
    rows = (out / "compare.csv").read_text().splitlines()
    assert rows[0] == "setting,model,env,final_max_cost,final_max_cost_over_baseline" and len(rows) == 7
    assert "n4,new,2,2.4,1.2" in rows and (out / "compare.png").stat().st_size > 0

    _fair_folder(tmp_path / "other" / "n4", {"lpac": [1.0] * 3, "ccvt": [1.0] * 3}, seed=8)
    def refused(*runs):
        r = subprocess.run([sys.executable, "scripts/compare_models.py", *runs, "--out", str(out)], cwd=ROOT,
                           capture_output=True, text=True)
        assert r.returncode != 0
        return r.stderr

    assert "other evaluated other environments than ref (seed: 8 against 7)" in refused(
        f"ref={tmp_path / 'ref'}", f"other={tmp_path / 'other'}")
    (tmp_path / "new" / "n4" / "results" / "env0001_ccvt.npz").unlink()
    assert "env0001_ccvt.npz: missing or unreadable" in refused(f"ref={tmp_path / 'ref'}", f"new={tmp_path / 'new'}")
    np.savez(tmp_path / "new" / "n4" / "results" / "env0001_ccvt.npz", costs=np.array([[1.0, 1.0], [np.nan, 1.0]]))
    assert "with a non-finite or empty final step" in refused(f"ref={tmp_path / 'ref'}", f"new={tmp_path / 'new'}")
