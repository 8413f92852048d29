"""robot_node: one robot of the swarm as its own ROS 2 process (namespace robot_<i>).

It knows only what a robot would: its own observations (/<ns>/observation, integrated into its own
``ObservationMaps``), its pose (/<ns>/pose), the dual weights (/coverage/dual_weights), and what its
peers send it.  Per step t (announced on /world/tick) it:

  1. beacon round: publishes its position on /swarm/beacon and collects every live robot's beacon,
     keeping those within r_c (exact ``comm_adjacency`` test) as its neighbour set;
  2. keeps a subscription to /<peer>/gnn exactly for the live peers within r_c + margin
     (margin = 2 v_max dt: a peer beyond it cannot be in range at the next step), creating and
     dropping subscriptions as robots move;
  3. takes the field weights for step t (``gnn_exchange.weights_for_step``: in lockstep it waits for
     the update due at multiples of T);
  4. acts: ``dcvt`` = ``controllers.decentralized_goal`` + ``world.goal_velocity``; ``lpac`` =
     ``perception.perception_input`` -> CNN -> the paper's L x K GNN rounds over /<ns>/gnn
     (``gnn_exchange.GnnExchange``, every packet checked against the exact radius) -> MLP;
  5. publishes /<ns>/cmd_vel (TwistStamped whose stamp is the simulation time t * dt of the step the
     command answers; plain Twist with --cmd-vel-type twist).

Field operation: a GNN round waits --packet-timeout-s for each neighbour's packet, then goes on with
the links that arrived (a lost packet leaves its term out of that hop's sum); a due dual update that
does not come within --dual-wait-s leaves the last weights in force; every malformed, spoofed or
out-of-range input (packet, beacon, observation, pose, weights) is dropped, counted per source and
kind, and logged once per source and kind; a robot started while the episode runs joins at its
current step with empty maps.  --gnn delayed runs the delayed graph filter instead of the L x K
rounds: one packet per step with every layer's hop values of the previous step
(``gnn_exchange.DelayedExchange``).  --external-pose: the pose comes from a real robot's driver.

With --run-dir it appends one JSON line per step to <run-dir>/robot_<i>.trace.jsonl: its position,
neighbours, held subscriptions (and their largest distance), subscription changes, dropped-packet
counters, round latencies and the action; the launcher's tests and benchmark read these.

    python -m robot_node.node --config run/config.toml --robot 3 --controller dcvt
"""
from __future__ import annotations

import argparse
import array
import json
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter

from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from coverage_interfaces.msg import (Beacon, DualWeights, FieldObservation, GnnPacket, RobotStatus, StepTick,
                                     WorldInfo)
from world_sim import ros_common as rc
from world_sim.config import Config, load_config
from world_sim.lockstep import stamp_of_step, step_from_stamp
from world_sim.sensing import Observation, ObservationMaps
from world_sim.world import goal_velocity

from .gnn_exchange import (MODE_DELAYED, MODE_EXACT, DelayedExchange, GnnExchange, Packet, neighbour_set,
                           subscription_targets, weights_for_step)

CONTROLLERS = ("lpac", "dcvt")
GNN_MODES = ("exact", "delayed")
FUTURE_STEPS = 2          # a peer is at most one step ahead in lockstep; further ahead is bad input


class RobotNode(Node):
    def __init__(self, cfg: Config, robot: int, controller: str, model_path: str | None = None,
                 run_dir: Path | None = None, cmd_vel_type: str = "twist_stamped", lockstep: bool = True,
                 round_timeout_s: float = 10.0, first_round_timeout_s: float = 120.0, trace_inputs: bool = False,
                 gnn_mode: str = "exact", packet_timeout_s: float | None = None, gnn_loss: float = 0.0,
                 loss_seed: int = 0, dual_wait_s: float | None = None, external_pose: bool = False):
        n = cfg.robots.num_robots
        if not 0 <= robot < n:
            raise ValueError(f"robot index must be in 0..{n - 1}, got {robot}")
        if controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
        if cmd_vel_type not in ("twist_stamped", "twist"):
            raise ValueError(f"cmd_vel_type must be 'twist_stamped' or 'twist', got {cmd_vel_type!r}")
        if gnn_mode not in GNN_MODES:
            raise ValueError(f"gnn_mode must be one of {GNN_MODES}, got {gnn_mode!r}")
        if not 0.0 <= gnn_loss < 1.0:
            raise ValueError(f"gnn_loss must be in [0, 1), got {gnn_loss!r}")
        for name, value in (("round_timeout_s", round_timeout_s), ("packet_timeout_s", packet_timeout_s),
                            ("dual_wait_s", dual_wait_s)):
            if value is not None and not value > 0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        super().__init__("robot_node", namespace=rc.ns(robot),
                         parameter_overrides=[Parameter("use_sim_time", value=True)])
        self.cfg, self.id, self.n, self.controller = cfg, robot, n, controller
        for name, value in (("robot_id", robot), ("controller", controller), ("cmd_vel_type", cmd_vel_type),
                            ("lockstep", lockstep), ("round_timeout_s", round_timeout_s), ("gnn_mode", gnn_mode),
                            ("gnn_loss", gnn_loss), ("external_pose", external_pose)):
            self.declare_parameter(name, value)
        self.lockstep, self.cmd_vel_type = lockstep, cmd_vel_type
        self.round_timeout_s, self.first_round_timeout_s = round_timeout_s, first_round_timeout_s
        self.finished, self.fatal, self.exit_code = False, None, 0
        self.r_c = cfg.comm.comm_radius_m
        self.margin = 2.0 * cfg.dynamics.max_speed_m_per_s * cfg.dynamics.dt_s
        self.trace_inputs = trace_inputs
        self.gnn_mode, self.external_pose = gnn_mode, external_pose
        # A round waits this long for a neighbour's packet, then goes on with the links that arrived.
        self.packet_timeout_s = packet_timeout_s or round_timeout_s
        self.dual_wait_s = dual_wait_s or round_timeout_s
        self.gnn_loss = gnn_loss          # injected loss at the sender (tests, experiments)
        self.loss_rng = np.random.default_rng([loss_seed, robot])
        self.size_m = cfg.world.size_m
        self.bad: Counter = Counter()     # (source, kind) -> count of rejected inputs
        self.missing_links: Counter = Counter()
        self.prev_sent = None             # delayed GNN: this robot's hop values of its last step
        self.latest_pose = None
        self.joined_at = None

        m = cfg.fields.num_fields
        self.maps = ObservationMaps(m, cfg.world.size_px, cfg.sensing.local_map_px // 2)
        self.workspace: dict = {}
        self.policy = None
        if controller == "dcvt":
            from . import controllers  # noqa: F401 - imported now (torch with it), not in the first step
        if controller == "lpac":
            import torch
            torch.set_num_threads(1)
            from .lpac import LpacPolicy
            from .registry import DEFAULT_MODEL
            self.torch = torch
            self.policy = LpacPolicy.load(model_path or DEFAULT_MODEL, cfg)

        # Inputs of the step pipeline.
        self.ticks: dict[int, StepTick] = {}
        self.poses: dict[int, np.ndarray] = {}
        self.obs_steps: set[int] = set()
        self.dual_updates: dict[int, tuple[int, np.ndarray]] = {}
        self.beacons: dict[int, dict[int, np.ndarray]] = defaultdict(dict)
        self.gnn_buffer: dict[int, list[Packet]] = defaultdict(list)
        self.world_info: WorldInfo | None = None

        # Step state.
        self.cur: int | None = None          # step in progress
        self.phase = "idle"
        self.last_done = -1
        self.exchange: GnnExchange | None = None
        self.peer_subs: dict = {}            # peer -> Subscription of /<peer>/gnn
        self.sub_events: list = []
        self.dropped: Counter = Counter()
        self.stats = {"round_s": [], "beacon_s": [], "step_s": []}

        latched1 = rc.qos(1, latched=True)
        depth_gnn = 2 * cfg.model.gnn_layers * max(cfg.model.gnn_hops, 1) + 2
        self.gnn_qos = rc.qos(depth_gnn, latched=True)
        self.sub_tick = self.create_subscription(StepTick, rc.TICK, rc.guard(self, self._on_tick), latched1)
        self.sub_info = self.create_subscription(WorldInfo, rc.WORLD_INFO, rc.guard(self, self._on_info), latched1)
        # A real robot's driver publishes volatile (often best-effort) poses; world_sim latches them.
        self.sub_pose = self.create_subscription(PoseStamped, rc.robot_topic(robot, "pose"),
                                                 rc.guard(self, self._on_pose),
                                                 rc.sensor_qos() if external_pose else latched1)
        self.sub_obs = self.create_subscription(FieldObservation, rc.robot_topic(robot, "observation"),
                                                rc.guard(self, self._on_obs), latched1)
        self.sub_dual = self.create_subscription(DualWeights, rc.DUAL, rc.guard(self, self._on_dual),
                                                 rc.qos(4, latched=True))
        self.sub_beacon = self.create_subscription(Beacon, rc.BEACON, rc.guard(self, self._on_beacon),
                                                   rc.qos(2 * n + 4, latched=True))
        self.pub_beacon = self.create_publisher(Beacon, rc.BEACON, rc.qos(2 * n + 4, latched=True))
        self.pub_gnn = self.create_publisher(GnnPacket, rc.robot_topic(robot, "gnn"), self.gnn_qos)
        cmd_type = TwistStamped if cmd_vel_type == "twist_stamped" else Twist
        self.pub_cmd = self.create_publisher(cmd_type, rc.robot_topic(robot, "cmd_vel"), rc.qos(10))
        self.pub_status = self.create_publisher(RobotStatus, rc.STATUS, latched1)
        self.ready = False
        self.t_created = time.monotonic()
        self.trace = None
        if run_dir is not None:
            # appended: a restarted robot continues the file (the launcher clears it per run)
            self.trace = open(Path(run_dir) / f"{rc.ns(robot)}.trace.jsonl", "a")
        self.create_timer(min(0.1, self.packet_timeout_s / 4), rc.guard(self, self._on_timer),
                          clock=rc.steady_clock())

    # -- bad input: dropped, counted per source and kind, logged once per source and kind ---------
    def _reject(self, source: str, kind: str, detail: str) -> None:
        self.bad[(source, kind)] += 1
        self.dropped[kind] += 1
        if self.bad[(source, kind)] == 1:
            self.get_logger().warning(f"dropped {kind} input from {source}: {detail} (further ones counted, "
                                      f"not logged)")

    def _position_ok(self, source: str, x: float, y: float, what: str) -> bool:
        if not (np.isfinite(x) and np.isfinite(y)):
            self._reject(source, "non_finite", f"{what} position ({x}, {y})")
            return False
        if not (0.0 <= x <= self.size_m and 0.0 <= y <= self.size_m):
            self._reject(source, "outside_world", f"{what} position ({x}, {y}) m outside [0, {self.size_m}] m")
            return False
        return True

    def _step_ok(self, source: str, step: int, what: str) -> bool:
        """A packet for a step already done is stale; one far ahead of this robot's step is bad input."""
        if not self.ticks and self.last_done == -1:
            return True          # the episode's step is not known yet (a robot joining a running episode)
        base = self.cur if self.cur is not None else self.last_done + 1
        if step > base + FUTURE_STEPS:
            self._reject(source, "future_step", f"{what} for step {step} while this robot is at step {base}")
            return False
        return True

    # -- inputs -----------------------------------------------------------------------------------
    def _on_info(self, msg: WorldInfo):
        if msg.num_robots != self.n or abs(msg.comm_radius_m - self.r_c) > 0 or \
                abs(msg.dt_s - self.cfg.dynamics.dt_s) > 0:
            raise ValueError(f"world_sim runs num_robots={msg.num_robots}, comm_radius_m={msg.comm_radius_m}, "
                             f"dt_s={msg.dt_s}; this robot's config has {self.n}, {self.r_c}, {self.cfg.dynamics.dt_s}")
        self.world_info = msg

    def _on_tick(self, msg: StepTick):
        if any(not 0 <= j < self.n for j in msg.live):
            self._reject("world_sim", "bad_tick", f"tick {msg.step} lists live robots {list(msg.live)}")
            return
        if self.last_done == -1 and self.cur is None and msg.step > 0 and self.joined_at is None:
            # A (re)started robot joins the running episode at its current step, with empty maps.
            self.joined_at = int(msg.step)
            self.last_done = int(msg.step) - 1
            self.get_logger().info(f"joining the episode at step {msg.step} (maps rebuilt from fresh observations)")
        self.ticks[int(msg.step)] = msg
        if not self.lockstep and self.phase != "idle" and msg.step > self.cur:
            # Real time: the world moved on; drop this step (its peers drop it too) and take the new state.
            self.dropped["aborted_steps"] += 1
            self.exchange, self.phase, self.last_done, self.cur = None, "idle", self.cur, None
        self._advance()

    def _on_pose(self, msg: PoseStamped):
        x, y = msg.pose.position.x, msg.pose.position.y
        if not self._position_ok("pose", x, y, "pose"):
            return
        p = np.array([x, y], np.float64)
        if self.external_pose:
            self.latest_pose = p      # a real robot's driver: its own clock, the newest pose counts
        else:
            try:
                step = self._stamp_step(msg.header.stamp)
            except ValueError as exc:
                self._reject("pose", "off_grid_stamp", str(exc))
                return
            self.poses[step] = p
        self._advance()

    def _on_obs(self, msg: FieldObservation):
        shape = (int(msg.num_fields), int(msg.height_px), int(msg.width_px))
        values = np.asarray(msg.values, np.float32)
        if shape[0] != self.cfg.fields.num_fields or values.size != shape[0] * shape[1] * shape[2] \
                or len(msg.inside_world) != shape[1] * shape[2]:
            self._reject("observation", "wrong_size", f"step {msg.step}: values has {values.size} entries and "
                         f"inside_world {len(msg.inside_world)} for num_fields x height x width = {shape}")
            return
        if not np.isfinite(values).all():
            self._reject("observation", "non_finite", f"step {msg.step}: {int((~np.isfinite(values)).sum())} values")
            return
        inside = np.frombuffer(bytes(msg.inside_world), np.uint8).reshape(shape[1:]).astype(bool)
        try:
            self.maps.integrate(Observation(int(msg.origin_col_px), int(msg.origin_row_px), values.reshape(shape),
                                            inside))
        except (ValueError, IndexError) as exc:
            self._reject("observation", "bad_window", f"step {msg.step}: origin ({msg.origin_col_px}, "
                         f"{msg.origin_row_px}) px: {exc}")
            return
        self.obs_steps.add(int(msg.step))
        self._advance()

    def _on_dual(self, msg: DualWeights):
        w = np.asarray(msg.lambdas, np.float64)
        if w.shape != (self.cfg.fields.num_fields,) or not np.isfinite(w).all() or (w < 0).any():
            self._reject("dual_coordinator", "bad_weights", f"update {msg.update_index}: lambdas must be "
                         f"{self.cfg.fields.num_fields} finite non-negative values, got {list(msg.lambdas)!r}")
            return
        self.dual_updates[int(msg.update_index)] = (int(msg.valid_from_step), w)
        self._advance()

    def _on_beacon(self, msg: Beacon):
        j = int(msg.robot_id)
        if not 0 <= j < self.n:
            self._reject(f"beacon sender {msg.sender!r}", "unknown_sender", f"robot_id {j} not in 0..{self.n - 1}")
            return
        if msg.sender != rc.ns(j):
            self._reject(rc.ns(j), "spoofed_sender", f"beacon names sender {msg.sender!r} for robot_id {j}")
            return
        if j == self.id or not self._position_ok(rc.ns(j), msg.x_m, msg.y_m, "beacon") \
                or not self._step_ok(rc.ns(j), int(msg.step), "beacon"):
            return
        if self.cur is None or msg.step >= self.cur:
            self.beacons[int(msg.step)][j] = np.array([msg.x_m, msg.y_m], np.float64)
            self._advance()

    def _on_gnn(self, peer: int, msg: GnnPacket):
        if peer not in self.peer_subs:
            self.dropped["after_unsubscribe"] += 1      # queued before the subscription was dropped
            return
        src = rc.ns(peer)
        if msg.sender != src:
            self._reject(src, "spoofed_sender", f"packet on /{src}/gnn names sender {msg.sender!r}")
            return
        want_mode = MODE_DELAYED if self.gnn_mode == "delayed" else MODE_EXACT
        if msg.mode != want_mode:
            self._reject(src, "wrong_mode", f"packet mode {msg.mode}, this swarm runs the {self.gnn_mode} GNN")
            return
        if not self._position_ok(src, msg.sender_x_m, msg.sender_y_m, "packet sender") \
                or not self._step_ok(src, int(msg.step), "packet"):
            return
        feats = np.asarray(msg.features, np.float32)
        if feats.size != self._packet_width(int(msg.layer)):
            self._reject(src, "wrong_length", f"step {msg.step} layer {msg.layer} hop {msg.hop}: {feats.size} "
                         f"features, expected {self._packet_width(int(msg.layer))}")
            return
        if not np.isfinite(feats).all():
            self._reject(src, "non_finite", f"step {msg.step} layer {msg.layer} hop {msg.hop}: "
                         f"{int((~np.isfinite(feats)).sum())} NaN/Inf features")
            return
        pkt = Packet(peer, int(msg.step), int(msg.layer), int(msg.hop), int(msg.sender_degree),
                     np.array([msg.sender_x_m, msg.sender_y_m]), feats, int(msg.mode))
        if pkt.step <= self.last_done or (self.cur is not None and pkt.step < self.cur):
            self._reject(src, "stale_step", f"packet for step {pkt.step}, this robot is past it")
            return
        if self.cur is None or pkt.step > self.cur or self.exchange is None:
            self.gnn_buffer[pkt.step].append(pkt)
            return
        self._send(self.exchange.receive(pkt))
        self._advance()

    def _packet_width(self, layer: int) -> int:
        gnn = self.policy.net.gnn
        if self.gnn_mode == "delayed":
            return sum(g.hops * g.taps[0].in_features for g in gnn)
        return gnn[layer].taps[0].in_features if 0 <= layer < len(gnn) else -1

    def _stamp_step(self, stamp) -> int:
        return step_from_stamp(stamp.sec, stamp.nanosec, self.cfg.dynamics.dt_s)

    # -- readiness and timeouts -------------------------------------------------------------------
    def _readiness(self) -> dict:
        return {"world_info": self.world_info is not None, "tick": self.sub_tick.get_publisher_count(),
                "pose": self.sub_pose.get_publisher_count(), "observation": self.sub_obs.get_publisher_count(),
                "dual": self.sub_dual.get_publisher_count(), "beacon": self.sub_beacon.get_publisher_count(),
                "cmd_vel": self.pub_cmd.get_subscription_count()}

    def _announce_ready(self):
        msg = RobotStatus(robot=rc.ns(self.id), robot_id=self.id, ready=True, controller=self.controller)
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_status.publish(msg)

    def _on_timer(self):
        if not self.ready:
            r = self._readiness()
            # Every live robot's beacon writer: all N at start, the tick's live robots for a robot that
            # (re)joins a running episode.
            peers = len(self.ticks[max(self.ticks)].live) if self.ticks else self.n
            if r["world_info"] and min(r["tick"], r["pose"], r["observation"], r["dual"], r["cmd_vel"]) >= 1 \
                    and r["beacon"] >= peers:
                self.ready = True
                self._announce_ready()
                self.get_logger().info(f"ready after {time.monotonic() - self.t_created:.2f} s")
                self._advance()     # a robot joining a running episode may hold its step's inputs already
            elif time.monotonic() - getattr(self, "_last_wait_log", self.t_created) > 10.0:
                self._last_wait_log = time.monotonic()
                self.get_logger().info(f"waiting for discovery: {r} (beacon needs {self.n})")
            return
        if time.monotonic() - getattr(self, "_last_state_log", self.t_created) > 10.0:
            self._last_state_log = time.monotonic()
            self.get_logger().info(
                f"state: phase={self.phase} cur={self.cur} last_done={self.last_done} ticks={sorted(self.ticks)} "
                f"poses={sorted(self.poses)} obs={sorted(self.obs_steps)[-3:]} dual={sorted(self.dual_updates)} "
                f"beacons={ {k: sorted(v) for k, v in self.beacons.items()} }")
        now = time.monotonic()
        first = self.cur == 0 or (self.joined_at is not None and self.cur == self.joined_at)
        if self.phase == "beacon":
            limit = self.first_round_timeout_s if first else self.round_timeout_s
            if now - self.phase_t0 > limit:
                tick = self.ticks[self.cur]
                missing = [j for j in tick.live if j != self.id and j not in self.beacons[self.cur]]
                self.get_logger().error(f"step {self.cur}: no beacon from robots {missing} within {limit} s; "
                                        f"acting without them")
                self.dropped["beacon_timeout"] += 1
                self._beacons_done(force=True)
        elif self.phase == "weights" and now - self.phase_t0 > self.dual_wait_s:
            # The coordinator is down (or restarting): keep the last weights meanwhile.
            w = weights_for_step(self.dual_updates, self.cur, self.cfg.dual.period_steps, lockstep=False)
            if w is not None:
                self.dropped["dual_wait_timeout"] += 1
                self.get_logger().warning(f"step {self.cur}: dual update {self.cur // self.cfg.dual.period_steps} "
                                          f"not received within {self.dual_wait_s} s; keeping the last weights "
                                          f"{np.round(w, 4).tolist()}")
                self._try_act(w)
        elif self.phase == "gnn" and self.exchange is not None:
            # A link whose subscription has not matched yet is still being discovered: wait longer.
            unmatched = [j for j in self.exchange.missing()
                         if j in self.peer_subs and self.peer_subs[j].get_publisher_count() == 0]
            limit = self.first_round_timeout_s if unmatched else self.packet_timeout_s
            if now - self._round_t0 > limit:
                # Lost packets: go on with the links that arrived (logged once per peer, then counted).
                for j in self.exchange.missing():
                    self._reject(rc.ns(j), "lost_packet", f"step {self.cur}: no packet for layer "
                                 f"{self.exchange.layer} hop {self.exchange.hop} within {limit} s; the round "
                                 f"goes on without this link")
                self._send(self.exchange.give_up_round())
                self._advance()

    # -- the step pipeline ------------------------------------------------------------------------
    def _advance(self):
        """Move the current step's pipeline as far as the inputs received so far allow."""
        if self.phase == "idle":
            self._try_start()
        if self.phase == "beacon":
            self._beacons_done()
        if self.phase == "weights":
            self._try_act()
        if self.phase == "gnn" and self.exchange is not None and self.exchange.done:
            with self.torch.no_grad():
                v = self.policy._to_velocity(self.exchange.action()[None])[0]
            self.dropped.update(self.exchange.dropped)
            self.missing_links.update(self.exchange.missing_links)
            if self.gnn_mode == "delayed":
                self.prev_sent = self.exchange.sent
            self._finish_step(v)

    def _try_start(self):
        if not self.ready or not self.ticks:
            return
        if self.lockstep:
            step = self.last_done + 1
        else:
            step = max(self.ticks)          # real time: always the newest state
            if step <= self.last_done:
                return
        tick = self.ticks.get(step)
        pose = self.latest_pose if self.external_pose else self.poses.get(step)
        if tick is None or pose is None:      # the observation is needed only to act
            return
        if step >= tick.num_steps:
            if not self.finished_episode_logged:
                self.finished_episode_logged = True
                self.get_logger().info(f"episode over at step {step}")
                self._write_trace({"step": step, "final": True, "dropped": dict(self.dropped)})
            return
        if self.id not in tick.live:
            # Marked dead (e.g. it joined too late for a step): say it is ready again, world_sim then
            # makes it live from a next step.
            self.get_logger().warning(f"marked dead by world_sim at step {step}; announcing readiness again")
            self._announce_ready()
            # It cannot act on a state it is not live in: go to the first later one it is live in.
            later = [s for s in sorted(self.ticks) if s > step and self.id in self.ticks[s].live]
            self.last_done = later[0] - 1 if later else max(self.ticks)
            if later:
                self._try_start()
            return
        self.cur, self.phase, self.phase_t0 = step, "beacon", time.monotonic()
        self.pos = pose.copy()          # this step's position, fixed for the whole step
        self.step_t0 = self.phase_t0
        for old in [s for s in self.gnn_buffer if s < step]:
            self.dropped["stale_step"] += len(self.gnn_buffer.pop(old))
        for old in [s for s in self.beacons if s < step]:
            del self.beacons[old]
        p = self.pos
        b = Beacon(sender=rc.ns(self.id), robot_id=self.id, step=step, x_m=float(p[0]), y_m=float(p[1]))
        b.header.stamp.sec, b.header.stamp.nanosec = stamp_of_step(step, self.cfg.dynamics.dt_s)
        b.header.frame_id = "world"
        self.pub_beacon.publish(b)

    finished_episode_logged = False

    def _beacons_done(self, force: bool = False):
        step = self.cur
        tick = self.ticks[step]
        heard = self.beacons[step]
        live = {int(j) for j in tick.live}
        if not force and any(j not in heard for j in live if j != self.id):
            return
        self.stats["beacon_s"].append(time.monotonic() - self.phase_t0)
        p = self.pos
        positions = {j: q for j, q in heard.items() if j in live}
        self.neighbours = neighbour_set(self.id, p, positions, self.r_c)
        self.neighbour_pos = np.array([positions[j] for j in self.neighbours]).reshape(-1, 2)
        self._update_subscriptions(step, p, positions)
        self.phase, self.phase_t0 = "weights", time.monotonic()
        self._try_act()

    def _update_subscriptions(self, step: int, p: np.ndarray, positions: dict):
        want = subscription_targets(self.id, p, positions, self.r_c, self.margin)
        created, dropped = sorted(want - set(self.peer_subs)), sorted(set(self.peer_subs) - want)
        for j in dropped:
            self.destroy_subscription(self.peer_subs.pop(j))
        for j in created:
            self.peer_subs[j] = self.create_subscription(GnnPacket, rc.robot_topic(j, "gnn"),
                                                         rc.guard(self, lambda msg, j=j: self._on_gnn(j, msg)),
                                                         self.gnn_qos)
        if created or dropped:
            self.sub_events.append({"step": step, "created": created, "dropped": dropped})
        held = sorted(self.peer_subs)
        dist = [float(np.sqrt(((positions[j] - p) ** 2).sum())) for j in held]
        self.sub_state = {"held": held, "max_dist": max(dist) if dist else 0.0, "created": created, "dropped": dropped}

    def _try_act(self, weights: np.ndarray | None = None):
        step = self.cur
        if step not in self.obs_steps:
            return
        w = weights if weights is not None else \
            weights_for_step(self.dual_updates, step, self.cfg.dual.period_steps, self.lockstep)
        if w is None:
            return
        self.weights = w
        p = self.pos
        if self.controller == "dcvt":
            from .controllers import decentralized_goal
            goal = decentralized_goal(self.maps, p, self.neighbour_pos, w, self.cfg, self.workspace)
            self._finish_step(goal_velocity(p[None], goal[None], self.cfg)[0])
            return
        from .perception import perception_input
        torch = self.torch
        img = perception_input(self.maps, p, self.neighbour_pos, w, self.cfg)
        self.last_input = img
        with torch.no_grad():
            x0 = self.policy.net.perception(torch.from_numpy(img[None]))[0]
        if self.gnn_mode == "delayed":
            self.exchange = DelayedExchange(self.policy.net, self.id, step, p, self.neighbours, x0, self.r_c,
                                            self.prev_sent)
        else:
            self.exchange = GnnExchange(self.policy.net, self.id, step, p, self.neighbours, x0, self.r_c)
        self.phase, self.phase_t0 = "gnn", time.monotonic()
        self._round_t0 = self.phase_t0
        self.step_rounds = []
        self._send(self.exchange.start())
        for pkt in self.gnn_buffer.pop(step, []):
            self._send(self.exchange.receive(pkt))
        self._advance()

    def _send(self, packets: list[Packet]):
        now = time.monotonic()
        for pkt in packets:
            if (pkt.layer, pkt.hop) != (0, 0):      # a packet after the first closes a round
                self.step_rounds.append(now - self._round_t0)
                self._round_t0 = now
            if self.gnn_loss and self.loss_rng.random() < self.gnn_loss:
                self.dropped["injected_loss"] += 1      # lost on the radio: never published
                continue
            m = GnnPacket(sender=rc.ns(self.id), step=pkt.step, mode=pkt.mode, layer=pkt.layer, hop=pkt.hop,
                          sender_degree=pkt.degree, sender_x_m=float(pkt.position[0]),
                          sender_y_m=float(pkt.position[1]))
            m.features = array.array("f", np.ascontiguousarray(pkt.features, np.float32).tobytes())
            m.header.stamp.sec, m.header.stamp.nanosec = stamp_of_step(pkt.step, self.cfg.dynamics.dt_s)
            m.header.frame_id = "world"
            self.pub_gnn.publish(m)

    def _finish_step(self, velocity: np.ndarray):
        step = self.cur
        v = np.asarray(velocity, np.float64)
        if self.cmd_vel_type == "twist_stamped":
            msg = TwistStamped()
            msg.header.stamp.sec, msg.header.stamp.nanosec = stamp_of_step(step, self.cfg.dynamics.dt_s)
            msg.header.frame_id = rc.ns(self.id)
            msg.twist.linear.x, msg.twist.linear.y = float(v[0]), float(v[1])
        else:
            msg = Twist()
            msg.linear.x, msg.linear.y = float(v[0]), float(v[1])
        self.pub_cmd.publish(msg)
        if self.exchange is not None and self.phase == "gnn" and not self.exchange.done:
            self.dropped.update(self.exchange.dropped)
        rounds = []
        if self.exchange is not None and self.phase == "gnn":
            if self.exchange.done and self.exchange.degree:
                self.step_rounds.append(time.monotonic() - self._round_t0)   # the last round ends here
            rounds = self.step_rounds
            self.stats["round_s"] += rounds
        self.stats["step_s"].append(time.monotonic() - self.step_t0)
        if self.trace is not None:
            self._write_trace(self._step_record(step, v, rounds))
        self.exchange = None
        self.last_done, self.cur, self.phase = step, None, "idle"
        for old in [s for s in self.poses if s < step]:
            del self.poses[old]
        for old in [s for s in self.ticks if s < step]:
            del self.ticks[old]
        self._advance()

    def _step_record(self, step: int, v: np.ndarray, rounds: list) -> dict:
        """The trace line of a finished step (the tests and the benchmark read these)."""
        rec = {"step": step, "pos": self.pos.tolist(), "neighbours": self.neighbours,
               "subs": self.sub_state["held"], "max_sub_dist": self.sub_state["max_dist"],
               "sub_created": self.sub_state["created"], "sub_dropped": self.sub_state["dropped"],
               "used_packets": None if self.exchange is None else self.exchange.used,
               "dropped": dict(self.dropped), "weights": self.weights.tolist(), "action": v.tolist(),
               "missing_links": {rc.ns(j): c for j, c in sorted(self.missing_links.items())},
               "bad_input": {f"{src}:{kind}": c for (src, kind), c in sorted(self.bad.items())},
               "map_seen_px": int(self.maps.seen.sum()),
               "beacon_s": self.stats["beacon_s"][-1], "step_s": self.stats["step_s"][-1], "round_s": rounds}
        if self.trace_inputs and self.controller == "lpac":
            rec["input"] = self.last_input.ravel().tolist()
        return rec

    def _write_trace(self, rec: dict):
        if self.trace is not None:
            self.trace.write(json.dumps(rec) + "\n")
            self.trace.flush()

    def close(self):
        if self.trace is not None:
            self.trace.close()
            self.trace = None


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True, help="resolved TOML config of the run")
    ap.add_argument("--robot", type=int, required=True, help="robot index i (namespace robot_<i>)")
    ap.add_argument("--controller", default="dcvt", choices=CONTROLLERS)
    ap.add_argument("--model", default=None, help="LPAC checkpoint (default: robot_node/models/lpac_cpu.pt)")
    ap.add_argument("--run-dir", default=None, help="run folder for the per-step trace")
    ap.add_argument("--realtime", action="store_true", help="act on the newest state, no waiting for lambda")
    ap.add_argument("--cmd-vel-type", default="twist_stamped", choices=("twist_stamped", "twist"))
    ap.add_argument("--round-timeout-s", type=float, default=10.0)
    ap.add_argument("--first-round-timeout-s", type=float, default=120.0)
    ap.add_argument("--trace-inputs", action="store_true", help="log the LPAC input image per step")
    ap.add_argument("--gnn", default="exact", choices=GNN_MODES,
                    help="exact: L x K rounds per step; delayed: one packet of last step's hop values per step")
    ap.add_argument("--packet-timeout-s", type=float, default=None,
                    help="a GNN round waits this long for a packet, then goes on without that link "
                         "(default: --round-timeout-s)")
    ap.add_argument("--gnn-loss", type=float, default=0.0, help="injected GNN packet loss at the sender, 0..1")
    ap.add_argument("--loss-seed", type=int, default=0)
    ap.add_argument("--dual-wait-s", type=float, default=None,
                    help="lockstep: wait this long for a due dual update, then keep the last weights "
                         "(default: --round-timeout-s)")
    ap.add_argument("--external-pose", action="store_true",
                    help="the pose comes from a real robot's driver (its own clock): act on the newest one")
    return ap


def main(argv: list[str] | None = None) -> int:
    args, ros_args = build_parser().parse_known_args(argv)
    cfg = load_config(args.config)
    return rc.run_node(lambda: RobotNode(cfg, args.robot, args.controller, args.model,
                                         Path(args.run_dir) if args.run_dir else None, args.cmd_vel_type,
                                         not args.realtime, args.round_timeout_s, args.first_round_timeout_s,
                                         args.trace_inputs, args.gnn, args.packet_timeout_s, args.gnn_loss,
                                         args.loss_seed, args.dual_wait_s, args.external_pose), ros_args)


if __name__ == "__main__":
    rc.exit_process(main())
