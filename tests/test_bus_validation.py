"""The trust boundary's validators (world_sim/bus_validation.py), one message type at a time: a valid
message parses, and each kind of bad field value is a Rejection of its kind (never an exception)."""
import array
import math

import numpy as np
import pytest

from coverage_interfaces.msg import (Beacon, CoverageCosts, DualWeights, FieldObservation, GnnPacket, RobotStatus,
                                     StepTick, WorldInfo)
from geometry_msgs.msg import PoseStamped, TwistStamped
from world_sim import bus_validation as bv
from world_sim.config import load_config

RUN = 12345
CFG = load_config(None, {"robots.num_robots": 4, "episode.num_steps": 50, "dual.period_steps": 10,
                         "world.size_m": 256.0, "sensing.local_map_px": 128, "sensing.cnn_map_px": 16})
RULES = bv.BusRules.from_config(CFG, RUN)
M, N, W = CFG.fields.num_fields, 4, CFG.sensing.sensor_window_px


def kind(value):
    return value.kind if isinstance(value, bv.Rejection) else "ok"


def info(**kw):
    base = dict(run_id=RUN, seed=1, formulation="fair", num_robots=N, num_fields=M, size_m=256.0,
                resolution_m_per_px=1.0, comm_radius_m=CFG.comm.comm_radius_m, dt_s=0.5, cost_ref_m2=10.0)
    return WorldInfo(**(base | kw))


@pytest.mark.parametrize("kw,want", [({}, "ok"), ({"run_id": 0}, "no_run_id"), ({"run_id": 7}, "foreign_run"),
                                     ({"num_robots": N + 1}, "config_mismatch"), ({"dt_s": 0.25}, "config_mismatch"),
                                     ({"cost_ref_m2": math.nan}, "bad_cost_ref"), ({"cost_ref_m2": 0.0}, "bad_cost_ref"),
                                     ({"thresholds": [0.5] * M}, "bad_thresholds")])
def test_world_info(kw, want):
    assert kind(bv.check_world_info(info(**kw), RULES)) == want


def test_world_info_binds_and_a_changed_one_is_rejected():
    first = bv.check_world_info(info(), bv.BusRules.from_config(CFG, 0))      # unbound: any run id binds
    assert first.run_id == RUN
    assert kind(bv.check_world_info(info(), RULES, first)) == "ok"            # latched re-delivery
    assert kind(bv.check_world_info(info(seed=2), RULES, first)) == "info_changed"


@pytest.mark.parametrize("kw,want", [({}, "ok"), ({"run_id": 9}, "foreign_run"), ({"step": 10**9}, "step_out_of_range"),
                                     ({"num_steps": 2**31}, "config_mismatch"), ({"live": []}, "bad_live_set"),
                                     ({"live": [2, 1]}, "bad_live_set"), ({"live": [0, 0]}, "bad_live_set"),
                                     ({"live": [N]}, "bad_live_set"), ({"cells": []}, "bad_cells"),
                                     ({"cells": [0]}, "bad_cells"), ({"cells": [0, RULES.beacon_cells]}, "bad_cells")])
def test_tick(kw, want):
    base = {"run_id": RUN, "step": 3, "num_steps": 50, "live": [0, 1], "cells": [0, RULES.beacon_cells - 1]}
    assert RULES.beacon_cells == 1                            # 257 m cells (r_c + margin) on 256 m: one
    assert kind(bv.check_tick(StepTick(**(base | kw)), RULES)) == want
    assert kind(bv.check_tick(StepTick(run_id=RUN, step=3, num_steps=50, live=[0], cells=[0]),
                              bv.BusRules.from_config(CFG, 0))) == "unbound_run"
    one_topic = bv.BusRules.from_config(CFG.replace(**{"runtime.beacon_mode": "all"}), RUN)
    assert one_topic.beacon_cells == 0
    assert kind(bv.check_tick(StepTick(**(base | {"cells": []})), one_topic)) == "ok"
    assert kind(bv.check_tick(StepTick(**base), one_topic)) == "bad_cells"


def _pose(x, y, sec=1, nanosec=0):
    p = PoseStamped()
    p.pose.position.x, p.pose.position.y = x, y
    p.header.stamp.sec, p.header.stamp.nanosec = sec, nanosec
    return p


def test_pose_and_command():
    assert bv.check_pose(_pose(10.0, 20.0), RULES).step == 2
    assert kind(bv.check_pose(_pose(math.nan, 1.0), RULES)) == "non_finite"
    assert kind(bv.check_pose(_pose(-1.0, 1.0), RULES)) == "outside_world"
    assert kind(bv.check_pose(_pose(1.0, 1.0, nanosec=100_000_000), RULES)) == "off_grid_stamp"
    assert kind(bv.check_pose(_pose(1.0, 1.0, sec=10**6), RULES)) == "step_out_of_range"
    assert bv.check_pose(_pose(1.0, 1.0, nanosec=123), RULES, stamped_by_sim=False).step is None
    c = TwistStamped()
    c.twist.linear.x, c.header.stamp.sec = 0.5, 2
    assert bv.check_command(c, RULES, stamped=True).step == 4
    c.twist.linear.x = math.inf
    assert kind(bv.check_command(c, RULES, stamped=True)) == "non_finite_velocity"


def _obs(**kw):
    base = dict(run_id=RUN, robot="robot_1", step=2, origin_col_px=10, origin_row_px=-5, resolution_m_per_px=1.0,
                width_px=W, height_px=W, num_fields=M)
    o = FieldObservation(**(base | {k: v for k, v in kw.items() if k not in ("values", "inside")}))
    o.values = array.array("f", kw.get("values", [0.1] * (M * W * W)))
    o.inside_world = kw.get("inside", b"\x01" * (W * W))
    return o


@pytest.mark.parametrize("kw,want", [({}, "ok"), ({"robot": "robot_2"}, "spoofed_sender"),
                                     ({"width_px": 3}, "wrong_size"), ({"values": [0.1] * 7}, "wrong_size"),
                                     ({"values": [math.nan] * (M * W * W)}, "non_finite"),
                                     ({"values": [-1.0] * (M * W * W)}, "negative_importance"),
                                     ({"inside": b"\x02" * (W * W)}, "bad_mask"),
                                     ({"origin_col_px": 10**6}, "bad_window"),
                                     ({"resolution_m_per_px": 2.0}, "config_mismatch"),
                                     ({"step": 51}, "step_out_of_range"), ({"run_id": 1}, "foreign_run")])
def test_observation(kw, want):
    assert kind(bv.check_observation(_obs(**kw), RULES, 1)) == want


@pytest.mark.parametrize("kw,want", [({}, "ok"), ({"lambdas": [math.nan] * M}, "bad_weights"),
                                     ({"lambdas": [0.5] * M}, "bad_weights"),         # not on the simplex
                                     ({"lambdas": [1.0 / (M - 1)] * (M - 1)}, "bad_weights"),
                                     ({"valid_from_step": 7}, "bad_schedule"), ({"update_index": 6,
                                                                                "valid_from_step": 60}, "bad_schedule"),
                                     ({"formulation": "constrained"}, "config_mismatch"),
                                     ({"slack": [math.inf]}, "bad_weights"), ({"run_id": 3}, "foreign_run")])
def test_dual_weights(kw, want):
    base = dict(run_id=RUN, valid_from_step=10, formulation="fair", lambdas=[1.0 / M] * M, update_index=1)
    got = bv.check_dual_weights(DualWeights(**(base | kw)), RULES)
    assert kind(got) == want
    if want == "ok":
        np.testing.assert_array_equal(got.lambdas, [1.0 / M] * M)


@pytest.mark.parametrize("kw,want", [({}, "ok"), ({"costs": []}, "bad_costs"), ({"costs": [math.nan] * M}, "bad_costs"),
                                     ({"max_cost": 9.0}, "bad_costs"), ({"positions_m": [1.0] * 3}, "bad_positions"),
                                     ({"positions_m": [-1.0] * (2 * N)}, "bad_positions"),
                                     ({"live_robots": 3}, "bad_live_set"), ({"step": 99}, "step_out_of_range")])
def test_costs(kw, want):
    base = dict(run_id=RUN, step=3, costs=[0.5] * M, max_cost=0.5, live_robots=N, positions_m=[1.0] * (2 * N),
                live=list(range(N)))
    assert kind(bv.check_costs(CoverageCosts(**(base | kw)), RULES)) == want


@pytest.mark.parametrize("kw,want", [({}, "ok"), ({"robot_id": 9, "sender": "robot_9"}, "unknown_sender"),
                                     ({"sender": "robot_2"}, "spoofed_sender"), ({"x_m": math.nan}, "non_finite"),
                                     ({"y_m": 1e9}, "outside_world"), ({"step": 10**6}, "step_out_of_range")])
def test_beacon(kw, want):
    base = dict(run_id=RUN, sender="robot_1", robot_id=1, step=3, x_m=5.0, y_m=5.0)
    assert kind(bv.check_beacon(Beacon(**(base | kw)), RULES)) == want


@pytest.mark.parametrize("kw,want", [({}, "ok"), ({"sender": "robot_2"}, "spoofed_sender"), ({"mode": 1}, "wrong_mode"),
                                     ({"layer": 9}, "bad_round"), ({"hop": 7}, "bad_round"),
                                     ({"sender_degree": N}, "bad_degree"), ({"sender_x_m": -3.0}, "outside_world"),
                                     ({"features": [0.1] * 3}, "wrong_length"),
                                     ({"features": [math.inf] * 32}, "non_finite"), ({"step": 51}, "step_out_of_range")])
def test_gnn_packet(kw, want):
    base = dict(run_id=RUN, sender="robot_1", step=3, mode=0, layer=1, hop=2, sender_degree=2, sender_x_m=5.0,
                sender_y_m=5.0)
    m = GnnPacket(**(base | {k: v for k, v in kw.items() if k != "features"}))
    m.features = array.array("f", kw.get("features", [0.1] * 32))
    assert kind(bv.check_gnn_packet(m, RULES, 1, 0, (32, 32, 32), 3, 96)) == want


@pytest.mark.parametrize("kw,want", [({}, "ok"), ({"robot": "robot_3"}, "spoofed_sender"),
                                     ({"robot_id": 99, "robot": "robot_99"}, "unknown_sender"),
                                     ({"controller": "x" * 1000}, "bad_status"), ({"run_id": 1}, "foreign_run")])
def test_status(kw, want):
    base = dict(run_id=RUN, robot="robot_1", robot_id=1, ready=True, controller="dcvt")
    assert kind(bv.check_status(RobotStatus(**(base | kw)), RULES)) == want


def test_step_window_and_rejection_log():
    assert bv.check_step_window(5, 3, "packet") is None
    assert kind(bv.check_step_window(6, 3, "packet")) == "future_step"
    assert bv.check_step_window(10**6, None, "packet") is None                 # base not known yet
    log = bv.RejectionLog()
    r = bv.Rejection("non_finite", "x")
    assert log.add("robot_1", r) and not log.add("robot_1", r) and log.add("robot_2", r)
    assert log.as_dict() == {"robot_1:non_finite": 2, "robot_2:non_finite": 1} and log.total() == 3
