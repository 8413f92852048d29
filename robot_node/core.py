"""One robot of the swarm as a pure state machine (no rclpy): messages and time in, effects out.

``RobotCore`` holds everything a robot knows: its own observations (integrated into its own
``ObservationMaps``), its poses, the dual weights, the beacons and GNN packets of its peers, and the
step in progress.  Each ``on_*`` call takes one raw message (any object with the message's fields)
and the time ``now`` (seconds, any monotonic clock), and returns the effects for the node to carry
out (publish, subscribe, log, trace).  Nothing here reads a clock, so joining, timeouts, revival
and real-time behaviour are unit-testable without DDS.

Per step t (announced on /world/tick) the robot:

  1. beacon round: publishes its position and collects every live robot's beacon; its neighbours
     are those within r_c (``neighbour_set``), its /<peer>/gnn subscriptions those within
     r_c + margin (``subscription_margin_m``: lead steps x 2 v_max dt, so a peer beyond it cannot be
     in range for that many steps, and DDS has matched the subscription by then);
  2. takes the field weights for step t (``weights_for_step``: in lockstep it waits for the update
     due at multiples of T; after ``dual_wait_s`` it keeps the last weights);
  3. acts: dcvt = ``controllers.decentralized_goal`` + ``world.goal_velocity``; lpac = perception
     -> CNN -> the GNN rounds (``GnnExchange``, or ``DelayedExchange`` in delayed mode), a round
     going on with the links that arrived after ``packet_timeout_s`` -> MLP;
  4. publishes its command for step t and a trace record.

Every message passes ``world_sim.bus_validation`` first; a rejection is dropped, counted per
(source, kind) and logged once per (source, kind).  Buffers of messages for future steps are bounded
(a flood of well-formed future messages evicts the farthest ones, counted as ``buffer_full``).
"""
from __future__ import annotations

import dataclasses
import functools
import re
from collections import Counter, deque
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from world_sim import bus_validation as bv
from world_sim import wire
from world_sim.config import Config, subscription_margin_m
from world_sim.effects import LogLine
from world_sim.sensing import Observation, ObservationMaps
from world_sim.beacon_cells import BeaconGrid, expected_peers
from world_sim.weights_timing import weights_for_step
from world_sim.world import goal_velocity

from .gnn_exchange import (MODE_DELAYED, MODE_EXACT, DelayedExchange, GnnExchange, Packet, neighbour_set,
                           subscription_targets)

CONTROLLERS = ("lpac", "dcvt")
# Steps of inputs kept ahead of the robot: a real-time robot may lag a tick jump behind the world.
BUFFER_STEPS = bv.TICK_JUMP_STEPS + bv.FUTURE_STEPS + 2
HOLD_UNBOUND = 256      # messages held before the run id is known (a robot started by hand)


def _until_bound(handler):
    """Before this robot knows its run id (started by hand, runtime.run_id 0), hold the message
    (bounded) and replay it once the first valid WorldInfo binds the run: latched inputs such as
    the dual weights of update 0 are delivered once, so dropping them would stall the robot."""
    @functools.wraps(handler)
    def wrapped(self, *args):
        if self.rules.run_id != 0:
            return handler(self, *args)
        if len(self._unbound) < HOLD_UNBOUND:
            self._unbound.append((handler, args))
        else:
            self._reject("bus", bv.Rejection("unbound_run", f"{HOLD_UNBOUND} messages already held before "
                                                            f"this robot learnt its run from /world/info"))
        return self._done()
    return wrapped
DUAL_AHEAD = 2           # dual updates kept beyond the one in force (the next is published early)
LOG_EVERY_S = 10.0       # period of the waiting / state log lines
# The timer polls discovery fast until the robot is ready, then only checks timeouts, at a tenth of the
# shortest (a timeout fires at most 10% late): each wake-up costs CPU, and at 10 Hz an idle robot spent
# ~5 ms per second (128 robots: 1 s/step). 0.5 s with the default timeouts; 2 s with the long ones of a
# large swarm on one small host, where a robot waits most of each 2-3 s step.
STARTUP_POLL_S = 0.1
TIMEOUT_POLL_MAX_S = 2.0
_ROBOT_NAME = re.compile(r"robot_\d{1,4}")


class Phase(Enum):
    IDLE = "idle"          # no step in progress
    BEACON = "beacon"      # waiting for the live robots' beacons
    WEIGHTS = "weights"    # waiting for the observation and the due dual update
    GNN = "gnn"            # LPAC: exchanging GNN rounds


# -- effects: what the node carries out (one-field ones on one line) -------------------------------
@dataclass(frozen=True)
class PublishBeacon:
    step: int
    position: np.ndarray
    cell: int | None = None  # beacon_mode cells: the cell topic to publish on (the tick's)


@dataclass(frozen=True)
class BeaconCells: cells: frozenset   # beacon_mode cells: the cell topics to subscribe to, from now on


@dataclass(frozen=True)
class RenewSubscriptions:
    """Destroy and re-create these subscriptions: a reader still missing a writer that the tick says is
    there, so DDS discovers the pair again (a new reader gets a latched writer's history)."""
    cells: frozenset = frozenset()     # beacon cell topics (None: the one beacon topic)
    peers: frozenset = frozenset()     # /<peer>/gnn topics


@dataclass(frozen=True)
class PublishCommand:
    step: int
    velocity: np.ndarray     # (2,) m/s


@dataclass(frozen=True)
class PublishPacket: packet: Packet


@dataclass(frozen=True)
class AnnounceReady: pass


@dataclass(frozen=True)
class Subscribe: peer: int


@dataclass(frozen=True)
class Unsubscribe: peer: int


Log = LogLine                # level "info", "warning" or "error"; text


@dataclass(frozen=True)
class Trace: record: dict


@dataclass(frozen=True)
class Discovery:
    """Matched-endpoint counts the node reads from rclpy (publishers of what the robot subscribes to,
    subscribers of its cmd_vel); ``gnn``: publishers per held /<peer>/gnn subscription."""
    tick: int = 0
    pose: int = 0
    observation: int = 0
    dual: int = 0
    beacon: int = 0
    cmd_vel: int = 0
    gnn: dict = field(default_factory=dict)


def _bounded_put(buffer: dict, step: int, value, cap: int) -> int | None:
    """Store ``buffer[step] = value`` keeping at most ``cap`` steps: the farthest-ahead step goes
    (``step`` itself when it is the farthest).  Returns the step dropped, None if none was."""
    if step in buffer or len(buffer) < cap:
        buffer[step] = value
        return None
    far = max(buffer)
    if step < far:
        del buffer[far]
        buffer[step] = value
        return far
    return step


class RobotCore:
    """Robot ``robot``'s whole state.  ``policy``: an ``LpacPolicy`` for controller "lpac"."""

    def __init__(self, cfg: Config, robot: int, controller: str, policy=None, trace_inputs: bool = False,
                 now: float = 0.0):
        n = cfg.robots.num_robots
        if not 0 <= robot < n:
            raise ValueError(f"robot index must be in 0..{n - 1}, got {robot}")
        if controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
        if (controller == "lpac") != (policy is not None):
            raise ValueError("controller 'lpac' needs a policy, 'dcvt' none")
        rt = cfg.runtime
        self.cfg, self.id, self.n, self.controller, self.policy = cfg, robot, n, controller, policy
        self.lockstep, self.external_pose = rt.lockstep, robot in rt.external_robots
        self.trace_inputs = trace_inputs
        self.r_c = cfg.comm.comm_radius_m
        self.margin = subscription_margin_m(cfg)
        self.period = cfg.dual.period_steps
        self.loss_rng = np.random.default_rng([rt.loss_seed, robot])
        self.mode = MODE_DELAYED if rt.gnn_mode == "delayed" else MODE_EXACT
        shortest_timeout_s = min(rt.round_timeout_s, rt.packet_timeout_s, rt.dual_wait_s,
                                 rt.renew_after_s or float("inf"))
        self.startup_poll_s = min(STARTUP_POLL_S, shortest_timeout_s / 4)
        self.timeout_poll_s = min(TIMEOUT_POLL_MAX_S, shortest_timeout_s / 10)
        if policy is not None:
            import torch
            self.torch = torch
            gnn = policy.net.gnn
            self.widths = tuple(g.taps[0].in_features for g in gnn)
            self.delayed_width = sum(g.hops * g.taps[0].in_features for g in gnn)
        self.rules = bv.BusRules.from_config(cfg)
        self.grid = BeaconGrid.from_config(cfg) if rt.beacon_mode == "cells" else None
        self.beacon_cells: frozenset = frozenset()   # cells subscribed to (beacon_mode cells)
        self.beacon_cells_step = -1                  # the step they last changed at
        self.renew_since, self.renew_count = None, 0  # the wait being renewed in, schedule slots passed
        self._expected = (None, [])                  # (tick, the peers whose beacons its step waits for)
        self.renew_logged_step: int | None = None
        self.rejections = bv.RejectionLog()
        self.dropped: Counter = Counter()
        self.missing_links: Counter = Counter()
        self.io: Counter = Counter()       # messages in and out since the last step's trace line
        self.maps = ObservationMaps(cfg.fields.num_fields, cfg.world.size_px, cfg.sensing.local_map_px // 2)
        self.info: bv.Info | None = None
        # Inputs of the step pipeline, keyed by step (bounded, pruned as steps finish).
        self.ticks: dict[int, bv.Tick] = {}
        self.newest_tick: int | None = None
        self.lost_ticks: set[int] = set()   # steps whose tick this robot dropped itself (buffer full)
        self.poses: dict[int, np.ndarray] = {}
        self.latest_pose: np.ndarray | None = None
        self.obs_steps: dict[int, bool] = {}
        self.dual_updates: dict[int, tuple[int, np.ndarray]] = {}
        self.beacons: dict[int, dict[int, np.ndarray]] = {}
        self.gnn_buffer: dict[int, dict[tuple, Packet]] = {}
        self.codecs: dict[int, wire.PacketCodec] = {}     # peer -> the decoder of its packets' layout
        # Step state.
        self.ready = False
        self.phase = Phase.IDLE
        self.cur: int | None = None
        self.last_done = -1
        self.joined_at: int | None = None
        self.episode_over = False
        self.exchange = None
        self.prev_sent = None            # delayed GNN: this robot's hop values of its last step
        self.forced_weights = None       # the last weights, kept after a dual wait timeout
        self.subs: set[int] = set()      # peers whose /<peer>/gnn the node subscribes to
        self.sub_state = {"held": [], "max_dist": 0.0, "created": [], "dropped": []}
        self.stats = {k: deque(maxlen=1000) for k in ("round_s", "beacon_s", "step_s")}
        self.t_created = self._last_log_t = now
        self._ready_announced: tuple[int, float] | None = None     # (step, time) of the last AnnounceReady
        self._fx: list = []
        self._unbound: list = []          # (handler, args) held until the run id is bound

    @property
    def run_id(self) -> int:
        return self.rules.run_id

    # -- bad input ----------------------------------------------------------------------------------
    def _reject(self, source: str, rej: bv.Rejection) -> None:
        self.dropped[rej.kind] += 1
        if (line := self.rejections.note(source, rej)) is not None:
            self._fx.append(Log("warning", line))

    def _base(self) -> int | None:
        """The step this robot is at (None: not known yet, a robot joining a running episode)."""
        if self.cur is not None:
            return self.cur
        return None if not self.ticks and self.last_done == -1 else self.last_done + 1

    def _checked(self, source: str, value):
        """A validator's parsed value, or None for a rejection (recorded)."""
        if isinstance(value, bv.Rejection):
            self._reject(source, value)
            return None
        return value

    def _window(self, source: str, step: int, what: str, base: int | None, ahead: int) -> bool:
        rej = bv.check_step_window(step, base, what, ahead)
        if rej is not None:
            self._reject(source, rej)
        return rej is None

    def _fresh(self, step: int) -> bool:
        """A step this robot may still work on (not done, not before the step in progress)."""
        return step > self.last_done and (self.cur is None or step >= self.cur)

    def _prune(self, below: int) -> None:
        """Forget every buffered input for the steps before ``below``."""
        for old in [s for s in self.gnn_buffer if s < below]:
            self.dropped["stale_step"] += len(self.gnn_buffer.pop(old))
        for buffer in (self.beacons, self.ticks, self.poses, self.obs_steps):
            for old in [s for s in buffer if s < below]:
                del buffer[old]
        if self.lost_ticks:
            self.lost_ticks = {s for s in self.lost_ticks if s >= below}

    def _store(self, source: str, buffer: dict, step: int, value) -> None:
        self._prune(self.last_done + 1)
        lost = _bounded_put(buffer, step, value, BUFFER_STEPS)
        if lost is not None:
            if buffer is self.ticks:
                self.lost_ticks.add(lost)
            self._reject(source, bv.Rejection("buffer_full", f"step {step}: {BUFFER_STEPS} steps already "
                                                             f"buffered ahead; the farthest dropped"))

    def _done(self) -> list:
        fx, self._fx = self._fx, []
        return fx

    # -- inputs -------------------------------------------------------------------------------------
    def on_world_info(self, msg, now: float) -> list:
        info = self._checked("world_sim", bv.check_world_info(msg, self.rules, self.info))
        if info is None:
            return self._done()
        if self.info is None:
            if self.rules.run_id == 0:
                self.rules = dataclasses.replace(self.rules, run_id=info.run_id)
                self._fx.append(Log("info", f"bound to run {info.run_id} (from /world/info)"))
            self.info = info
            fx, held, self._unbound = self._done(), self._unbound, []
            for handler, args in held:       # checked now, against the bound run id
                fx += handler(self, *args)
            return fx + self._done()
        return self._done()

    @_until_bound
    def on_tick(self, msg, now: float) -> list:
        self.io["world_in"] += 1
        tick = self._checked("world_sim", bv.check_tick(msg, self.rules))
        if tick is None:
            return self._done()
        step = tick.step
        if not self._window("world_sim", step, "tick", self.newest_tick, bv.TICK_JUMP_STEPS) \
                or not self._fresh(step):
            return self._done()
        if step in self.ticks:
            if self.ticks[step] != tick:
                self._reject("world_sim", bv.Rejection("conflicting_tick", f"a second, different tick for step {step}"))
            return self._done()
        if self.last_done == -1 and self.cur is None and step > 0 and self.joined_at is None:
            # A (re)started robot joins the running episode at its current step, with empty maps.
            self.joined_at, self.last_done = step, step - 1
            self._fx.append(Log("info", f"joining the episode at step {step} (maps rebuilt from fresh observations)"))
        self._store("world_sim", self.ticks, step, tick)
        self.newest_tick = step if self.newest_tick is None else max(self.newest_tick, step)
        if not self.lockstep and self.phase is not Phase.IDLE and step > self.cur:
            # Real time: the world moved on; drop this step (its peers drop it too) and take the new state.
            self.dropped["aborted_steps"] += 1
            self.exchange, self.phase, self.last_done, self.cur = None, Phase.IDLE, self.cur, None
        self._advance(now)
        return self._done()

    def on_pose(self, msg, now: float) -> list:
        self.io["world_in"] += 1
        pose = self._checked("pose", bv.check_pose(msg, self.rules, stamped_by_sim=not self.external_pose))
        if pose is None:
            return self._done()
        if pose.step is None:
            self.latest_pose = pose.position      # a real robot's driver: its own clock, the newest pose counts
        elif self._fresh(pose.step) and self._window("pose", pose.step, "pose", self.newest_tick,
                                                        bv.TICK_JUMP_STEPS):
            self._store("pose", self.poses, pose.step, pose.position)
        self._advance(now)
        return self._done()

    @_until_bound
    def on_observation(self, msg, now: float) -> list:
        self.io["world_in"] += 1
        obs = self._checked("observation", bv.check_observation(msg, self.rules, self.id))
        if obs is not None and self._window("observation", obs.step, "observation", self.newest_tick,
                                            bv.TICK_JUMP_STEPS):
            self.maps.integrate(Observation(obs.origin_col_px, obs.origin_row_px, obs.values, obs.inside_world))
            if self._fresh(obs.step):
                self._store("observation", self.obs_steps, obs.step, True)
        self._advance(now)
        return self._done()

    @_until_bound
    def on_weights(self, msg, now: float) -> list:
        self.io["world_in"] += 1
        w = self._checked("dual_coordinator", bv.check_dual_weights(msg, self.rules))
        if w is None:
            return self._done()
        self.dual_updates[w.update_index] = (w.valid_from_step, w.lambdas)
        self._prune_duals()
        self._advance(now)
        return self._done()

    def _prune_duals(self) -> None:
        """Keep the update in force at this robot's step and at most DUAL_AHEAD later ones."""
        base = self._base() or 0
        in_force = [k for k, (vf, _) in self.dual_updates.items() if vf <= base]
        keep_from = max(in_force) if in_force else -1
        ahead = sorted(k for k in self.dual_updates if k > keep_from)
        for k in [k for k in self.dual_updates if k < keep_from] + ahead[DUAL_AHEAD:]:
            del self.dual_updates[k]

    @_until_bound
    def on_beacon(self, msg, now: float) -> list:
        self.io["beacons_in"] += 1
        j = int(msg.robot_id)
        source = bv.ns(j) if 0 <= j < self.n else \
            f"beacon sender {msg.sender!r}" if _ROBOT_NAME.fullmatch(msg.sender) else "beacon sender (malformed)"
        b = self._checked(source, bv.check_beacon(msg, self.rules))
        if b is not None and b.robot != self.id \
                and self._window(source, b.step, "beacon", self._base(), bv.FUTURE_STEPS) \
                and self._fresh(b.step):
            heard = self.beacons.get(b.step)
            if heard is None:
                heard = {}
                self._store(source, self.beacons, b.step, heard)
            if b.robot not in heard:
                heard[b.robot] = b.position
            elif not np.array_equal(heard[b.robot], b.position):
                self._reject(source, bv.Rejection("conflicting_beacon", f"a second, different beacon for step "
                                                                        f"{b.step}"))
            self._advance(now)
        return self._done()

    @_until_bound
    def on_packet(self, peer: int, msg, now: float) -> list:
        self.io["packets_in"] += 1
        if peer not in self.subs:
            self.dropped["after_unsubscribe"] += 1      # queued before the subscription was dropped
            return self._done()
        src = bv.ns(peer)
        if self.policy is None:
            self._reject(src, bv.Rejection("no_gnn", "a GNN packet for a dcvt robot"))
            return self._done()
        if isinstance(msg, bytes):          # runtime.packet_path lean: the packet as CDR
            codec = self.codecs.get(peer)
            if codec is None:
                codec = self.codecs[peer] = wire.PacketCodec(wire.FRAME_ID, src)
            try:
                msg = codec.decode(msg)
            except wire.MalformedPacket as exc:
                self._reject(src, bv.Rejection("malformed_cdr", str(exc)))
                return self._done()
        pk = self._checked(src, bv.check_gnn_packet(msg, self.rules, peer, self.mode, self.widths,
                                                    self.cfg.model.gnn_hops, self.delayed_width))
        if pk is None or not self._window(src, pk.step, "packet", self._base(), bv.FUTURE_STEPS):
            return self._done()
        if not self._fresh(pk.step):
            self._reject(src, bv.Rejection("stale_step", f"packet for step {pk.step}, this robot is past it"))
            return self._done()
        pkt = Packet(peer, pk.step, pk.layer, pk.hop, pk.degree, pk.position, pk.features, pk.mode)
        if self.cur is None or pk.step > self.cur or self.exchange is None:
            self._buffer_packet(src, pkt)
        else:
            self._send(self.exchange.receive(pkt), now)
            self._advance(now)
        return self._done()

    def _buffer_packet(self, src: str, pkt: Packet) -> None:
        box = self.gnn_buffer.get(pkt.step)
        if box is None:
            box = {}
            self._store(src, self.gnn_buffer, pkt.step, box)
        key = (pkt.sender, pkt.layer, pkt.hop)
        if key in box:
            self.dropped["duplicate"] += 1           # a re-delivery (one packet per sender and round)
        else:
            box[key] = pkt

    # -- readiness and timeouts ---------------------------------------------------------------------
    @property
    def timer_period_s(self) -> float:
        """How often the node should call ``on_timer``: fast while discovery is polled, then slower."""
        return self.timeout_poll_s if self.ready else self.startup_poll_s

    def on_timer(self, now: float, discovery) -> list:
        """``discovery``: a Discovery, or a function returning one, called only when the counts are needed
        (each count is a query of the DDS graph, and most calls of a ready robot need none)."""
        counts = discovery if callable(discovery) else lambda: discovery
        if not self.ready:
            # Every live robot's beacon writer: all N at start, the tick's live robots for a robot that
            # (re)joins a running episode.
            # (beacon_mode cells: the cell topics are known from the first tick; the first round waits)
            peers = 0 if self.grid is not None else len(self.ticks[max(self.ticks)].live) if self.ticks else self.n
            d = counts()
            if self.info is not None and min(d.tick, d.pose, d.observation, d.dual, d.cmd_vel) >= 1 \
                    and d.beacon >= peers:
                self.ready = True
                self._announce(self.last_done + 1, now)
                self._fx.append(Log("info", f"ready after {now - self.t_created:.2f} s"))
                self._advance(now)    # a robot joining a running episode may hold its step's inputs already
            elif now - self._last_log_t > LOG_EVERY_S:
                self._last_log_t = now
                self._fx.append(Log("info", f"waiting for discovery: world_info={self.info is not None} "
                                            f"{dataclasses.asdict(d)} (beacon needs {peers})"))
            return self._done()
        if now - self._last_log_t > LOG_EVERY_S:
            self._last_log_t = now
            self._fx.append(Log("info", f"state: phase={self.phase.value} cur={self.cur} last_done={self.last_done} "
                                        f"ticks={sorted(self.ticks)} poses={sorted(self.poses)} "
                                        f"obs={sorted(self.obs_steps)[-3:]} dual={sorted(self.dual_updates)} "
                                        f"beacons={ {k: sorted(v) for k, v in self.beacons.items()} }"))
        rt = self.cfg.runtime
        first = self.cur == 0 or (self.joined_at is not None and self.cur == self.joined_at)
        if self.phase is Phase.BEACON:
            # new cell subscriptions (and a peer's new cell writer) are still being matched: wait longer
            limit = rt.first_round_timeout_s if first or self.beacon_cells_step == self.cur else rt.round_timeout_s
            heard = self.beacons.get(self.cur, {})
            missing = [j for j in self._expected_beacons(self.cur) if j not in heard]
            if missing and self._renew_due(now, self.phase_t0, first):
                if self.grid is None:
                    cells = frozenset({None})                                   # the one beacon topic
                else:
                    tick = self.ticks[self.cur]
                    where = dict(zip(tick.live, tick.cells))
                    cells = frozenset(where[j] for j in missing) & self.beacon_cells
                self._renew(RenewSubscriptions(cells=cells), f"no beacon from robots {missing}")
            if now - self.phase_t0 > limit:
                self._fx.append(Log("error", f"step {self.cur}: no beacon from robots {missing} within {limit} s; "
                                             f"acting without them"))
                self.dropped["beacon_timeout"] += 1
                self._beacons_done(now, force=True)
        elif self.phase is Phase.WEIGHTS and self.forced_weights is None and now - self.phase_t0 > rt.dual_wait_s:
            # The coordinator is down (or restarting): keep the last weights meanwhile.
            w = weights_for_step(self.dual_updates, self.cur, self.period, lockstep=False)
            if w is not None:
                self.dropped["dual_wait_timeout"] += 1
                self.forced_weights = w
                self._fx.append(Log("warning", f"step {self.cur}: dual update {self.cur // self.period} not "
                                               f"received within {rt.dual_wait_s} s; keeping the last weights "
                                               f"{np.round(w, 4).tolist()}"))
        elif self.phase is Phase.GNN:
            # A link whose subscription has not matched yet is still being discovered: wait longer.
            missing = self.exchange.missing()
            gnn = counts().gnn if missing else {}
            unmatched = [j for j in missing if j in self.subs and gnn.get(j, 0) == 0]
            limit = rt.first_round_timeout_s if unmatched else rt.packet_timeout_s
            if unmatched and self._renew_due(now, self.round_t0, first):
                self._renew(RenewSubscriptions(peers=frozenset(unmatched)),
                            f"GNN links {unmatched} not matched (layer {self.exchange.layer} hop {self.exchange.hop})")
            if now - self.round_t0 > limit:
                # Lost packets: go on with the links that arrived (logged once per peer, then counted).
                for j in self.exchange.missing():
                    self._reject(bv.ns(j), bv.Rejection("lost_packet", f"step {self.cur}: no packet for layer "
                                 f"{self.exchange.layer} hop {self.exchange.hop} within {limit} s; the round goes "
                                 f"on without this link"))
                was_silent = set(self.exchange.silent)
                self._send(self.exchange.give_up_round(), now)
                for j in sorted(self.exchange.silent - was_silent):
                    self._fx.append(Log("warning", f"step {self.cur}: robot_{j} missed "
                                                   f"{self.cfg.runtime.gnn_silent_rounds} GNN rounds in a row; "
                                                   f"this step's later rounds go on without it"))
        self._advance(now)
        return self._done()

    def _renew_due(self, now: float, since: float, first: bool) -> bool:
        """After renew_after_s of a wait (``since``: the phase's or the round's start), then 3x, 7x, ...:
        each renewal restarts DDS matching, so the gaps double to let a slow match finish.  A first
        step starts at 3x: every reader is new then and matching is slowest, but one that DDS never
        matches must still be renewed before the launcher's 60 s no-progress limit."""
        after = self.cfg.runtime.renew_after_s
        if not after:
            return False
        if self.renew_since != since:
            self.renew_since, self.renew_count = since, int(first)
        if now - since < after * (2 ** (self.renew_count + 1) - 1):
            return False
        self.renew_count += 1
        return True

    def _renew(self, fx: RenewSubscriptions, why: str) -> None:
        if not (fx.cells or fx.peers):
            return
        self.io["subscriptions_renewed"] += len(fx.cells) + len(fx.peers)
        if self.cur != self.renew_logged_step:       # one line per step
            self.renew_logged_step = self.cur
            self._fx.append(Log("warning", f"step {self.cur}: {why} after {self.cfg.runtime.renew_after_s} s; "
                                           f"renewing those subscriptions (further renewals counted)"))
        self._fx.append(fx)

    def _announce(self, step: int, now: float) -> None:
        self._ready_announced = (step, now)
        self._fx.append(AnnounceReady())

    def _announce_revival(self, step: int, now: float) -> None:
        """Marked dead: say it is ready again (world_sim then makes it live from a next step), at most
        once per step and once per round_timeout_s, so a dead robot cannot flood /swarm/status."""
        if self._ready_announced is not None:
            last_step, last_t = self._ready_announced
            if step == last_step or now - last_t < self.cfg.runtime.round_timeout_s:
                return
        self._fx.append(Log("warning", f"marked dead by world_sim at step {step}; announcing readiness again"))
        self._announce(step, now)

    # -- the step pipeline --------------------------------------------------------------------------
    def _advance(self, now: float) -> None:
        """Move the pipeline as far as the inputs received so far allow (possibly over several steps)."""
        while True:
            before = (self.phase, self.cur, self.last_done)
            if self.phase is Phase.IDLE:
                self._try_start(now)
            if self.phase is Phase.BEACON:
                self._beacons_done(now)
            if self.phase is Phase.WEIGHTS:
                self._try_act(now)
            if self.phase is Phase.GNN and self.exchange.done:
                with self.torch.no_grad():
                    v = self.policy._to_velocity(self.exchange.action()[None])[0]
                self.dropped.update(self.exchange.dropped)
                self.missing_links.update(self.exchange.missing_links)
                if self.mode == MODE_DELAYED:
                    self.prev_sent = self.exchange.sent
                self._finish_step(v, now)
            if (self.phase, self.cur, self.last_done) == before:
                return

    def _startable(self, step: int) -> bool:
        return step in self.ticks and (self.latest_pose is not None if self.external_pose else step in self.poses)

    def _try_start(self, now: float) -> None:
        if not self.ready or not self.ticks:
            return
        if self.lockstep:
            step = self.last_done + 1
            if step not in self.ticks and step in self.lost_ticks:
                step = self._skip_lost_ticks(step)
        else:
            # Real time: the newest state whose tick and pose are both in.
            ready = [s for s in self.ticks if s > self.last_done and self._startable(s)]
            if not ready:
                return
            step = max(ready)
        if not self._startable(step):
            return
        tick = self.ticks[step]
        if step >= tick.num_steps:
            if not self.episode_over:
                self.episode_over = True
                self._fx.append(Log("info", f"episode over at step {step}"))
                self._fx.append(Trace({"step": step, "final": True, "dropped": dict(self.dropped),
                                       "bad_input": self.rejections.as_dict()}))
            return
        if self.id not in tick.live:
            self._announce_revival(step, now)
            # It cannot act on a state it is not live in: go to the first later one it is live in.
            later = [s for s in sorted(self.ticks) if s > step and self.id in self.ticks[s].live]
            self.last_done = later[0] - 1 if later else max(self.ticks)
            return
        self.cur, self.phase, self.phase_t0 = step, Phase.BEACON, now
        self.step_t0 = now
        self.forced_weights = None
        self.pos = (self.latest_pose if self.external_pose else self.poses[step]).copy()   # fixed for the step
        self._prune(step)
        self._prune_duals()
        cell = None
        if self.grid is not None:
            tick = self.ticks[step]
            cell = tick.cells[tick.live.index(self.id)]
            block = self.grid.block(cell)
            if block != self.beacon_cells:
                self.beacon_cells, self.beacon_cells_step = block, step
                self._fx.append(BeaconCells(block))
        self.io["beacons_out"] += 1
        self._fx.append(PublishBeacon(step, self.pos.copy(), cell))

    def _skip_lost_ticks(self, step: int) -> int:
        """Go past the steps from ``step`` on whose ticks this robot dropped (its buffer was full: a
        restarted robot buffers ticks while it is still starting); returns the next step.  A lockstep
        tick comes once, so waiting for them would stall the robot for the rest of the episode;
        world_sim has marked it dead there or will, and takes it back when it announces readiness."""
        first = step
        while step not in self.ticks and step in self.lost_ticks:
            self.lost_ticks.discard(step)
            step += 1
        self.dropped["lost_steps"] += step - first
        self.last_done = step - 1
        self._fx.append(Log("warning", f"steps {first}..{step - 1}: their ticks were dropped here (buffer full); "
                                       f"going on at step {step}"))
        return step

    def _expected_beacons(self, step: int) -> list[int]:
        """Whose beacon this step waits for: the live robots in its block of cells (or all of them).
        Kept per tick: it is asked at every beacon, and finding it walks the tick's N robots."""
        tick = self.ticks[step]
        if self._expected[0] is not tick:
            peers = [j for j in tick.live if j != self.id] if self.grid is None else \
                expected_peers(self.id, tick.live, tick.cells, self.grid)
            self._expected = (tick, peers)
        return self._expected[1]

    def _beacons_done(self, now: float, force: bool = False) -> None:
        step = self.cur
        heard = self.beacons.get(step, {})
        if not force and any(j not in heard for j in self._expected_beacons(step)):
            return
        live = set(self.ticks[step].live)
        self.stats["beacon_s"].append(now - self.phase_t0)
        p = self.pos
        positions = {j: q for j, q in heard.items() if j in live}
        self.neighbours = neighbour_set(self.id, p, positions, self.r_c)
        self.neighbour_pos = np.array([positions[j] for j in self.neighbours]).reshape(-1, 2)
        self._update_subscriptions(step, p, positions)
        self.phase, self.phase_t0 = Phase.WEIGHTS, now

    def _update_subscriptions(self, step: int, p: np.ndarray, positions: dict) -> None:
        want = subscription_targets(self.id, p, positions, self.r_c, self.margin)
        created, dropped = sorted(want - self.subs), sorted(self.subs - want)
        self._fx += [Unsubscribe(j) for j in dropped] + [Subscribe(j) for j in created]
        self.subs = want
        held = sorted(self.subs)
        dist = [float(np.sqrt(((positions[j] - p) ** 2).sum())) for j in held]
        self.sub_state = {"held": held, "max_dist": max(dist) if dist else 0.0, "created": created, "dropped": dropped}

    def _try_act(self, now: float) -> None:
        step = self.cur
        if step not in self.obs_steps:
            return
        w = self.forced_weights if self.forced_weights is not None else \
            weights_for_step(self.dual_updates, step, self.period, self.lockstep)
        if w is None:
            return
        self.weights = w
        p = self.pos
        if self.controller == "dcvt":
            from .controllers import decentralized_goal
            goal = decentralized_goal(self.maps, p, self.neighbour_pos, w, self.cfg)
            self._finish_step(goal_velocity(p[None], goal[None], self.cfg)[0], now)
            return
        from .perception import perception_input
        torch = self.torch
        img = perception_input(self.maps, p, self.neighbour_pos, w, self.cfg)
        self.last_input = img
        with torch.no_grad():
            x0 = self.policy.net.perception(torch.from_numpy(img[None]))[0]
        if self.mode == MODE_DELAYED:
            self.exchange = DelayedExchange(self.policy.net, self.id, step, p, self.neighbours, x0, self.r_c,
                                            self.prev_sent)
        else:
            self.exchange = GnnExchange(self.policy.net, self.id, step, p, self.neighbours, x0, self.r_c,
                                        silent_rounds=self.cfg.runtime.gnn_silent_rounds)
        self.phase, self.phase_t0, self.round_t0 = Phase.GNN, now, now
        self.step_rounds = []
        self._send(self.exchange.start(), now)
        for pkt in self.gnn_buffer.pop(step, {}).values():
            self._send(self.exchange.receive(pkt), now)

    def _send(self, packets: list[Packet], now: float) -> None:
        loss = self.cfg.runtime.gnn_loss
        for pkt in packets:
            if (pkt.layer, pkt.hop) != (0, 0):      # a packet after the first closes a round
                self.step_rounds.append(now - self.round_t0)
                self.round_t0 = now
            if loss and self.loss_rng.random() < loss:
                self.dropped["injected_loss"] += 1      # lost on the radio: never published
                continue
            self.io["packets_out"] += 1
            self._fx.append(PublishPacket(pkt))

    def _finish_step(self, velocity: np.ndarray, now: float) -> None:
        step = self.cur
        v = np.asarray(velocity, np.float64)
        self._fx.append(PublishCommand(step, v))
        rounds = []
        if self.phase is Phase.GNN:
            if self.exchange.done and self.exchange.degree:
                self.step_rounds.append(now - self.round_t0)     # the last round ends here
            rounds = self.step_rounds
            self.stats["round_s"].extend(rounds)
        self.stats["step_s"].append(now - self.step_t0)
        self._fx.append(Trace(self._step_record(step, v, rounds)))
        self.exchange = None
        self.last_done, self.cur, self.phase = step, None, Phase.IDLE

    def _step_record(self, step: int, v: np.ndarray, rounds: list) -> dict:
        """The trace line of a finished step (the tests and the benchmark read these)."""
        rec = {"step": step, "pos": self.pos.tolist(), "neighbours": self.neighbours,
               "subs": self.sub_state["held"], "max_sub_dist": self.sub_state["max_dist"],
               "sub_created": self.sub_state["created"], "sub_dropped": self.sub_state["dropped"],
               "used_packets": None if self.exchange is None else self.exchange.used,
               "dropped": dict(self.dropped), "weights": self.weights.tolist(), "action": v.tolist(),
               "missing_links": {bv.ns(j): c for j, c in sorted(self.missing_links.items())},
               "bad_input": self.rejections.as_dict(),
               "map_seen_px": int(np.count_nonzero(self.maps.seen)),
               "beacon_s": self.stats["beacon_s"][-1], "step_s": self.stats["step_s"][-1], "round_s": rounds,
               "io": dict(self.io)}
        self.io.clear()
        if self.trace_inputs and self.controller == "lpac":
            rec["input"] = self.last_input.ravel().tolist()
        return rec
