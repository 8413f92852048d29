"""The trust boundary: one validator per message type, for every consumer of the bus (pure, no rclpy).

Every message a node takes from DDS (robots, world_sim, the dual coordinator, the recorder) passes
one of the ``check_*`` functions first.  Each gives either the parsed value (plain Python / numpy,
never the raw message) or a :class:`Rejection` with a kind and a reason.  A consumer drops a
rejection and records it in its :class:`RejectionLog`: counted per (source, kind), logged once per
(source, kind).  Nothing here raises on message content, so no message can crash a node.

What is checked, for every type: the run id (``foreign_run``: another launch on the same domain;
``unbound_run`` before the first valid WorldInfo told a node started by hand its run), the sender's
name against its index and topic, indices against the swarm, numbers finite and inside the world,
array lengths against the config, steps inside the episode (0..S).  Whether a step is stale or too
far ahead for the consumer's own state is :func:`check_step_window`.
"""
from __future__ import annotations

import functools
import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from .config import Config

FUTURE_STEPS = 2     # a peer is at most one step ahead in lockstep; further ahead is bad input
TICK_JUMP_STEPS = 16  # real time: a tick may skip steps a slow robot missed, not jump across the episode


@dataclass(frozen=True)
class Rejection:
    kind: str          # short, stable: the counter key
    reason: str        # one line for the log


@dataclass(frozen=True)
class BusRules:
    """What a valid message of this run must agree with: the config and the run id."""
    num_robots: int
    num_fields: int
    size_m: float
    resolution_m_per_px: float
    comm_radius_m: float
    dt_s: float
    num_steps: int
    period_steps: int
    formulation: str
    sensor_window_px: int
    objective_field: bool
    run_id: int = 0           # 0: not bound yet (only WorldInfo is accepted then)
    beacon_cells: int = 0     # cells of the beacon grid (runtime.beacon_mode cells); 0: one beacon topic

    @classmethod
    def from_config(cls, cfg: Config, run_id: int | None = None) -> "BusRules":
        return cls(cfg.robots.num_robots, cfg.fields.num_fields, cfg.world.size_m, cfg.world.resolution_m_per_px,
                   cfg.comm.comm_radius_m, cfg.dynamics.dt_s, cfg.episode.num_steps, cfg.dual.period_steps,
                   cfg.dual.formulation, cfg.sensing.sensor_window_px, cfg.dual.objective_field,
                   cfg.runtime.run_id if run_id is None else int(run_id),
                   beacon_cells=_beacon_cells(cfg))


def _beacon_cells(cfg: Config) -> int:
    from .beacon_cells import BeaconGrid
    return BeaconGrid.from_config(cfg).num_cells if cfg.runtime.beacon_mode == "cells" else 0


class RejectionLog:
    """Counts of dropped inputs per (source, kind); ``add`` tells whether this pair is new (log it)."""

    def __init__(self):
        self.counts: Counter = Counter()

    def add(self, source: str, rejection: Rejection) -> bool:
        key = (source, rejection.kind)
        self.counts[key] += 1
        return self.counts[key] == 1

    def note(self, source: str, rejection: Rejection) -> str | None:
        """Count it; the log line the first time its (source, kind) is seen, else None."""
        if not self.add(source, rejection):
            return None
        return (f"dropped {rejection.kind} input from {source}: {rejection.reason} "
                f"(further ones counted, not logged)")

    def by_kind(self) -> dict[str, int]:
        out: Counter = Counter()
        for (_, kind), c in self.counts.items():
            out[kind] += c
        return dict(out)

    def as_dict(self) -> dict[str, int]:
        """{"source:kind": count}, sorted: the form traces and summaries carry."""
        return {f"{src}:{kind}": c for (src, kind), c in sorted(self.counts.items())}

    def total(self) -> int:
        return sum(self.counts.values())


# -- shared pieces ------------------------------------------------------------------------------
def ns(robot: int) -> str:
    return f"robot_{robot}"


def _of_this_run(check):
    """A validator that first drops a message of another run (or any before the run id is known)."""
    @functools.wraps(check)
    def wrapped(msg, rules: BusRules, *args, **kwargs):
        bad = _run(msg, rules)
        return bad if bad is not None else check(msg, rules, *args, **kwargs)
    return wrapped


def _run(msg, rules: BusRules) -> Rejection | None:
    rid = int(getattr(msg, "run_id", 0))
    if rules.run_id == 0:
        return Rejection("unbound_run", f"run id {rid} before this node learnt its run from /world/info")
    if rid != rules.run_id:
        return Rejection("foreign_run", f"run id {rid}, this run is {rules.run_id}")
    return None


def _finite(*values) -> bool:
    for v in values:         # a loop, not all(generator): this runs for every packet and beacon
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            return False
    return True


def check_position(x, y, rules: BusRules, what: str) -> np.ndarray | Rejection:
    if not _finite(x, y):
        return Rejection("non_finite", f"{what} position ({x}, {y})")
    if not (0.0 <= x <= rules.size_m and 0.0 <= y <= rules.size_m):
        return Rejection("outside_world", f"{what} position ({x}, {y}) m outside [0, {rules.size_m}] m")
    return np.array([x, y], np.float64)


def _robot(index, name: str, rules: BusRules, what: str) -> int | Rejection:
    j = int(index)
    if not 0 <= j < rules.num_robots:
        return Rejection("unknown_sender", f"{what} robot index {j} not in 0..{rules.num_robots - 1}")
    if name != ns(j):
        return Rejection("spoofed_sender", f"{what} names {name!r} for robot index {j}")
    return j


def _episode_step(step, rules: BusRules, what: str) -> int | Rejection:
    s = int(step)
    if not 0 <= s <= rules.num_steps:
        return Rejection("step_out_of_range", f"{what} for step {s}, the episode has steps 0..{rules.num_steps}")
    return s


def step_of_stamp(stamp, dt_s: float) -> int | Rejection:
    """The step whose simulation time (step * dt) is this stamp; an off-grid stamp is rejected."""
    t = stamp.sec + stamp.nanosec * 1e-9
    step = int(round(t / dt_s))
    if step < 0 or abs(step * dt_s - t) > 1e-6:
        return Rejection("off_grid_stamp", f"stamp {stamp.sec}.{stamp.nanosec:09d} s is not a multiple of dt = {dt_s} s")
    return step


def _stamped_step(msg, rules: BusRules, what: str) -> int | Rejection:
    """The episode step a standard message's header stamp names (simulation time step * dt)."""
    step = step_of_stamp(msg.header.stamp, rules.dt_s)
    return step if isinstance(step, Rejection) else _episode_step(step, rules, what)


def check_step_window(step: int, base: int | None, what: str, future_steps: int = FUTURE_STEPS) -> Rejection | None:
    """A message far ahead of the consumer's own step ``base`` is bad input (None: base not known)."""
    if base is not None and step > base + future_steps:
        return Rejection("future_step", f"{what} for step {step} while this node is at step {base}")
    return None


# -- one validator per message type -------------------------------------------------------------
@dataclass(frozen=True)
class Info:
    run_id: int
    seed: int
    cost_ref_m2: float
    thresholds: np.ndarray | None
    num_robots: int
    num_fields: int


def _same_world(a: Info, b: Info) -> bool:
    th_a = () if a.thresholds is None else tuple(a.thresholds.tolist())
    th_b = () if b.thresholds is None else tuple(b.thresholds.tolist())
    return (a.run_id, a.seed, a.cost_ref_m2, a.num_robots, a.num_fields, th_a) == \
        (b.run_id, b.seed, b.cost_ref_m2, b.num_robots, b.num_fields, th_b)


def check_world_info(msg, rules: BusRules, bound: Info | None = None) -> Info | Rejection:
    """WorldInfo: must describe this config's world; a bound run id must match (binds when 0); with
    ``bound`` (the WorldInfo a node already took), one that disagrees with it is ``info_changed``."""
    got = _check_world_info(msg, rules)
    if bound is not None and not isinstance(got, Rejection) and not _same_world(got, bound):
        return Rejection("info_changed", f"WorldInfo of run {got.run_id} (seed {got.seed}, J_ref "
                         f"{got.cost_ref_m2}) disagrees with the one this node took")
    return got


def _check_world_info(msg, rules: BusRules) -> Info | Rejection:
    rid = int(msg.run_id)
    if rid == 0:
        return Rejection("no_run_id", "WorldInfo without a run id")
    if rules.run_id and rid != rules.run_id:
        return Rejection("foreign_run", f"WorldInfo of run {rid}, this run is {rules.run_id}")
    mine = (rules.num_robots, rules.num_fields, rules.size_m, rules.resolution_m_per_px, rules.comm_radius_m,
            rules.dt_s, rules.formulation)
    theirs = (int(msg.num_robots), int(msg.num_fields), msg.size_m, msg.resolution_m_per_px, msg.comm_radius_m,
              msg.dt_s, msg.formulation)
    if mine != theirs:
        return Rejection("config_mismatch", "world_sim announces (num_robots, num_fields, size_m, resolution, "
                         f"comm_radius_m, dt_s, formulation) = {theirs}, this node's config has {mine}")
    if not (_finite(msg.cost_ref_m2) and msg.cost_ref_m2 > 0):
        return Rejection("bad_cost_ref", f"cost_ref_m2 = {msg.cost_ref_m2} must be finite and > 0")
    th = np.asarray(msg.thresholds, np.float64)
    want = rules.num_fields - (1 if rules.objective_field else 0)
    if rules.formulation == "constrained":
        if th.shape != (want,) or not np.isfinite(th).all():
            return Rejection("bad_thresholds", f"{th.size} thresholds, constrained coverage needs {want} finite")
    elif th.size:
        return Rejection("bad_thresholds", f"fair coverage has no thresholds, got {th.size}")
    return Info(rid, int(msg.seed), float(msg.cost_ref_m2), th if th.size else None, int(msg.num_robots),
                int(msg.num_fields))


@dataclass(frozen=True)
class Tick:
    step: int
    num_steps: int
    live: tuple[int, ...]
    lockstep: bool
    cells: tuple[int, ...] = ()   # beacon cell of each live robot (runtime.beacon_mode cells)


@_of_this_run
def check_tick(msg, rules: BusRules) -> Tick | Rejection:
    if int(msg.num_steps) != rules.num_steps:
        return Rejection("config_mismatch", f"tick says num_steps={msg.num_steps}, the config {rules.num_steps}")
    step = _episode_step(msg.step, rules, "tick")
    if isinstance(step, Rejection):
        return step
    live = tuple(int(j) for j in msg.live)
    if not live or any(not 0 <= j < rules.num_robots for j in live) or list(live) != sorted(set(live)):
        return Rejection("bad_live_set", f"tick {step} lists live robots {list(live)[:16]} (ascending, unique, "
                         f"in 0..{rules.num_robots - 1}, at least one)")
    cells = tuple(int(c) for c in msg.cells)
    if rules.beacon_cells and (len(cells) != len(live) or any(not 0 <= c < rules.beacon_cells for c in cells)):
        return Rejection("bad_cells", f"tick {step} lists beacon cells {list(cells)[:16]}: one per live robot, "
                         f"each in 0..{rules.beacon_cells - 1}")
    if not rules.beacon_cells and cells:
        return Rejection("bad_cells", f"tick {step} lists beacon cells, this run has one beacon topic")
    return Tick(step, int(msg.num_steps), live, bool(msg.lockstep), cells)


@dataclass(frozen=True)
class Pose:
    step: int | None            # None: a real robot's driver (its own clock)
    position: np.ndarray


def check_pose(msg, rules: BusRules, stamped_by_sim: bool = True) -> Pose | Rejection:
    """PoseStamped (a standard type: no run id).  world_sim's poses carry the step as their stamp."""
    p = check_position(msg.pose.position.x, msg.pose.position.y, rules, "pose")
    if isinstance(p, Rejection):
        return p
    if not stamped_by_sim:
        return Pose(None, p)
    step = _stamped_step(msg, rules, "pose")
    return step if isinstance(step, Rejection) else Pose(step, p)


@dataclass(frozen=True)
class ObservationIn:
    step: int
    origin_col_px: int
    origin_row_px: int
    values: np.ndarray          # (M, h, w) float32
    inside_world: np.ndarray    # (h, w) bool


@_of_this_run
def check_observation(msg, rules: BusRules, robot: int) -> ObservationIn | Rejection:
    if msg.robot != ns(robot):
        return Rejection("spoofed_sender", f"observation for {msg.robot!r} on {ns(robot)}'s topic")
    step = _episode_step(msg.step, rules, "observation")
    if isinstance(step, Rejection):
        return step
    w = rules.sensor_window_px
    shape = (int(msg.num_fields), int(msg.height_px), int(msg.width_px))
    if shape != (rules.num_fields, w, w) or len(msg.values) != shape[0] * w * w or len(msg.inside_world) != w * w:
        return Rejection("wrong_size", f"step {step}: values has {len(msg.values)} entries and inside_world "
                         f"{len(msg.inside_world)} for num_fields x height x width = {shape}, expected "
                         f"{(rules.num_fields, w, w)}")
    if not (_finite(msg.resolution_m_per_px) and abs(msg.resolution_m_per_px - rules.resolution_m_per_px) < 1e-6):
        return Rejection("config_mismatch", f"resolution {msg.resolution_m_per_px} m/px, the config "
                         f"{rules.resolution_m_per_px}")
    size_px = int(round(rules.size_m / rules.resolution_m_per_px))
    if not (-w <= msg.origin_col_px <= size_px and -w <= msg.origin_row_px <= size_px):
        return Rejection("bad_window", f"step {step}: origin ({msg.origin_col_px}, {msg.origin_row_px}) px does "
                         f"not overlap the world")
    values = np.asarray(msg.values, np.float32).reshape(shape)
    if not np.isfinite(values).all():
        return Rejection("non_finite", f"step {step}: {int((~np.isfinite(values)).sum())} values")
    if (values < 0).any():
        return Rejection("negative_importance", f"step {step}: {int((values < 0).sum())} values < 0")
    inside = np.frombuffer(bytes(msg.inside_world), np.uint8).reshape(shape[1:])
    if (inside > 1).any():
        return Rejection("bad_mask", f"step {step}: inside_world holds values other than 0 and 1")
    return ObservationIn(step, int(msg.origin_col_px), int(msg.origin_row_px), values, inside.astype(bool))


@dataclass(frozen=True)
class Weights:
    update_index: int
    valid_from_step: int
    lambdas: np.ndarray


@_of_this_run
def check_dual_weights(msg, rules: BusRules) -> Weights | Rejection:
    if msg.formulation != rules.formulation:
        return Rejection("config_mismatch", f"weights for {msg.formulation!r}, this run is {rules.formulation!r}")
    k, vf = int(msg.update_index), int(msg.valid_from_step)
    if k > rules.num_steps // rules.period_steps or vf != k * rules.period_steps:
        return Rejection("bad_schedule", f"update {k} valid from step {vf}: update k holds from step "
                         f"k x {rules.period_steps}, k <= {rules.num_steps // rules.period_steps}")
    w = np.asarray(msg.lambdas, np.float64)
    if w.shape != (rules.num_fields,) or not np.isfinite(w).all() or (w < 0).any():
        return Rejection("bad_weights", f"update {k}: lambdas must be {rules.num_fields} finite non-negative "
                         f"values, got {list(msg.lambdas)[:16]!r}")
    s = np.asarray(msg.slack, np.float64)
    if not np.isfinite(s).all() or s.size > rules.num_fields:
        return Rejection("bad_weights", f"update {k}: slack must be at most {rules.num_fields} finite values")
    if rules.formulation == "fair" and not rules.objective_field and abs(w.sum() - 1.0) > 1e-6:
        return Rejection("bad_weights", f"update {k}: fair weights lie on the simplex, these sum to {w.sum()!r}")
    return Weights(k, vf, w)


@dataclass(frozen=True)
class Costs:
    step: int
    costs: np.ndarray           # (M,) J_m / J_ref
    positions_m: np.ndarray     # (N, 2)
    live: tuple[int, ...]


@_of_this_run
def check_costs(msg, rules: BusRules) -> Costs | Rejection:
    step = _episode_step(msg.step, rules, "costs")
    if isinstance(step, Rejection):
        return step
    c = np.asarray(msg.costs, np.float64)
    if c.shape != (rules.num_fields,) or not np.isfinite(c).all() or (c < 0).any():
        return Rejection("bad_costs", f"step {step}: costs must be {rules.num_fields} finite values >= 0, got "
                         f"{list(msg.costs)[:16]!r}")
    if not _finite(msg.max_cost) or msg.max_cost != c.max():
        return Rejection("bad_costs", f"step {step}: max_cost {msg.max_cost!r} is not the max of the costs")
    pos = np.asarray(msg.positions_m, np.float64)
    if pos.shape != (2 * rules.num_robots,) or not np.isfinite(pos).all() or (pos < 0).any() \
            or (pos > rules.size_m).any():
        return Rejection("bad_positions", f"step {step}: positions_m must be {2 * rules.num_robots} coordinates "
                         f"inside the world, got {pos.size}")
    live = tuple(int(j) for j in msg.live)
    if not live or any(not 0 <= j < rules.num_robots for j in live) or list(live) != sorted(set(live)) \
            or int(msg.live_robots) != len(live):
        return Rejection("bad_live_set", f"step {step}: live {list(live)[:16]} with live_robots={msg.live_robots}")
    return Costs(step, c, pos.reshape(-1, 2), live)


@dataclass(frozen=True)
class BeaconIn:
    robot: int
    step: int
    position: np.ndarray


@_of_this_run
def check_beacon(msg, rules: BusRules) -> BeaconIn | Rejection:
    j = _robot(msg.robot_id, msg.sender, rules, "beacon")
    if isinstance(j, Rejection):
        return j
    step = _episode_step(msg.step, rules, "beacon")
    if isinstance(step, Rejection):
        return step
    p = check_position(msg.x_m, msg.y_m, rules, "beacon")
    return p if isinstance(p, Rejection) else BeaconIn(j, step, p)


@dataclass(frozen=True)
class PacketIn:
    sender: int
    step: int
    mode: int
    layer: int
    hop: int
    degree: int
    position: np.ndarray
    features: np.ndarray      # float32


@_of_this_run
def check_gnn_packet(msg, rules: BusRules, peer: int, mode: int, widths: tuple[int, ...], hops: int,
                     delayed_width: int) -> PacketIn | Rejection:
    """A packet on /<peer>/gnn.  ``widths``: each layer's input width (exact mode); ``delayed_width``:
    the delayed mode's packet width."""
    if msg.sender != ns(peer):
        return Rejection("spoofed_sender", f"packet on /{ns(peer)}/gnn names sender {msg.sender!r}")
    if int(msg.mode) != mode:
        return Rejection("wrong_mode", f"packet mode {msg.mode}, this swarm runs mode {mode}")
    step = _episode_step(msg.step, rules, "packet")
    if isinstance(step, Rejection):
        return step
    layer, hop = int(msg.layer), int(msg.hop)
    if mode == 0 and not (0 <= layer < len(widths) and 0 <= hop < max(hops, 1)):
        return Rejection("bad_round", f"step {step}: layer {layer} hop {hop} outside {len(widths)} x {hops}")
    if mode != 0 and (layer, hop) != (0, 0):
        return Rejection("bad_round", f"step {step}: a delayed packet has layer 0 hop 0, got {layer}, {hop}")
    if not 0 <= int(msg.sender_degree) < rules.num_robots:
        return Rejection("bad_degree", f"step {step}: degree {msg.sender_degree} with {rules.num_robots} robots")
    p = check_position(msg.sender_x_m, msg.sender_y_m, rules, "packet sender")
    if isinstance(p, Rejection):
        return p
    want = widths[layer] if mode == 0 else delayed_width
    if len(msg.features) != want:
        return Rejection("wrong_length", f"step {step} layer {layer} hop {hop}: {len(msg.features)} features, "
                         f"expected {want}")
    feats = np.asarray(msg.features, np.float32)
    if not np.isfinite(feats).all():
        return Rejection("non_finite", f"step {step} layer {layer} hop {hop}: {int((~np.isfinite(feats)).sum())} "
                         f"NaN/Inf features")
    return PacketIn(peer, step, int(msg.mode), layer, hop, int(msg.sender_degree), p, feats)


@dataclass(frozen=True)
class Status:
    robot: int
    ready: bool
    controller: str


CONTROLLERS = ("lpac", "dcvt")


@_of_this_run
def check_status(msg, rules: BusRules) -> Status | Rejection:
    j = _robot(msg.robot_id, msg.robot, rules, "status")
    if isinstance(j, Rejection):
        return j
    if msg.controller not in CONTROLLERS:
        return Rejection("bad_status", f"controller {msg.controller!r} not in {CONTROLLERS}")
    return Status(j, bool(msg.ready), msg.controller)


@dataclass(frozen=True)
class Command:
    step: int | None            # None: plain Twist (answers the open step)
    velocity: np.ndarray        # (2,) m/s


def check_command(msg, rules: BusRules, stamped: bool) -> Command | Rejection:
    """cmd_vel (a standard type: no run id).  Over-speed is not rejected here: ``integrate`` clips it."""
    lin = msg.twist.linear if stamped else msg.linear
    if not _finite(lin.x, lin.y):
        return Rejection("non_finite_velocity", f"cmd_vel ({lin.x}, {lin.y}) rejected")
    v = np.array([lin.x, lin.y], np.float64)
    if not stamped:
        return Command(None, v)
    step = _stamped_step(msg, rules, "cmd_vel")
    return step if isinstance(step, Rejection) else Command(step, v)
