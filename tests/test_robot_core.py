"""robot_node.core: the robot's behaviour as a pure state machine, driven by hand (no rclpy, no DDS).

Cores of a small swarm are wired to each other in-process (one core's beacons and packets fed to the
others) and world_sim's messages are built here; time is passed in, so timeouts need no sleeping.
"""
import array

import numpy as np
import pytest
import torch

from coverage_interfaces.msg import Beacon, DualWeights, FieldObservation, GnnPacket, StepTick, WorldInfo
from rclpy.serialization import serialize_message
from geometry_msgs.msg import PoseStamped
from robot_node import core as rcore
from robot_node.controllers import decentralized_goal
from robot_node.gnn_exchange import Packet
from robot_node.lpac import LpacPolicy
from world_sim import bus_validation as bv
from world_sim.config import load_config
from world_sim.scenario import EpisodeSetup
from world_sim.beacon_cells import BeaconGrid
from world_sim.lockstep import stamp_of_step
from world_sim.sensing import ObservationMaps, position_to_pixel, sense
from world_sim.world import comm_adjacency, goal_velocity, integrate

RUN = 0x5EED_0001
N, STEPS = 3, 30
SMALL = {"world.size_m": 256.0, "sensing.local_map_px": 128, "sensing.cnn_map_px": 16, "comm.comm_radius_m": 96.0,
         "robots.num_robots": N, "episode.num_steps": STEPS, "dual.period_steps": 10, "runtime.run_id": RUN}
START = np.array([[60.0, 60.0], [120.0, 80.0], [200.0, 200.0]])     # 0-1 in range, 2 isolated
FULL = rcore.Discovery(1, 1, 1, 1, N, 1)


def _cfg(**overrides):
    return load_config(None, {**SMALL, **overrides})


def _policy(cfg, seed=0):
    torch.manual_seed(seed)
    policy = LpacPolicy.new(cfg)
    policy.net.action_std.fill_(10.0)      # random weights, actions that saturate: robots move
    return policy


# -- world_sim's side, built by hand -----------------------------------------------------------------
def info_msg(cfg, run_id=RUN, **overrides):
    fields = dict(run_id=run_id, seed=cfg.episode.seed, formulation=cfg.dual.formulation,
                  num_robots=cfg.robots.num_robots, num_fields=cfg.fields.num_fields, size_m=cfg.world.size_m,
                  resolution_m_per_px=cfg.world.resolution_m_per_px, comm_radius_m=cfg.comm.comm_radius_m,
                  dt_s=cfg.dynamics.dt_s, cost_ref_m2=1.0)
    return WorldInfo(**{**fields, **overrides})


def tick_msg(step, live=tuple(range(N)), run_id=RUN, num_steps=STEPS, positions=START, cfg=None):
    """world_sim's tick; with beacon_mode cells (the default) it lists each live robot's beacon cell."""
    cfg = cfg or _cfg()
    cells = [] if cfg.runtime.beacon_mode != "cells" else [0] * len(live) if not set(live) <= set(range(N)) \
        else BeaconGrid.from_config(cfg).cells_of(np.asarray(positions)[list(live)]).tolist()
    return StepTick(run_id=run_id, step=step, num_steps=num_steps, live=list(live), lockstep=True, cells=cells)


def pose_msg(cfg, step, p):
    m = PoseStamped()
    m.header.stamp.sec, m.header.stamp.nanosec = stamp_of_step(step, cfg.dynamics.dt_s)
    m.pose.position.x, m.pose.position.y = float(p[0]), float(p[1])
    return m


def obs_msg(cfg, fields, robot, step, p, run_id=RUN):
    obs = sense(fields, position_to_pixel(p, cfg.world.resolution_m_per_px, cfg.world.size_px),
                cfg.sensing.sensor_window_px)
    m, h, w = obs.values.shape
    msg = FieldObservation(run_id=run_id, robot=bv.ns(robot), step=step, origin_col_px=obs.origin_col_px,
                           origin_row_px=obs.origin_row_px, resolution_m_per_px=cfg.world.resolution_m_per_px,
                           width_px=w, height_px=h, num_fields=m)
    msg.values = array.array("f", obs.values.ravel().tobytes())
    msg.inside_world = obs.inside_world.astype(np.uint8).tobytes()
    return msg, obs


def weights_msg(cfg, k, lambdas, run_id=RUN):
    return DualWeights(run_id=run_id, valid_from_step=k * cfg.dual.period_steps, formulation=cfg.dual.formulation,
                       lambdas=[float(x) for x in lambdas], update_index=k)


def beacon_msg(robot, step, p, run_id=RUN):
    return Beacon(run_id=run_id, sender=bv.ns(robot), robot_id=robot, step=step, x_m=float(p[0]), y_m=float(p[1]))


def packet_msg(pkt, run_id=RUN):
    m = GnnPacket(run_id=run_id, sender=bv.ns(pkt.sender), step=pkt.step, mode=pkt.mode, layer=pkt.layer,
                  hop=pkt.hop, sender_degree=pkt.degree, sender_x_m=float(pkt.position[0]),
                  sender_y_m=float(pkt.position[1]))
    m.features = array.array("f", np.asarray(pkt.features, np.float32).tobytes())
    return m


def packet_cdr(pkt, run_id=RUN):
    return serialize_message(packet_msg(pkt, run_id))


def of(effects, kind):
    return [e for e in effects if isinstance(e, kind)]


class Swarm:
    """N cores wired in-process: what one publishes reaches the others (``drop(src, dst)`` cuts a GNN link)."""

    def __init__(self, cfg, controller="dcvt", policy=None, robots=range(N), now=0.0, drop=lambda src, dst: False,
                 cdr=False):
        self.cfg, self.now, self.drop = cfg, now, drop
        self.packet = packet_cdr if cdr else packet_msg       # cdr: as the lean path's raw subscriptions
        self.fields = EpisodeSetup.make(cfg).world.fields
        self.cores = {i: rcore.RobotCore(cfg, i, controller, policy, trace_inputs=True, now=now) for i in robots}
        self.effects = {i: [] for i in self.cores}
        self.lambdas = np.full(cfg.fields.num_fields, 1.0 / cfg.fields.num_fields)
        self.beacon_log = []           # (sender, PublishBeacon): every beacon, for late cell subscribers

    def deliver(self, i, effects):
        """Record core i's effects and carry out its beacons and packets (breadth first); a beacon on a
        cell topic reaches the cores subscribed to that cell."""
        queue = [(i, e) for e in effects]
        while queue:
            src, e = queue.pop(0)
            self.effects[src].append(e)
            if isinstance(e, rcore.PublishBeacon):
                self.beacon_log.append((src, e))
            elif isinstance(e, rcore.BeaconCells):       # latched: a new reader gets the writers' history
                c = self.cores[src]
                queue += [(src, x) for s, b in self.beacon_log if b.cell in e.cells and b.step >= (c.cur or 0)
                          for x in c.on_beacon(beacon_msg(s, b.step, b.position), self.now)]
            for j, c in self.cores.items():
                if isinstance(e, rcore.PublishBeacon) and (e.cell is None or e.cell in c.beacon_cells):
                    queue += [(j, x) for x in c.on_beacon(beacon_msg(src, e.step, e.position), self.now)]
                elif isinstance(e, rcore.PublishPacket) and j != src and src in c.subs and not self.drop(src, j):
                    queue += [(j, x) for x in c.on_packet(src, self.packet(e.packet), self.now)]

    def feed(self, i, handler, msg):
        self.deliver(i, getattr(self.cores[i], handler)(msg, self.now))

    def start(self, discovery=FULL):
        for i, c in self.cores.items():
            self.feed(i, "on_world_info", info_msg(self.cfg))
            self.feed(i, "on_weights", weights_msg(self.cfg, 0, self.lambdas))
            self.deliver(i, c.on_timer(self.now, discovery))

    def world_step(self, step, positions, live=tuple(range(N)), observe=True):
        """world_sim's messages of one step, in its publishing order: tick, pose, observation."""
        for i in self.cores:
            self.feed(i, "on_tick", tick_msg(step, live, positions=positions, cfg=self.cfg))
        for i in self.cores:
            self.feed(i, "on_pose", pose_msg(self.cfg, step, positions[i]))
        for i in self.cores:
            if observe:
                self.feed(i, "on_observation", obs_msg(self.cfg, self.fields, i, step, positions[i])[0])

    def timer(self, dt_s, discovery=FULL):
        self.now += dt_s
        for i, c in self.cores.items():
            self.deliver(i, c.on_timer(self.now, discovery))

    def commands(self, i):
        return {e.step: e.velocity for e in of(self.effects[i], rcore.PublishCommand)}

    def traces(self, i):
        return {e.record["step"]: e.record for e in of(self.effects[i], rcore.Trace) if not e.record.get("final")}


# -- readiness ---------------------------------------------------------------------------------------
def test_ready_only_with_world_info_and_every_endpoint_matched():
    cells = rcore.RobotCore(_cfg(), 0, "dcvt")        # beacon_mode cells: no beacon writer is known yet
    cells.on_world_info(info_msg(_cfg()), 1.0)
    assert of(cells.on_timer(2.0, rcore.Discovery(1, 1, 1, 1, 0, 1)), rcore.AnnounceReady)
    cfg = _cfg(**{"runtime.beacon_mode": "all"})         # one topic: every robot's beacon writer
    c = rcore.RobotCore(cfg, 0, "dcvt")
    assert not of(c.on_timer(1.0, FULL), rcore.AnnounceReady)           # no WorldInfo yet
    c.on_world_info(info_msg(cfg), 1.0)
    for d in (rcore.Discovery(1, 1, 1, 1, N - 1, 1), rcore.Discovery(1, 1, 0, 1, N, 1),
              rcore.Discovery(1, 1, 1, 1, N, 0)):
        assert not of(c.on_timer(2.0, d), rcore.AnnounceReady) and not c.ready, d
    assert len(of(c.on_timer(3.0, FULL), rcore.AnnounceReady)) == 1 and c.ready
    assert not of(c.on_timer(4.0, FULL), rcore.AnnounceReady)            # once


def test_the_timer_polls_fast_until_ready_then_at_a_tenth_of_the_shortest_timeout():
    """Idle wake-ups cost CPU (~5 ms per second at 10 Hz): a ready robot only checks its timeouts."""
    cfg = _cfg()
    c = rcore.RobotCore(cfg, 0, "dcvt")
    assert c.timer_period_s == rcore.STARTUP_POLL_S == 0.1
    c.on_world_info(info_msg(cfg), 1.0)
    c.on_timer(2.0, FULL)
    rt = cfg.runtime
    assert c.ready and c.timer_period_s == 0.5 == min(rt.round_timeout_s, rt.packet_timeout_s, rt.dual_wait_s) / 10
    slow = _cfg(**{"runtime.round_timeout_s": 60.0, "runtime.packet_timeout_s": 60.0, "runtime.dual_wait_s": 20.0,
                   "runtime.renew_after_s": 30.0})
    s = rcore.RobotCore(slow, 0, "dcvt")
    s.on_world_info(info_msg(slow), 1.0)
    s.on_timer(2.0, FULL)
    assert s.ready and s.timer_period_s == rcore.TIMEOUT_POLL_MAX_S == 2.0       # not 3 s: at most 2 s
    renewing = _cfg(**{"runtime.renew_after_s": 3.0})                           # a renewal is a deadline too
    assert rcore.RobotCore(renewing, 0, "dcvt").timeout_poll_s == 0.3
    quick = _cfg(**{"runtime.round_timeout_s": 0.4, "runtime.packet_timeout_s": 0.4, "runtime.dual_wait_s": 2.0})
    q = rcore.RobotCore(quick, 0, "dcvt")
    assert q.timer_period_s == 0.1                # 0.4 / 4: as fast as before while discovery is polled
    q.on_world_info(info_msg(quick), 1.0)
    q.on_timer(2.0, FULL)
    assert q.ready and abs(q.timer_period_s - 0.04) < 1e-12


def test_a_timeout_checked_at_the_slow_period_fires_at_most_one_period_late():
    cfg = _cfg(**{"runtime.beacon_mode": "all"})
    sw = Swarm(cfg, robots=(0, 1))               # robot 2 is live but its process is silent
    sw.start()
    sw.world_step(0, START)
    sw.timer(cfg.runtime.first_round_timeout_s + 1)
    sw.world_step(1, START)                      # a later step: round_timeout_s, polled every period
    period, waited = sw.cores[0].timer_period_s, 0.0
    assert period == 0.5
    while 1 not in sw.commands(0):
        sw.timer(period)
        waited += period
        assert waited <= cfg.runtime.round_timeout_s + period
    assert waited > cfg.runtime.round_timeout_s


def test_unbound_robot_binds_the_run_of_the_first_valid_world_info_and_drops_others():
    cfg = _cfg(**{"runtime.run_id": 0})
    c = rcore.RobotCore(cfg, 0, "dcvt")
    c.on_tick(tick_msg(0, run_id=99), 0.0)            # held: latched inputs may come before WorldInfo
    c.on_tick(tick_msg(0, run_id=7), 0.0)             # held too, then found foreign
    assert not c.ticks and not c.rejections.counts
    c.on_world_info(info_msg(cfg, run_id=99), 0.0)
    assert c.run_id == 99 and 0 in c.ticks and c.rejections.counts[("world_sim", "foreign_run")] == 1
    c.on_world_info(info_msg(cfg, run_id=5), 0.0)                       # another run's world_sim
    c.on_tick(tick_msg(1, run_id=5), 0.0)
    assert c.run_id == 99 and c.rejections.counts[("world_sim", "foreign_run")] == 3 and 1 not in c.ticks


def test_an_unbound_robot_holds_a_bounded_number_of_messages():
    cfg = _cfg(**{"runtime.run_id": 0})
    c = rcore.RobotCore(cfg, 0, "dcvt")
    for _ in range(rcore.HOLD_UNBOUND + 5):
        c.on_tick(tick_msg(0, run_id=99), 0.0)
    assert len(c._unbound) == rcore.HOLD_UNBOUND and c.rejections.counts[("bus", "unbound_run")] == 5


# -- a whole lockstep step equals the in-process controller --------------------------------------------
def _reference_dcvt(cfg, fields, positions_by_step, lambdas):
    """The in-process decentralized CVT: each robot's own maps, its in-range neighbours' positions."""
    maps = [ObservationMaps(cfg.fields.num_fields, cfg.world.size_px, cfg.sensing.local_map_px // 2)
            for _ in range(N)]
    out = []
    for p in positions_by_step:
        adj = comm_adjacency(p, cfg.comm.comm_radius_m)
        v = np.zeros((N, 2))
        for i in range(N):
            maps[i].integrate(sense(fields, position_to_pixel(p[i], cfg.world.resolution_m_per_px, cfg.world.size_px),
                                    cfg.sensing.sensor_window_px))
            goal = decentralized_goal(maps[i], p[i], p[adj[i]], lambdas, cfg)
            v[i] = goal_velocity(p[i][None], goal[None], cfg)[0]
        out.append(v)
    return out


def test_lockstep_dcvt_steps_equal_the_in_process_controller_bit_for_bit():
    cfg = _cfg()
    sw = Swarm(cfg)
    sw.start()
    positions = [START.copy()]
    for t in range(3):
        sw.world_step(t, positions[t])
        v = np.array([sw.commands(i)[t] for i in range(N)])
        positions.append(integrate(positions[t], v, cfg))
    ref = _reference_dcvt(cfg, sw.fields, positions[:3], sw.lambdas)
    for t in range(3):
        np.testing.assert_array_equal(np.array([sw.commands(i)[t] for i in range(N)]), ref[t])
    assert np.abs(ref[0]).max() > 0.1                      # they move: equality is not trivial
    tr = sw.traces(0)
    assert tr[0]["neighbours"] == [1] and tr[0]["subs"] == [1] and tr[0]["weights"] == sw.lambdas.tolist()
    assert set(tr[0]) >= {"step", "pos", "neighbours", "subs", "max_sub_dist", "sub_created", "sub_dropped",
                          "used_packets", "dropped", "weights", "action", "missing_links", "bad_input",
                          "map_seen_px", "beacon_s", "step_s", "round_s", "io"}
    assert all(c.phase is rcore.Phase.IDLE and c.last_done == 2 for c in sw.cores.values())


def test_lockstep_waits_for_the_due_dual_update_and_the_wait_timeout_keeps_the_last_weights():
    cfg = _cfg()
    sw = Swarm(cfg)
    sw.start()
    p = START.copy()
    for t in range(10):
        sw.world_step(t, p)
    assert all(len(sw.commands(i)) == 10 for i in range(N))
    sw.world_step(10, p)                                        # update 1 is due at step 10: not sent
    assert all(10 not in sw.commands(i) and sw.cores[i].phase is rcore.Phase.WEIGHTS for i in range(N))
    sw.timer(cfg.runtime.dual_wait_s * 0.9)
    assert all(10 not in sw.commands(i) for i in range(N))
    sw.timer(cfg.runtime.dual_wait_s * 0.2)
    assert all(10 in sw.commands(i) for i in range(N))
    rec = sw.traces(0)[10]
    assert rec["weights"] == sw.lambdas.tolist() and rec["dropped"]["dual_wait_timeout"] == 1
    # a due update that arrives in time is used
    new = np.array([0.4, 0.3, 0.2, 0.1])
    sw.world_step(11, p)
    assert 11 not in sw.commands(0)                             # update 1 still due: waits again
    for i in range(N):
        sw.feed(i, "on_weights", weights_msg(cfg, 1, new))
    assert sw.traces(0)[11]["weights"] == new.tolist() and sw.traces(0)[11]["dropped"]["dual_wait_timeout"] == 1
    sw2 = Swarm(cfg)
    sw2.start()
    for t in range(10):
        sw2.world_step(t, p)
    for i in range(N):
        sw2.feed(i, "on_weights", weights_msg(cfg, 1, new))
    sw2.world_step(10, p)
    assert sw2.traces(0)[10]["weights"] == new.tolist() and "dual_wait_timeout" not in sw2.traces(0)[10]["dropped"]


def test_beacon_cells_wait_only_for_the_robots_in_the_block():
    # robot 2 is live but silent, two cells away (97 m cells: a one-step subscription lead)
    sw = Swarm(_cfg(**{"runtime.subscription_lead_steps": 1}), robots=(0, 1))
    sw.start()
    sw.world_step(0, START)
    assert list(sw.commands(0)) == [0] and sw.traces(0)[0]["neighbours"] == [1]
    # weights, tick, pose, observation; its own beacon and robot 1's (robot 2's cell is not subscribed)
    assert sw.traces(0)[0]["io"] == {"world_in": 4, "beacons_out": 1, "beacons_in": 2}
    # 97 m cells (r_c + 2 v_max dt) on the 256 m world: 3 x 3; robot 0 in cell 0 (corner), robot 1 in cell 1
    assert sw.cores[0].beacon_cells == {0, 1, 3, 4} and sw.cores[1].beacon_cells == {0, 1, 2, 3, 4, 5}


def test_beacon_timeout_acts_without_the_silent_robot():
    cfg = _cfg(**{"runtime.beacon_mode": "all"})
    sw = Swarm(cfg, robots=(0, 1))               # robot 2 is live but its process is silent
    sw.start()
    sw.world_step(0, START)
    assert not sw.commands(0) and sw.cores[0].phase is rcore.Phase.BEACON
    sw.timer(cfg.runtime.round_timeout_s + 1)    # step 0 waits first_round_timeout_s (discovery)
    assert not sw.commands(0)
    sw.timer(cfg.runtime.first_round_timeout_s)
    assert 0 in sw.commands(0) and 0 in sw.commands(1)
    assert sw.traces(0)[0]["dropped"]["beacon_timeout"] == 1 and sw.traces(0)[0]["neighbours"] == [1]
    assert any("no beacon from robots [2]" in e.text for e in of(sw.effects[0], rcore.Log))
    sw.world_step(1, START)                      # a later step: round_timeout_s
    sw.timer(cfg.runtime.round_timeout_s * 0.9)
    assert 1 not in sw.commands(0)
    sw.timer(cfg.runtime.round_timeout_s * 0.2)
    assert 1 in sw.commands(0)


def test_a_beacon_reader_missing_a_live_peer_is_renewed_with_doubling_gaps():
    """A reader that DDS never matched with a peer's writer (seen at 32 robots: a robot's new cell writer
    was never matched by one reader in its block) is re-created after renew_after_s of the wait, then
    after 3x and 7x (each renewal restarts matching), so discovery runs again; once the beacon comes,
    the step goes on.  Step 0 (every reader new) starts at 3x: seen across namespaced hosts, one cell
    reader never matched at step 0, and the launcher stopped the run after 60 s without progress."""
    lead1 = {"runtime.subscription_lead_steps": 1}      # 97 m cells
    cfg = _cfg(**{"runtime.renew_after_s": 2.0}, **lead1)
    rt = cfg.runtime
    assert rt.round_timeout_s == 5.0
    sw = Swarm(cfg, robots=(0, 1))               # robot 2 is live and in robot 0's block, but silent
    pos = np.array([[60.0, 60.0], [120.0, 80.0], [100.0, 100.0]])       # cells 0, 1, 4 (97 m cells)
    renewals = lambda i: len(of(sw.effects[i], rcore.RenewSubscriptions))   # noqa: E731
    sw.start()
    sw.world_step(0, pos)
    sw.timer(5.9)                                # step 0: nothing at 2 s, discovery's long wait
    assert renewals(0) == 0 and 0 not in sw.commands(0)
    sw.timer(0.2)                                # 6.1 s: the first renewal, then 14 s, 30 s, ...
    assert renewals(0) == 1 and 0 not in sw.commands(0)
    sw.timer(7.8)
    assert renewals(0) == 1
    sw.timer(0.2)
    assert renewals(0) == 2 and 0 not in sw.commands(0)
    sw.timer(rt.first_round_timeout_s)           # one timer call: one more renewal, then the timeout
    assert renewals(0) == 3 and 0 in sw.commands(0)
    assert set(of(sw.effects[0], rcore.RenewSubscriptions)) == {rcore.RenewSubscriptions(cells=frozenset({4}))}
    assert sw.traces(0)[0]["io"]["subscriptions_renewed"] == 3
    at0 = {i: renewals(i) for i in (0, 1)}
    renewals = lambda i: len(of(sw.effects[i], rcore.RenewSubscriptions)) - at0[i]   # noqa: E731
    pos[0] = [100.0, 60.0]                       # robot 0 enters cell 1: new cells, so the long wait
    sw.world_step(1, pos)
    assert sw.cores[0].beacon_cells_step == 1 and 4 in sw.cores[0].beacon_cells
    sw.timer(1.9)
    assert renewals(0) == 0
    sw.timer(0.2)                                # 2.1 s: the first renewal
    assert renewals(0) == 1 and renewals(1) == 1 and 1 not in sw.commands(0)
    sw.timer(3.8)                                # 5.9 s: robot 1 (no new cells) has acted without robot 2
    assert renewals(0) == 1 and 1 in sw.commands(1)
    sw.timer(0.2)                                # 6.1 s: robot 0's second renewal
    assert renewals(0) == 2 and 1 not in sw.commands(0)
    sw.timer(8.0)                                # 14.1 s: the third
    assert renewals(0) == 3 and 1 not in sw.commands(0)
    assert set(of(sw.effects[0], rcore.RenewSubscriptions)) == {rcore.RenewSubscriptions(cells=frozenset({4}))}
    assert sum("renewing those subscriptions" in e.text for e in of(sw.effects[0], rcore.Log)) == 2  # a line a step
    sw.feed(0, "on_beacon", beacon_msg(2, 1, pos[2]))        # the renewed reader gets the latched beacon
    assert 1 in sw.commands(0)
    rec = sw.traces(0)[1]
    assert rec["io"]["subscriptions_renewed"] == 3
    assert rec["dropped"]["beacon_timeout"] == sw.traces(0)[0]["dropped"]["beacon_timeout"] == 1   # step 0's
    assert renewals(1) == 1
    assert set(of(sw.effects[1], rcore.RenewSubscriptions)) == {rcore.RenewSubscriptions(cells=frozenset({4}))}
    assert sw.traces(1)[1]["dropped"]["beacon_timeout"] == 2 and sw.traces(1)[1]["neighbours"] == [0]
    # renew_after_s 0: never
    quiet = Swarm(_cfg(**{"runtime.renew_after_s": 0.0}, **lead1), robots=(0, 1))
    quiet.start()
    quiet.world_step(0, pos)
    quiet.timer(rt.first_round_timeout_s + 1)
    quiet.world_step(1, pos)
    quiet.timer(rt.round_timeout_s + 1)
    assert 1 in quiet.commands(0) and not of(quiet.effects[0], rcore.RenewSubscriptions)


# -- LPAC: exact GNN rounds, packet timeout ------------------------------------------------------------
def _lpac_at_step_0(**swarm_options):
    cfg = _cfg()
    policy = _policy(cfg)
    sw = Swarm(cfg, "lpac", policy, **swarm_options)
    sw.start()
    sw.world_step(0, START)
    return cfg, policy, sw


def test_lpac_cores_equal_the_staged_network_and_subscribe_within_the_margin():
    cfg, policy, sw = _lpac_at_step_0()
    recs = [sw.traces(i)[0] for i in range(N)]
    inputs = np.array([r["input"] for r in recs], np.float32).reshape(N, 4, 16, 16)
    adj = comm_adjacency(START, cfg.comm.comm_radius_m)
    np.testing.assert_array_equal(np.array([sw.commands(i)[0] for i in range(N)]), policy.act_staged(inputs, adj))
    rounds = cfg.model.gnn_layers * cfg.model.gnn_hops
    assert [r["used_packets"] for r in recs] == [rounds, rounds, 0]
    assert recs[0]["subs"] == [1] and recs[1]["subs"] == [0] and recs[2]["subs"] == []
    assert of(sw.effects[0], rcore.Subscribe) == [rcore.Subscribe(1)]


def test_lpac_cores_with_the_fine_crop_equal_the_batched_network_on_the_swarms_inputs():
    """sensing.fine_map_px 32 (6 input channels): each core's traced input is the batched
    ``swarm_inputs`` row of its own maps, bit for bit, and the decentralised actions (exact GNN rounds
    over packets) equal the batched forward to 1e-5, step after step."""
    from robot_node.perception import swarm_inputs
    cfg = _cfg(**{"sensing.fine_map_px": 32})
    policy = _policy(cfg)
    assert policy.net.in_channels == 6
    sw = Swarm(cfg, "lpac", policy)
    sw.start()
    pos = START.copy()
    for step in range(3):
        sw.world_step(step, pos)                                   # each core integrates its observation, acts
        recs = [sw.traces(i)[step] for i in range(N)]
        inputs = np.array([r["input"] for r in recs], np.float32).reshape(N, 6, 16, 16)
        adj = comm_adjacency(pos, cfg.comm.comm_radius_m)
        own_maps = [sw.cores[i].maps for i in range(N)]
        np.testing.assert_array_equal(inputs, swarm_inputs(own_maps, pos, adj, sw.lambdas, cfg))
        assert inputs[:, 4].any() and (inputs[:, 4] != inputs[:, 0]).any()
        v = np.array([sw.commands(i)[step] for i in range(N)])
        np.testing.assert_allclose(v, policy.act_batched(inputs, adj), atol=1e-5, rtol=0)
        assert np.abs(v).max() > 0.1                              # the robots move: new crops next step
        pos = integrate(pos, v, cfg)


@pytest.mark.parametrize("gnn_mode", ["exact", "delayed"])
def test_lpac_cores_with_wider_messages_equal_the_batched_network(gnn_mode):
    """model.cnn_feature_dim 48 (wider first-layer GNN messages, config/lpac_wide_messages.toml's
    kind): the cores' packets carry the wider hop values and their actions equal the batched forward
    (exact) or the delayed graph filter (delayed) to 1e-5, step after step."""
    from robot_node.perception import swarm_inputs
    cfg = _cfg(**{"model.cnn_feature_dim": 48, "runtime.gnn_mode": gnn_mode})
    policy = _policy(cfg)
    sw = Swarm(cfg, "lpac", policy)
    sw.start()
    assert sw.cores[0].widths[0] == 48
    pos, previous = START.copy(), None
    for step in range(3):
        adj = comm_adjacency(pos, cfg.comm.comm_radius_m)
        sw.world_step(step, pos)
        inputs = swarm_inputs([sw.cores[i].maps for i in range(N)], pos, adj, sw.lambdas, cfg)
        v = np.array([sw.commands(i)[step] for i in range(N)])
        if gnn_mode == "exact":
            want = policy.act_batched(inputs, adj)
        else:
            want, previous = policy.act_delayed(inputs, adj, previous)
        np.testing.assert_allclose(v, want, atol=1e-5, rtol=0)
        pos = integrate(pos, v, cfg)
    assert np.abs(v).max() > 0.1


def test_cdr_packets_give_the_same_commands_bit_for_bit_and_malformed_ones_are_counted():
    """runtime.packet_path lean: the cores take the packets as CDR bytes (raw subscriptions) and act
    exactly as on the typed messages; bytes that are no GnnPacket are dropped as malformed_cdr."""
    cfg = _cfg()
    policy = _policy(cfg)
    runs = {}
    for cdr in (False, True):
        sw = Swarm(cfg, "lpac", policy, cdr=cdr)
        sw.start()
        pos = START.copy()
        for step in range(3):
            sw.world_step(step, pos)
            v = np.array([sw.commands(i)[step] for i in range(N)])
            pos = integrate(pos, v, cfg)
        runs[cdr] = (sw, np.array([[sw.commands(i)[t] for t in range(3)] for i in range(N)]))
    np.testing.assert_array_equal(runs[True][1], runs[False][1])
    assert np.abs(runs[True][1]).max() > 0.1
    sw = runs[True][0]
    c0 = sw.cores[0]
    good = packet_cdr(Packet(1, c0.cur or 0, 0, 0, 1, START[1], np.zeros(c0.widths[0], np.float32)))
    for bad in (good[:-3], b"\x00\x07" + good[2:], good + b"\x00" * 4, b""):
        of(c0.on_packet(1, bad, sw.now), rcore.Log)
    assert c0.dropped["malformed_cdr"] == 4


@pytest.mark.parametrize("silent_rounds", [2, 0])
def test_gnn_packet_timeout_goes_on_with_the_links_that_arrived(silent_rounds):
    """Each lost packet costs one packet timeout; after runtime.gnn_silent_rounds misses in a row the peer
    is not waited for in the step's later rounds (0: it is waited for in every round)."""
    cfg = _cfg(**{"runtime.gnn_silent_rounds": silent_rounds})
    sw = Swarm(cfg, "lpac", _policy(cfg), drop=lambda src, dst: (src, dst) == (1, 0))   # 1 -> 0 is lost
    sw.start()
    sw.world_step(0, START)
    c0 = sw.cores[0]
    assert c0.phase is rcore.Phase.GNN and 0 not in sw.commands(0)
    unmatched = rcore.Discovery(1, 1, 1, 1, N, 1, gnn={1: 0})
    sw.timer(cfg.runtime.packet_timeout_s + 1, unmatched)          # link not matched yet: waits longer
    assert 0 not in sw.commands(0) and c0.exchange.layer == 0
    rounds = cfg.model.gnn_layers * cfg.model.gnn_hops
    assert rounds > 2
    waits = silent_rounds or rounds
    matched = rcore.Discovery(1, 1, 1, 1, N, 1, gnn={1: 1})
    for _ in range(waits):
        assert 0 not in sw.commands(0)
        sw.timer(cfg.runtime.packet_timeout_s + 0.01, matched)
    assert 0 in sw.commands(0)
    rec = sw.traces(0)[0]
    assert rec["missing_links"] == {"robot_1": rounds} and rec["used_packets"] == 0
    assert rec["bad_input"] == {"robot_1:lost_packet": waits}
    assert sum("dropped lost_packet input from robot_1" in e.text for e in of(sw.effects[0], rcore.Log)) == 1
    assert sum("robot_1 missed 2 GNN rounds in a row" in e.text
               for e in of(sw.effects[0], rcore.Log)) == (1 if silent_rounds else 0)
    assert sw.traces(1)[0]["used_packets"] == rounds                # 0 -> 1 arrived


def test_a_lost_delayed_packet_times_out_and_the_robot_acts_without_that_link():
    cfg = _cfg(**{"runtime.gnn_mode": "delayed"})
    sw = Swarm(cfg, "lpac", _policy(cfg), drop=lambda src, dst: (src, dst) == (1, 0))   # 1 -> 0 is lost
    sw.start()
    sw.world_step(0, START)
    assert 0 not in sw.commands(0) and 0 in sw.commands(1)
    sw.timer(cfg.runtime.packet_timeout_s + 0.01, rcore.Discovery(1, 1, 1, 1, N, 1, gnn={1: 1}))
    assert 0 in sw.commands(0)
    assert sw.traces(0)[0]["missing_links"] == {"robot_1": 1}


# -- joining, revival, real time -------------------------------------------------------------------------
def test_an_unmatched_gnn_link_is_renewed_while_it_waits_later_at_step_0():
    cut = {"on": False}
    cfg = _cfg(**{"runtime.renew_after_s": 2.0})
    sw = Swarm(cfg, "lpac", _policy(cfg), drop=lambda src, dst: cut["on"] and (src, dst) == (1, 0))
    sw.start()
    sw.world_step(0, START)
    assert 0 in sw.commands(0) and not of(sw.effects[0], rcore.RenewSubscriptions)
    cut["on"] = True                                  # step 1: robot 0's reader of /robot_1/gnn lost its match
    v = np.array([sw.commands(i)[0] for i in range(N)])
    sw.world_step(1, integrate(START, v, cfg))
    c0 = sw.cores[0]
    assert c0.phase is rcore.Phase.GNN and 1 not in sw.commands(0)
    unmatched = rcore.Discovery(1, 1, 1, 1, N, 1, gnn={1: 0})
    for k, dt in enumerate((2.1, 4.0)):               # renewals at 2 s and 6 s of the round's wait
        sw.timer(dt, unmatched)
        assert of(sw.effects[0], rcore.RenewSubscriptions) == [rcore.RenewSubscriptions(peers=frozenset({1}))] * (k + 1)
        assert c0.exchange.layer == 0 and c0.exchange.hop == 0     # still waiting (discovery's long timeout)
    sw.timer(cfg.runtime.packet_timeout_s, rcore.Discovery(1, 1, 1, 1, N, 1, gnn={1: 1}))
    assert len(of(sw.effects[0], rcore.RenewSubscriptions)) == 2    # matched: no renewal, the packet timeout
    assert {e.peers for e in of(sw.effects[1], rcore.RenewSubscriptions)} == {frozenset({0})}  # 1 waits on 0
    assert not of(sw.effects[2], rcore.RenewSubscriptions)          # isolated robot 2 waits for nobody
    # step 0 (every reader new, matching slowest): the schedule starts at 3x renew_after_s
    first = Swarm(cfg, "lpac", _policy(cfg), drop=lambda src, dst: (src, dst) == (1, 0))
    first.start()
    first.world_step(0, START)
    assert first.cores[0].phase is rcore.Phase.GNN and 0 not in first.commands(0)
    first.timer(5.9, unmatched)
    assert not of(first.effects[0], rcore.RenewSubscriptions)
    first.timer(0.2, unmatched)
    assert of(first.effects[0], rcore.RenewSubscriptions) == [rcore.RenewSubscriptions(peers=frozenset({1}))]
    assert first.cores[0].exchange.layer == 0 and 0 not in first.commands(0)


def test_the_timer_reads_the_dds_graph_only_when_a_decision_needs_it():
    """The node passes its discovery counts as a function (each count is a graph query): the core calls
    it while it is not ready, and in a GNN round with a missing link; never between steps, nor in a
    round whose packets are all in."""
    cfg = _cfg(**{"runtime.renew_after_s": 2.0})
    calls = []

    def counting(d):
        return lambda: calls.append(1) or d
    c = rcore.RobotCore(cfg, 0, "dcvt")
    c.on_world_info(info_msg(cfg), 1.0)
    c.on_timer(1.5, counting(rcore.Discovery()))
    assert not c.ready and len(calls) == 1
    c.on_timer(2.0, counting(FULL))
    assert c.ready and len(calls) == 2
    c.on_timer(2.5, counting(FULL))
    assert len(calls) == 2                      # ready and between steps: nothing to look up
    cut = {"on": False}
    sw = Swarm(cfg, "lpac", _policy(cfg), drop=lambda src, dst: cut["on"] and (src, dst) == (1, 0))
    sw.start()
    sw.world_step(0, START)
    del calls[:]
    sw.timer(0.5, counting(FULL))
    assert not calls                            # step 0 done by every robot
    cut["on"] = True
    sw.world_step(1, integrate(START, np.array([sw.commands(i)[0] for i in range(N)]), cfg))
    assert sw.cores[0].phase is rcore.Phase.GNN and sw.cores[0].exchange.missing() == [1]
    sw.timer(2.1, counting(rcore.Discovery(1, 1, 1, 1, N, 1, gnn={1: 0})))
    assert len(calls) == 2                      # robots 0 and 1 wait on each other's packets; 2 on nobody
    assert of(sw.effects[0], rcore.RenewSubscriptions) == [rcore.RenewSubscriptions(peers=frozenset({1}))]


def test_a_robot_started_mid_episode_joins_at_the_current_step_with_empty_maps():
    cfg = _cfg()
    sw = Swarm(cfg, robots=(0,))
    c = sw.cores[0]
    sw.feed(0, "on_world_info", info_msg(cfg))
    sw.feed(0, "on_weights", weights_msg(cfg, 1, sw.lambdas))
    sw.feed(0, "on_tick", tick_msg(14, live=(0,)))
    assert c.joined_at == 14 and c.last_done == 13
    sw.feed(0, "on_pose", pose_msg(cfg, 14, START[0]))
    sw.feed(0, "on_observation", obs_msg(cfg, sw.fields, 0, 14, START[0])[0])
    assert not sw.commands(0)                                       # not ready yet
    sw.deliver(0, c.on_timer(1.0, rcore.Discovery(1, 1, 1, 1, 1, 1)))
    assert list(sw.commands(0)) == [14]
    rec = sw.traces(0)[14]
    assert rec["map_seen_px"] == cfg.sensing.sensor_window_px ** 2 and rec["neighbours"] == []


def test_a_restarted_robot_goes_past_the_ticks_it_dropped_while_it_was_starting():
    """A restarted robot hears ticks before it is ready; past BUFFER_STEPS it drops the newest.  A
    lockstep tick comes once, so it goes on at the first step it holds, counted as lost_steps.  It used to
    wait for step 25 for the rest of the episode: test_restarted_robot_rejoins_with_fresh_maps
    [marked_dead_first] failed that way, its restarted robot stuck at the first tick it had dropped."""
    cfg = _cfg()
    sw = Swarm(cfg, robots=(0,))
    c = sw.cores[0]
    sw.feed(0, "on_world_info", info_msg(cfg))
    sw.feed(0, "on_weights", weights_msg(cfg, 2, sw.lambdas))
    first, lost = 5, range(5 + rcore.BUFFER_STEPS, 5 + rcore.BUFFER_STEPS + 3)
    for t in range(first, lost[-1] + 1):                         # marked dead: not live in these
        sw.feed(0, "on_tick", tick_msg(t, live=(1, 2)))
        sw.feed(0, "on_pose", pose_msg(cfg, t, START[0]))
    assert c.joined_at == first and sorted(c.ticks) == list(range(first, lost[0]))
    assert c.dropped["buffer_full"] == 2 * len(lost) and c.lost_ticks == set(lost)
    sw.deliver(0, c.on_timer(1.0, rcore.Discovery(1, 1, 1, 1, 1, 1)))     # ready now
    back = lost[-1] + 1                                          # world_sim takes it back here
    sw.feed(0, "on_tick", tick_msg(back, live=(0,)))
    sw.feed(0, "on_pose", pose_msg(cfg, back, START[0]))
    sw.feed(0, "on_observation", obs_msg(cfg, sw.fields, 0, back, START[0])[0])
    assert list(sw.commands(0)) == [back]
    assert c.dropped["lost_steps"] == len(lost) and not c.lost_ticks
    assert sum("ticks were dropped here" in e.text for e in of(sw.effects[0], rcore.Log)) == 1
    sw.feed(0, "on_tick", tick_msg(back + 1, live=(0,)))        # and steps on as before
    sw.feed(0, "on_pose", pose_msg(cfg, back + 1, START[0]))
    sw.feed(0, "on_observation", obs_msg(cfg, sw.fields, 0, back + 1, START[0])[0])
    assert list(sw.commands(0)) == [back, back + 1]


def test_marked_dead_robot_announces_ready_again_rate_limited():
    cfg = _cfg()
    sw = Swarm(cfg, robots=(0,))
    c = sw.cores[0]
    sw.start(rcore.Discovery(1, 1, 1, 1, N, 1))
    announced = lambda: len(of(sw.effects[0], rcore.AnnounceReady))    # noqa: E731
    assert announced() == 1                                          # readiness, for step 0
    sw.now += 10 * cfg.runtime.round_timeout_s
    sw.feed(0, "on_tick", tick_msg(0, live=(1, 2)))                  # dead in the step it announced for
    sw.feed(0, "on_pose", pose_msg(cfg, 0, START[0]))
    assert announced() == 1 and c.last_done == 0
    sw.now += cfg.runtime.round_timeout_s
    sw.feed(0, "on_tick", tick_msg(1, live=(1, 2)))
    sw.feed(0, "on_pose", pose_msg(cfg, 1, START[0]))
    assert announced() == 2
    for t in range(2, 6):                                            # still dead: not in the live set
        sw.feed(0, "on_tick", tick_msg(t, live=(1, 2)))
        sw.feed(0, "on_pose", pose_msg(cfg, t, START[0]))
    assert announced() == 2 and c.last_done == 5 and not sw.commands(0)     # within round_timeout_s
    sw.now += cfg.runtime.round_timeout_s
    for t in range(6, 12):
        sw.feed(0, "on_tick", tick_msg(t, live=(1, 2)))
        sw.feed(0, "on_pose", pose_msg(cfg, t, START[0]))
    assert announced() == 3                                          # once per round_timeout_s
    for k in range(20):                                              # a flood of the same tick: once per step
        sw.now += cfg.runtime.round_timeout_s
        sw.feed(0, "on_tick", tick_msg(11, live=(1, 2)))
    assert announced() == 3
    # revived from step 12 on: it acts
    sw.feed(0, "on_tick", tick_msg(12, live=(0, 1, 2)))
    sw.feed(0, "on_pose", pose_msg(cfg, 12, START[0]))
    sw.feed(0, "on_observation", obs_msg(cfg, sw.fields, 0, 12, START[0])[0])
    sw.feed(0, "on_weights", weights_msg(cfg, 1, sw.lambdas))
    assert c.phase is rcore.Phase.BEACON                            # waits for robot 1 (2: another block)
    for j in (1, 2):
        sw.feed(0, "on_beacon", beacon_msg(j, 12, START[j]))
    assert list(sw.commands(0)) == [12]


def test_real_time_aborts_a_step_when_a_newer_tick_comes():
    cfg = _cfg(**{"runtime.lockstep": False, "runtime.beacon_mode": "all"})
    sw = Swarm(cfg, robots=(0, 1))                # robot 2 silent: step 3 cannot finish its beacon round
    sw.start()
    sw.world_step(3, START)
    c = sw.cores[0]
    assert c.cur == 3 and c.phase is rcore.Phase.BEACON
    sw.world_step(5, START, live=(0, 1))         # the world moved on (steps 4 missed)
    assert c.dropped["aborted_steps"] == 1 and list(sw.commands(0)) == [5]
    sw.feed(0, "on_tick", tick_msg(4, live=(0, 1)))     # an older tick is not acted on
    assert list(sw.commands(0)) == [5] and c.last_done == 5


# -- the trust boundary ------------------------------------------------------------------------------
def test_a_forged_world_info_is_rejected_and_counted_never_raised():
    cfg = _cfg()
    sw = Swarm(cfg)
    sw.start()
    for t in range(3):
        sw.world_step(t, START)
    for i in range(N):
        sw.feed(i, "on_world_info", info_msg(cfg, num_robots=N + 1))
        sw.feed(i, "on_world_info", info_msg(cfg, cost_ref_m2=float("nan")))
    sw.world_step(3, START)
    for i in range(N):
        assert 3 in sw.commands(i)
        bad = sw.traces(i)[3]["bad_input"]
        assert bad == {"world_sim:config_mismatch": 1, "world_sim:bad_cost_ref": 1}, bad


def test_a_tick_past_the_episode_is_rejected_and_the_robot_acts_on_the_next_real_tick():
    for lockstep in (True, False):
        cfg = _cfg(**{"runtime.lockstep": lockstep})
        sw = Swarm(cfg)
        sw.start()
        sw.world_step(0, START)
        for i in range(N):
            sw.feed(i, "on_tick", tick_msg(10 ** 9))
            sw.feed(i, "on_tick", tick_msg(1 + bv.TICK_JUMP_STEPS + 1))      # a jump across the episode
        sw.world_step(1, START)
        for i in range(N):
            assert sorted(sw.commands(i)) == [0, 1], (lockstep, i)
            bad = sw.traces(i)[1]["bad_input"]
            assert bad == {"world_sim:step_out_of_range": 1, "world_sim:future_step": 1}, bad
            assert max(sw.cores[i].ticks, default=0) <= 1


def test_foreign_run_messages_are_dropped_and_counted():
    cfg = _cfg()
    sw = Swarm(cfg)
    sw.start()
    other = RUN + 1
    obs, _ = obs_msg(cfg, sw.fields, 0, 0, START[0], run_id=other)
    sw.feed(0, "on_tick", tick_msg(0, run_id=other))
    sw.feed(0, "on_observation", obs)
    sw.feed(0, "on_weights", weights_msg(cfg, 0, [1, 0, 0, 0], run_id=other))
    sw.feed(0, "on_beacon", beacon_msg(1, 0, START[2], run_id=other))
    c = sw.cores[0]
    assert not c.ticks and not c.obs_steps and c.maps.seen.sum() == 0 and not c.beacons
    sw.world_step(0, START)
    rec = sw.traces(0)[0]
    assert rec["bad_input"] == {"world_sim:foreign_run": 1, "observation:foreign_run": 1,
                                "dual_coordinator:foreign_run": 1, "robot_1:foreign_run": 1}, rec["bad_input"]
    assert rec["neighbours"] == [1] and rec["weights"] == sw.lambdas.tolist()


def test_a_flood_of_future_packets_and_beacons_does_not_grow_the_buffers():
    cfg, _, sw = _lpac_at_step_0()
    c = sw.cores[0]
    width = c.widths[0]
    for step in range(1, STEPS + 1):
        for layer in range(cfg.model.gnn_layers):
            for k in range(20):                   # re-sent copies of every round
                m = GnnPacket(run_id=RUN, sender="robot_1", step=step, mode=0, layer=layer, hop=0,
                              sender_degree=1, sender_x_m=100.0, sender_y_m=100.0)
                m.features = array.array("f", [0.5] * (width if layer == 0 else c.widths[layer]))
                c.on_packet(1, m, sw.now)
        for j in (1, 2):
            c.on_beacon(beacon_msg(j, step, START[j]), sw.now)
    ahead = bv.FUTURE_STEPS
    assert set(c.gnn_buffer) <= set(range(1, 2 + ahead)) and set(c.beacons) <= set(range(1, 2 + ahead))
    assert sum(len(b) for b in c.gnn_buffer.values()) <= (ahead + 1) * cfg.model.gnn_layers
    assert c.rejections.counts[("robot_1", "future_step")] > 0 and c.dropped["duplicate"] > 0
    # and the robot goes on: step 1 acts (the buffered forged packets are dropped by the exchange)
    sw.world_step(1, START)
    assert all(1 in sw.commands(i) for i in range(N))
    m.step = 1                                                      # a packet of a step already done
    c.on_packet(1, m, sw.now)
    assert c.rejections.counts[("robot_1", "stale_step")] == 1
    # with the step not known yet (nothing done), a future flood is capped by the buffer size
    for order in (range(1, STEPS + 1), range(STEPS, 0, -1)):
        fresh = rcore.RobotCore(cfg, 0, "dcvt")
        fresh.on_world_info(info_msg(cfg), 0.0)
        for step in order:
            fresh.on_beacon(beacon_msg(1, step, START[1]), 0.0)
            fresh.on_pose(pose_msg(cfg, step, START[0]), 0.0)
        for buffer in (fresh.beacons, fresh.poses):                 # the nearest steps are kept
            assert sorted(buffer) == list(range(1, rcore.BUFFER_STEPS + 1)), (list(order)[0], sorted(buffer))
        over = STEPS - rcore.BUFFER_STEPS
        assert fresh.rejections.counts[("robot_1", "buffer_full")] == over
        assert fresh.rejections.counts[("pose", "buffer_full")] == over


def test_no_message_content_raises():
    cfg = _cfg()
    c = rcore.RobotCore(cfg, 0, "lpac", _policy(cfg))
    c.on_world_info(info_msg(cfg), 0.0)
    c.subs = {1}
    bad_obs = FieldObservation(run_id=RUN, robot="robot_0", step=0, width_px=64, height_px=64, num_fields=4,
                               resolution_m_per_px=1.0)
    bad_pkt = GnnPacket(run_id=RUN, sender="robot_1", step=0, layer=200, hop=9, sender_degree=2)
    msgs = [("on_tick", tick_msg(0, live=(5, 1, 1))), ("on_tick", tick_msg(0, live=())),
            ("on_pose", pose_msg(cfg, 0, [float("nan"), 1.0])), ("on_pose", pose_msg(cfg, 0, [1e9, 1.0])),
            ("on_observation", bad_obs), ("on_weights", weights_msg(cfg, 0, [float("inf")] * 4)),
            ("on_weights", weights_msg(cfg, 0, [])), ("on_weights", weights_msg(cfg, 99, [0.25] * 4)),
            ("on_beacon", Beacon(run_id=RUN, sender="x" * 10000, robot_id=60000, step=0)),
            ("on_world_info", info_msg(cfg, thresholds=[float("nan")]))]
    for handler, msg in msgs:
        getattr(c, handler)(msg, 0.0)
    c.on_packet(1, bad_pkt, 0.0)
    assert c.rejections.total() == len(msgs) + 1, c.rejections.as_dict()
    assert ("beacon sender (malformed)", "unknown_sender") in c.rejections.counts
    assert not c.ticks and not c.poses and not c.obs_steps and not c.dual_updates and not c.gnn_buffer


def test_a_flood_of_future_dual_updates_keeps_the_one_in_force_and_the_nearest_next():
    cfg = _cfg(**{"episode.num_steps": 1000})
    c = rcore.RobotCore(cfg, 0, "dcvt")
    c.on_world_info(info_msg(cfg), 0.0)
    w = np.full(cfg.fields.num_fields, 1.0 / cfg.fields.num_fields)
    for k in range(100, -1, -1):
        c.on_weights(weights_msg(cfg, k, w), 0.0)
    assert sorted(c.dual_updates) == list(range(1 + rcore.DUAL_AHEAD))
    c.on_tick(tick_msg(25, num_steps=1000), 0.0)          # joins at step 25: update 2 is in force
    c.on_weights(weights_msg(cfg, 2, w), 0.0)
    assert sorted(c.dual_updates) == [2]


def test_a_second_different_beacon_or_tick_for_a_step_is_rejected_the_first_kept():
    cfg = _cfg()
    c = rcore.RobotCore(cfg, 0, "dcvt")
    c.on_world_info(info_msg(cfg), 0.0)
    c.on_tick(tick_msg(0), 0.0)
    c.on_tick(tick_msg(0), 0.0)                                     # a re-delivery: ignored
    c.on_tick(tick_msg(0, live=(0, 1)), 0.0)
    c.on_beacon(beacon_msg(1, 0, START[1]), 0.0)
    c.on_beacon(beacon_msg(1, 0, START[1]), 0.0)
    c.on_beacon(beacon_msg(1, 0, START[2]), 0.0)
    assert c.ticks[0].live == (0, 1, 2) and np.array_equal(c.beacons[0][1], START[1])
    assert c.rejections.as_dict() == {"world_sim:conflicting_tick": 1, "robot_1:conflicting_beacon": 1}
    c.subs = {1}                                                    # a dcvt robot runs no GNN
    assert of(c.on_packet(1, GnnPacket(run_id=RUN, sender="robot_1"), 0.0), rcore.Log)
    assert c.rejections.counts[("robot_1", "no_gnn")] == 1
