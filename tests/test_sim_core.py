"""world_sim's pure core without DDS: the shared step equals Episode bit for bit, start-up, bad commands,
rate-limited revival against a forged readiness, the rate cap, real time and external robots."""
import math

import numpy as np
import pytest

from coverage_interfaces.msg import CoverageCosts, RobotStatus, WorldInfo
from geometry_msgs.msg import PoseStamped, TwistStamped

from dual_coordinator.coordinator import DualCore
from robot_node.registry import make_controller
from world_sim.config import Config
from dual_coordinator.episode import Episode, EpisodeSetup
from world_sim.lockstep import stamp_of_step
from world_sim.sim_core import PUBLISHER_GRACE_S, Endpoints, SimCore, StepState

RID = 0x1234_5678_9ABC
N, STEPS = 4, 30


def small_cfg(**over):
    base = {"world.size_m": 256.0, "robots.num_robots": N, "fields.num_fields": 3, "fields.gaussians_per_field": 3,
            "sensing.local_map_px": 128, "sensing.cnn_map_px": 16, "comm.comm_radius_m": 96.0,
            "episode.num_steps": STEPS, "dual.period_steps": 10, "episode.seed": 3,
            "runtime.step_timeout_s": 1.0, "runtime.first_step_timeout_s": 1.0}
    return Config().replace(**(base | over))


def status(i, rid=RID, ready=True, name=None, controller="dcvt"):
    return RobotStatus(run_id=rid, robot=f"robot_{i}" if name is None else name, robot_id=i, ready=ready,
                       controller=controller)


def cmd(step, v, dt=0.5):
    m = TwistStamped()
    m.header.stamp.sec, m.header.stamp.nanosec = stamp_of_step(step, dt)
    m.twist.linear.x, m.twist.linear.y = float(v[0]), float(v[1])
    return m


def states(effects):
    return [e for e in effects if isinstance(e, StepState)]


def started(cfg, now=0.0):
    core = SimCore(cfg, RID, now)
    for i in range(cfg.robots.num_robots):
        assert core.on_status(status(i), now) == []
    n = cfg.robots.num_robots
    assert states(core.on_timer(now, Endpoints([1] * n, [0] * n, [1] * n, n))) == []     # a pose unmatched
    first = states(core.on_timer(now, Endpoints([1] * n, [1] * n, [1] * n, n)))
    assert core.started and [s.step for s in first] == [0]
    return core, first[0]


def answer(core, robots, now, v=(0.0, 0.0)):
    out = []
    for i in robots:
        out += states(core.on_command(i, cmd(core.step, v, core.cfg.dynamics.dt_s), now))
    return out


def costs_msg(s: StepState, rid=RID):
    live = [int(i) for i in np.flatnonzero(s.live)]
    return CoverageCosts(run_id=rid, step=s.step, costs=s.costs.tolist(), max_cost=float(s.costs.max()),
                         live_robots=len(live), positions_m=s.positions_m.ravel().tolist(), live=live)


def info_msg(cfg, core: SimCore, rid=RID, **over):
    th = core.setup.thresholds
    m = WorldInfo(run_id=rid, seed=cfg.episode.seed, formulation=cfg.dual.formulation,
                  num_robots=cfg.robots.num_robots, num_fields=cfg.fields.num_fields, size_m=cfg.world.size_m,
                  resolution_m_per_px=cfg.world.resolution_m_per_px, comm_radius_m=cfg.comm.comm_radius_m,
                  dt_s=cfg.dynamics.dt_s, cost_ref_m2=core.world.cost_ref, thresholds=[] if th is None else th.tolist())
    for k, v in over.items():
        setattr(m, k, v)
    return m


@pytest.mark.parametrize("formulation", ["fair", "constrained"])
def test_world_sim_steps_equal_the_in_process_episode_bit_for_bit(formulation):
    """The Episode's dcvt velocities, sent as commands: world_sim's states, and the lambda the dual core
    makes of its costs, are the Episode's bit for bit."""
    cfg = small_cfg(**{"dual.formulation": formulation})
    ctrl = make_controller("dcvt", cfg)
    sent = []
    recs = Episode(EpisodeSetup.make(cfg), lambda view, c: sent.append(ctrl(view, c)) or sent[-1]).run()
    core, s = started(cfg)
    dual = DualCore(cfg)
    updates = dual.on_info(info_msg(cfg, core))
    got = [s]
    for t in range(STEPS):
        for i in range(N):
            got += states(core.on_command(i, cmd(t, sent[t][i]), 0.0))
    assert [s.step for s in got] == list(range(STEPS + 1)) and got[-1].last
    lam = {0: updates[0].field_weights}
    for s in got:
        lam.update({u.valid_from_step: u.field_weights for u in dual.on_costs(costs_msg(s))})
    assert sorted(lam) == [0, 10, 20, 30]
    assert np.abs(recs[-1].positions_m - recs[0].positions_m).max() > 1.0          # they moved
    for t, (r, s) in enumerate(zip(recs, got)):
        assert np.array_equal(r.positions_m, s.positions_m) and np.array_equal(r.costs, s.costs), t
        assert np.array_equal(r.lam, lam[max(k for k in lam if k <= t)]), t


def test_commands_nan_inf_huge_future_past_and_unknown_are_counted_and_never_raise():
    cfg = small_cfg()
    core, _ = started(cfg)
    dt, vmax = cfg.dynamics.dt_s, cfg.dynamics.max_speed_m_per_s
    off = cmd(0, (0.0, 0.0))
    off.header.stamp.nanosec = 250_000_000                      # 0.25 s: not on the dt grid
    bad = [(0, cmd(0, (math.nan, 0.0))), (0, cmd(0, (math.inf, -math.inf))), (1, cmd(3, (0.1, 0.0))),
           (1, cmd(10**9, (0.1, 0.0))), (2, off), (7, cmd(0, (0.0, 0.0))), (-1, cmd(0, (0.0, 0.0)))]
    for robot, m in bad:
        assert states(core.on_command(robot, m, 0.1)) == []
    kinds = core.rejections.by_kind()
    for kind in ("non_finite_velocity", "future_step", "step_out_of_range", "off_grid_stamp", "unknown_sender"):
        assert kinds.get(kind, 0) > 0, (kind, kinds)
    assert core.step == 0
    # over-speed is dropped and counted, and takes no robot's place: the genuine commands complete
    # the step; a command for the closed step is stale
    assert answer(core, range(N), 0.2, v=(1e9, 0.0)) == [] and core.step == 0
    out = answer(core, range(N), 0.25, v=(vmax * 0.6, vmax * 0.8))
    assert [s.step for s in out] == [1]
    np.testing.assert_allclose(out[0].positions_m - core.setup.start_m,
                               np.clip(core.setup.start_m + [vmax * 0.6 * dt, vmax * 0.8 * dt], 0, cfg.world.size_m)
                               - core.setup.start_m)
    assert states(core.on_command(0, cmd(0, (0.0, 0.0)), 0.3)) == []
    kinds = core.rejections.by_kind()
    assert kinds["over_speed"] == N and kinds["stale_step"] == 1
    summary = core.summary()
    assert summary["run_id"] == RID and summary["last_step"] == 1
    assert summary["bad_commands"]["robot_0:non_finite_velocity"] == 2
    assert "cmd_vel:unknown_sender" in summary["bad_input"]
    assert all(k.startswith("robot_") for k in summary["bad_commands"])


def test_statuses_of_unknown_robots_foreign_runs_or_forged_names_are_dropped():
    cfg = small_cfg()
    core = SimCore(cfg, RID, 0.0)
    for m in (status(9), status(1, rid=RID + 2), status(1, rid=0), status(1, name="robot_2"),
              status(1, controller="x" * 1000)):
        assert states(core.on_status(m, 0.0)) == []
    assert core.ready == set()
    # run id 0 is foreign too: world_sim made the run id, it has nothing to bind
    assert core.rejections.by_kind() == {"unknown_sender": 1, "foreign_run": 2, "spoofed_sender": 1,
                                         "bad_status": 1}
    assert core.on_status(status(1, ready=False), 0.0) == [] and core.ready == set()


def _forged_revival_run(cfg, forged_every_s=1.0):
    """Robot 3 stops answering at step 2, for good; from its death on, a forger says it is ready every
    ``forged_every_s`` from robot 3's own namespace (so the publisher check passes); the others answer
    each step within 0.25 s (a 4 Hz swarm).  Returns (core, simulated seconds)."""
    core, _ = started(cfg)
    now, next_forged = 0.0, math.inf
    while not core.finished:
        waiting = [i for i in core.book.missing() if i != 3 or core.step < 2]
        if waiting:                            # one at a time: a command may complete the step
            now += 0.25 / 3
            core.on_command(waiting[0], cmd(core.step, (0.0, 0.0)), now)
        else:                                  # only robot 3 is awaited: to the next event
            now = min(core.book.deadline, next_forged)
        if next_forged == math.inf and 3 in core.book.died:
            next_forged = now
        if now >= next_forged:
            core.on_status(status(3), now, lambda i: True)
            next_forged += forged_every_s
        core.on_timer(now)
    return core, now


@pytest.mark.parametrize("forged_every_s", [1.0, 0.1])
def test_a_forged_readiness_stalls_the_swarm_only_about_log_steps_timeouts(forged_every_s, monkeypatch):
    steps = 200
    cfg = small_cfg(**{"episode.num_steps": steps})
    core, wall_s = _forged_revival_run(cfg, forged_every_s)
    revivals = len(core.book.revived.get(3, []))
    assert 1 <= revivals <= math.log2(steps) + 1, core.book.revived
    # each revival costs one step timeout; answering takes 0.25 s a step
    assert wall_s <= (revivals + 1) * cfg.runtime.step_timeout_s + steps * 0.25 + 1.0, (wall_s, revivals)
    assert core.rejections.by_kind().get("revive_rate_limited", 0) > 0
    # the same forger without the rate limit: revived after nearly every timeout
    monkeypatch.setattr(SimCore, "_died", lambda self, robots: None)
    unlimited, _ = _forged_revival_run(cfg, forged_every_s)
    assert len(unlimited.book.revived[3]) > 3 * (math.log2(steps) + 1), unlimited.book.revived


def test_a_genuinely_restarted_robot_comes_back_each_time():
    cfg = small_cfg()
    core, _ = started(cfg)
    answer(core, range(N), 0.0)                        # step 0 -> 1
    answer(core, [0, 1, 2], 0.1)                       # robot 3 silent in step 1
    assert states(core.on_timer(1.2)) and core.book.died == {3: 1} and core.step == 2
    now = 1.2
    for rounds in range(3):                            # restarts, answers, dies, restarts ...
        assert core.on_status(status(3), now, lambda i: True)        # "robot 3 is back"
        answer(core, [0, 1, 2], now + 0.1)
        assert core.book.live[3]
        answer(core, range(N), now + 0.2)              # its command: the backoff is reset
        answer(core, [0, 1, 2], now + 0.3)             # then it is silent again
        now += 1.4
        core.on_timer(now)
        assert not core.book.live[3]
    assert len(core.book.revived[3]) == 3 and "revive_rate_limited" not in core.rejections.by_kind()


def test_a_revival_request_inside_the_backoff_is_granted_when_it_ends():
    cfg = small_cfg()
    core, _ = started(cfg)
    answer(core, range(N), 0.0)
    answer(core, [0, 1, 2], 0.1)
    core.on_timer(1.2)                                 # robot 3 dead at step 1, now step 2
    core.on_status(status(3), 1.3, lambda i: True)     # revived, live from step 3
    answer(core, [0, 1, 2], 1.3)
    assert core.step == 3 and core.book.live[3]
    answer(core, [0, 1, 2], 1.4)
    core.on_timer(2.5)                                 # dies again without answering: backoff 1 step
    assert core.step == 4 and core.revival[3].not_before_step == 4
    r = core.revival[3]
    r.not_before_step = 6                              # (as after a longer backoff)
    core.on_status(status(3), 2.6, lambda i: True)
    assert "revive_rate_limited" in core.rejections.by_kind() and not core.book.live[3]
    answer(core, [0, 1, 2], 2.7)
    assert core.step == 5 and not core.book.live[3]
    answer(core, [0, 1, 2], 2.8)
    assert core.step == 6 and core.book.live[3] and core.book.revived[3] == [3, 6]


def test_a_status_from_outside_the_robots_namespace_is_held_and_counted_after_the_grace():
    cfg = small_cfg(**{"runtime.step_timeout_s": 100.0})
    core, _ = started(cfg)
    answer(core, range(N), 0.0)
    core.book.kill(3)                                  # (as after a step timeout)
    core.on_status(status(3), 1.3, lambda i: False)
    core.on_timer(1.3 + PUBLISHER_GRACE_S / 2, has_own_publisher=lambda i: False)
    assert 3 in core.unverified and core.rejections.by_kind() == {}
    for k in range(3):                                 # counted once, however long it is held
        core.on_timer(1.4 + PUBLISHER_GRACE_S + k, has_own_publisher=lambda i: False)
    assert 3 in core.unverified and core.rejections.by_kind() == {"foreign_publisher": 1}
    answer(core, [0, 1, 2], 8.0)
    assert not core.book.live[3]                        # never accepted while unverified
    # the graph learns the real node's name late: the held status is accepted then
    out = core.on_timer(20.0, has_own_publisher=lambda i: True)
    assert any("verified after 18.7 s" in line.text for line in out), out
    answer(core, [0, 1, 2], 20.1)
    assert core.book.live[3] and core.book.revived == {3: [3]} and core.unverified == {}


def test_ready_statuses_verified_late_still_start_the_run():
    """At 128 robots on 2 cores the graph learnt the robots' node names after more than the grace:
    dropping those statuses left 84 of 128 robots never ready (the start froze until its timeout)."""
    core = SimCore(small_cfg(), RID, 0.0)
    ends = Endpoints([1] * N, [1] * N, [1] * N, N)
    for i in range(N):
        core.on_status(status(i), 0.1, lambda i: i < 2)          # the graph knows robots 0 and 1 only
    assert states(core.on_timer(0.2 + 10 * PUBLISHER_GRACE_S, ends, lambda i: i < 2)) == []
    assert core.rejections.by_kind() == {"foreign_publisher": N - 2} and not core.started
    out = states(core.on_timer(40.0, ends, lambda i: True))
    assert core.started and [s.step for s in out] == [0]


def test_the_rate_cap_holds_a_complete_step():
    cfg = small_cfg(**{"runtime.max_rate_hz": 2.0})
    core, _ = started(cfg, now=10.0)
    assert answer(core, range(N), 10.1) == [] and core.book.complete()
    assert states(core.on_timer(10.4)) == []
    out = states(core.on_timer(10.5))
    assert [s.step for s in out] == [1] and core.summary()["step_wall_min_s"] == pytest.approx(0.5)


def test_real_time_steps_on_the_timer_with_the_latest_commands_and_drops_a_silent_external_robot():
    cfg = small_cfg(**{"runtime.lockstep": False, "runtime.external_robots": (1,), "runtime.external_timeout_s": 1.0})
    core = SimCore(cfg, RID, 0.0)
    for i in range(N):
        core.on_status(status(i), 0.0)
    ends = Endpoints([1] * N, [1] * (N - 1), [1] * N, N)
    assert states(core.on_timer(0.0, ends)) == []       # no pose from the driver of robot 1 yet
    pose = PoseStamped()
    pose.pose.position.x, pose.pose.position.y = 300.0, 20.0     # just outside: clipped, counted
    core.on_external_pose(1, pose, 0.1)
    pose.pose.position.x = math.nan
    core.on_external_pose(1, pose, 0.1)
    core.on_external_pose(2, pose, 0.1)
    assert [s.step for s in states(core.on_timer(0.1, ends))] == [0]
    assert core.rejections.as_dict() == {"robot_1:outside_world": 1, "robot_1:non_finite": 1,
                                         "pose:unknown_sender": 1}
    core.on_command(0, cmd(7, (1.0, 0.0)), 0.2)        # real time: the step stamp does not matter
    s1 = states(core.on_rate_timer(0.5))[0]
    assert s1.positions_m[0, 0] == pytest.approx(core.setup.start_m[0, 0] + 0.5 * 1.0)
    assert np.array_equal(s1.positions_m[1], [256.0, 20.0])
    core.on_timer(1.2)
    assert core.book.died == {1: 1} and not states(core.on_rate_timer(1.5))[0].live[1]


def test_a_slow_start_logs_every_ten_seconds_which_side_of_discovery_lags():
    from world_sim.effects import LogLine
    from world_sim.sim_core import WAITING_LOG_EVERY_S
    cfg = small_cfg()
    n = cfg.robots.num_robots
    core = SimCore(cfg, RID, 100.0)
    core.on_status(status(0), 100.0)
    ends = Endpoints([1] * n, [1] * n, [1] * (n - 1) + [0], n, info_subscribers=1)

    def lines(now):
        return [e.text for e in core.on_timer(now, ends) if isinstance(e, LogLine)]
    assert lines(100.0 + WAITING_LOG_EVERY_S - 0.1) == []
    logged = lines(100.0 + WAITING_LOG_EVERY_S)
    assert logged == [f"waiting 10 s: 1 of {n} robots ready; matched cmd_vel {n}/{n}, pose {n}/{n}, "
                      f"observation {n - 1}/{n}, tick readers {n}, world info readers 1"], logged
    assert lines(100.0 + 1.5 * WAITING_LOG_EVERY_S) == []                # once per period
    assert len(lines(100.0 + 2 * WAITING_LOG_EVERY_S)) == 1
    assert not core.started
