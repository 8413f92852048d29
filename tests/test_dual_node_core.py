"""The dual coordinator's pure core without DDS: bad, foreign and conflicting costs never change lambda,
a mismatching WorldInfo is counted (never raised), costs before WorldInfo wait, and a restart resumes."""
import math

import numpy as np
import pytest

from coverage_interfaces.msg import CoverageCosts, WorldInfo

from dual_coordinator.coordinator import CONFLICT, NEW, REPEAT, DualCore, DualFeed
from dual_coordinator.dual import DualState
from robot_node.controllers import CvtController
from world_sim.config import Config
from dual_coordinator.episode import Episode, EpisodeSetup

RID = 77_000_001
N, STEPS = 4, 30


def small_cfg(**over):
    base = {"world.size_m": 256.0, "robots.num_robots": N, "fields.num_fields": 3, "fields.gaussians_per_field": 3,
            "sensing.local_map_px": 128, "sensing.cnn_map_px": 16, "comm.comm_radius_m": 96.0,
            "episode.num_steps": STEPS, "dual.period_steps": 10, "episode.seed": 4, "runtime.run_id": RID}
    return Config().replace(**(base | over))


@pytest.fixture(scope="module", params=["fair", "constrained"])
def episode(request):
    cfg = small_cfg(**{"dual.formulation": request.param})
    setup = EpisodeSetup.make(cfg)
    return cfg, setup, Episode(setup, CvtController("clairvoyant")).run()


def info(cfg, setup, recs_cost_ref=1.0, rid=RID, **over):
    th = setup.thresholds
    m = WorldInfo(run_id=rid, seed=cfg.episode.seed, formulation=cfg.dual.formulation,
                  num_robots=cfg.robots.num_robots, num_fields=cfg.fields.num_fields, size_m=cfg.world.size_m,
                  resolution_m_per_px=cfg.world.resolution_m_per_px, comm_radius_m=cfg.comm.comm_radius_m,
                  dt_s=cfg.dynamics.dt_s, cost_ref_m2=recs_cost_ref, thresholds=[] if th is None else th.tolist())
    for k, v in over.items():
        setattr(m, k, v)
    return m


def costs(rec, rid=RID, values=None):
    c = rec.costs.tolist() if values is None else list(values)
    return CoverageCosts(run_id=rid, step=rec.step, costs=c, max_cost=max(c) if c else 0.0, live_robots=N,
                         positions_m=rec.positions_m.ravel().tolist(), live=list(range(N)))


def lambdas(updates, into=None):
    into = {} if into is None else into
    into.update({u.valid_from_step: u.field_weights for u in updates})
    return into


def check_equal(lam, recs):
    assert sorted(lam) == [0, 10, 20, 30]
    for r in recs:
        assert np.array_equal(r.lam, lam[max(k for k in lam if k <= r.step)]), r.step


def test_nan_empty_foreign_and_conflicting_costs_never_change_lambda(episode):
    cfg, setup, recs = episode
    core = DualCore(cfg)
    lam = lambdas(core.on_info(info(cfg, setup)))
    nan = recs[5].costs.copy()
    nan[1] = math.nan
    for r in recs:
        lam = lambdas(core.on_costs(costs(r)), lam)
        if r.step == 5:
            for bad in (costs(r, values=nan), costs(r, values=[]), costs(r, values=[math.inf] * 3),
                        costs(r, rid=RID + 1, values=r.costs * 0)):
                assert core.on_costs(bad) == []
        if r.step in (9, 10):                     # a second, different vector for a step already taken
            assert core.on_costs(costs(r, values=r.costs * 2 + 1)) == []
        assert core.on_costs(costs(r)) == []      # the history re-delivered: ignored, not counted
    check_equal(lam, recs)
    by_kind = core.rejections.by_kind()
    assert by_kind == {"bad_costs": 3, "foreign_run": 1, "conflicting_costs": 2}, by_kind
    assert core.summary()["bad_input"] == {"costs:bad_costs": 3, "costs:conflicting_costs": 2, "costs:foreign_run": 1}
    assert core.summary()["last_step"] == STEPS and core.summary()["last_update"]["index"] == 3


def test_a_conflicting_duplicate_before_its_turn_also_loses_to_the_first(episode):
    cfg, setup, recs = episode
    feed = DualFeed(DualState(cfg, cfg.fields.num_fields, setup.thresholds))
    assert feed.offer(2, recs[2].costs) == (NEW, [])            # waits for step 1
    assert feed.offer(2, recs[2].costs + 1)[0] == CONFLICT
    assert feed.offer(1, recs[1].costs)[0] == NEW and feed.last_step == 2
    assert feed.offer(1, recs[1].costs)[0] == REPEAT


def test_a_mismatching_world_info_is_counted_never_raised(episode):
    cfg, setup, recs = episode
    core = DualCore(cfg)
    for bad in (info(cfg, setup, num_robots=N + 1), info(cfg, setup, rid=RID + 1), info(cfg, setup, rid=0),
                info(cfg, setup, cost_ref_m2=math.nan), info(cfg, setup, formulation="other")):
        assert core.on_info(bad) == []
    assert core.feed is None
    first = core.on_info(info(cfg, setup))
    assert [u.index for u in first] == [0]
    # later: the forged num_robots = N+1 of the case 2, and a changed seed under the same id
    assert core.on_info(info(cfg, setup, num_robots=N + 1)) == [] and core.on_info(info(cfg, setup, seed=99)) == []
    assert core.on_info(info(cfg, setup)) == []                  # the same one again: nothing new
    assert core.rejections.by_kind() == {"config_mismatch": 3, "foreign_run": 1, "no_run_id": 1, "bad_cost_ref": 1,
                                         "info_changed": 1}
    lam = lambdas(first)
    for r in recs:
        lam = lambdas(core.on_costs(costs(r)), lam)
    check_equal(lam, recs)


def test_started_by_hand_it_binds_the_run_of_the_first_world_info_and_keeps_earlier_costs(episode):
    cfg, setup, recs = episode
    core = DualCore(cfg.replace(**{"runtime.run_id": 0}))
    lam = {}
    for r in recs[:12]:                           # costs first (the topics are independent)
        assert core.on_costs(costs(r)) == []
    lam = lambdas(core.on_info(info(cfg, setup)), lam)
    assert core.run_id == RID and sorted(lam) == [0, 10]
    for r in recs[12:]:
        lam = lambdas(core.on_costs(costs(r)), lam)
    check_equal(lam, recs)
    assert core.on_costs(costs(recs[3], rid=5)) == [] and core.rejections.by_kind() == {"foreign_run": 1}


def test_a_restart_resumes_from_the_saved_update(episode):
    cfg, setup, recs = episode
    first = DualCore(cfg)
    lam = lambdas(first.on_info(info(cfg, setup)))
    for r in recs[:14]:
        lam = lambdas(first.on_costs(costs(r)), lam)
    state = first.state(first.last_update)
    assert state["valid_from_step"] == 10 and state["run_id"] == RID
    again = DualCore(cfg, resume_from=state)
    resumed = again.on_info(info(cfg, setup))
    assert [(u.index, u.valid_from_step) for u in resumed] == [(1, 10)]
    assert any("resuming from update 1 (valid from step 10)" in line.text for line in again.logs)
    for r in recs:                                # the whole history, as the transient-local topic gives it
        lam = lambdas(again.on_costs(costs(r)), lam)
    check_equal(lam, recs)
    assert again.rejections.total() == 0
