"""scripts/swarm/exact.py: a run folder against the in-process Episode, bit for bit (no ROS here: the
folders are written from in-process episodes, so what the check accepts and rejects is known)."""
import json

import numpy as np
import pytest
import torch

from dual_coordinator.episode import Episode, EpisodeSetup
from robot_node.lpac import LpacPolicy
from robot_node.registry import make_controller
from scripts.swarm.exact import episode_difference, in_process_controller
from world_sim.config import dump_toml, load_config
from world_sim.render import EXACT_FILE, exact_row

SMALL = {"world.size_m": 256.0, "sensing.local_map_px": 128, "sensing.cnn_map_px": 16, "comm.comm_radius_m": 96.0,
         "robots.num_robots": 4, "episode.num_steps": 8, "dual.period_steps": 4}


def _run_folder(path, cfg, controller, model=None):
    path.mkdir()
    (path / "config.toml").write_text(dump_toml(cfg))
    records = Episode(EpisodeSetup.make(cfg), make_controller(controller, cfg, model)).run()
    (path / EXACT_FILE).write_text("".join(exact_row(r.step, r.costs, r.lam, r.positions_m) + "\n" for r in records))
    return path


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    torch.manual_seed(0)
    policy = LpacPolicy.new(load_config(None, SMALL))
    policy.net.action_std.fill_(10.0)          # actions that saturate: the robots move
    path = tmp_path_factory.mktemp("model") / "random.pt"
    policy.save(path)
    return path


def test_the_nodes_arithmetic_picks_the_in_process_controller():
    assert in_process_controller("dcvt", "exact") == "dcvt"
    assert in_process_controller("lpac", "exact") == "lpac_staged"
    assert in_process_controller("lpac", "delayed") == "lpac_delayed_staged"
    with pytest.raises(ValueError, match="no in-process twin"):
        in_process_controller("ccvt", "exact")


@pytest.mark.parametrize("gnn_mode", ["exact", "delayed"])
def test_a_robot_by_robot_run_equals_and_a_changed_bit_does_not(tmp_path, model, gnn_mode):
    cfg = load_config(None, SMALL | {"runtime.gnn_mode": gnn_mode})
    staged = "lpac_staged" if gnn_mode == "exact" else "lpac_delayed_staged"
    run = _run_folder(tmp_path / "run", cfg, staged, model)
    assert episode_difference(run, "lpac", model) is None
    rows = [json.loads(x) for x in (run / EXACT_FILE).read_text().splitlines()]
    assert np.abs(np.subtract(rows[-1]["positions_m"], rows[0]["positions_m"])).max() > 1.0     # they moved
    rows[5]["positions_m"][3] = float(np.nextafter(rows[5]["positions_m"][3], np.inf))       # one ulp
    (run / EXACT_FILE).write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert episode_difference(run, "lpac", model).startswith(f"step 5: positions_m differ from {staged}'s")
    (run / EXACT_FILE).write_text("".join(json.dumps(r) + "\n" for r in rows[:-1]))
    assert episode_difference(run, "lpac", model) == f"{len(rows) - 1} recorded steps, the in-process episode " \
                                                     f"has {len(rows)}"


def test_the_staged_controllers_are_the_batched_network_to_rounding(tmp_path, model):
    cfg = load_config(None, SMALL)
    for batched, staged in (("lpac", "lpac_staged"), ("lpac_delayed", "lpac_delayed_staged")):
        a = Episode(EpisodeSetup.make(cfg), make_controller(batched, cfg, model)).run()
        b = Episode(EpisodeSetup.make(cfg), make_controller(staged, cfg, model)).run()
        gap = max(float(np.abs(x.positions_m - y.positions_m).max()) for x, y in zip(a, b))
        assert gap < 1e-6, (batched, gap)


def test_a_dcvt_run_is_checked_against_dcvt(tmp_path):
    cfg = load_config(None, SMALL)
    run = _run_folder(tmp_path / "dcvt", cfg, "dcvt")
    assert episode_difference(run, "dcvt") is None
    assert episode_difference(_run_folder(tmp_path / "ccvt", cfg, "ccvt"), "dcvt").startswith("step 1: positions_m")
