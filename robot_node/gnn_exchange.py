"""One robot's side of the exact decentralized LPAC GNN, as a pure state machine (no ROS).

Protocol of one control step t (what robot_node runs over topics):

  round B (beacon): every live robot broadcasts its position; each receiver keeps the senders
      within r_c (d^2 <= r_c^2, the exact test of ``world.comm_adjacency``): its neighbour set
      N_i(t) and degree deg_i.  The same beacon tells it which peers are within r_c + margin, the
      only peers whose GNN topics it keeps a subscription to (``subscription_targets``).
  rounds (l, k), l = 0..L-1, k = 0..K-1: robot i sends y = (S^k X_l)_i, the value it holds for hop k
      of layer l, with its degree and position; on receiving y_j from every j in N_i(t) it forms
      (S^{k+1} X_l)_i = sum_j y_j / sqrt(deg_i deg_j) (``lpac.neighbour_sum``, summed in ascending
      sender order like ``lpac.staged_forward``).  After hop K it applies the layer
      (``GraphFilter.combine`` + ReLU) and starts layer l+1.  After layer L it acts (``net.action``).

Every packet is checked on arrival: wrong step, sender outside N_i(t) or beyond the exact radius
(from the position in the packet), or a malformed feature vector is dropped and counted, never used.
The result equals ``staged_forward`` bit for bit, hence the batched network to float rounding.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import torch

from .lpac import LpacNet, delayed_robot_step, neighbour_sum, pack_delayed, unpack_delayed


class GnnProtocolError(ValueError):
    """A packet that contradicts the protocol (e.g. a sender sent two different values for one round)."""


def neighbour_set(own_id: int, own_pos: np.ndarray, positions: dict[int, np.ndarray], comm_radius_m: float,
                  live=None) -> list[int]:
    """Peers within r_c of ``own_pos`` (ascending ids), with the exact test of ``comm_adjacency``."""
    p = np.asarray(own_pos, np.float64)
    r2 = comm_radius_m * comm_radius_m
    out = []
    for j in sorted(positions):
        if j == own_id or (live is not None and j not in live):
            continue
        if ((np.asarray(positions[j], np.float64) - p) ** 2).sum() <= r2:
            out.append(j)
    return out


def subscription_targets(own_id: int, own_pos: np.ndarray, positions: dict[int, np.ndarray],
                         comm_radius_m: float, margin_m: float, live=None) -> set[int]:
    """Peers within r_c + margin: the only ones whose GNN topic a robot may subscribe to.

    With margin >= 2 v_max dt, a peer beyond it now cannot be within r_c at the next step (both move
    at most v_max dt), so a subscription created at step t is in place before it can be needed; the
    config's margin (``subscription_margin_m``) is several such steps, so that DDS has also matched it.
    """
    reach = comm_radius_m + margin_m
    p = np.asarray(own_pos, np.float64)
    return {j for j, q in positions.items()
            if j != own_id and (live is None or j in live)
            and ((np.asarray(q, np.float64) - p) ** 2).sum() <= reach * reach}


MODE_EXACT, MODE_DELAYED = 0, 1      # coverage_interfaces/GnnPacket.MODE_*


@dataclass
class Packet:
    """What a robot sends for one round (maps 1:1 to coverage_interfaces/GnnPacket)."""
    sender: int
    step: int
    layer: int
    hop: int
    degree: int
    position: np.ndarray
    features: np.ndarray      # float32 (width,)
    mode: int = MODE_EXACT


def _squared_distance(p, q) -> float:
    """((p - q) ** 2).sum() in float64 as comm_adjacency forms it (the same two products and one sum),
    on Python floats: cheaper than numpy for one pair."""
    dx, dy = float(p[0]) - float(q[0]), float(p[1]) - float(q[1])
    return dx * dx + dy * dy


def _from_a_neighbour(ex, pkt: Packet) -> bool:
    """This step's packet from a neighbour within the exact radius (by its position); else counted."""
    if pkt.step != ex.step:
        ex.dropped["wrong_step"] += 1
    elif pkt.sender not in ex._nbset:
        ex.dropped["not_neighbour"] += 1
    elif _squared_distance(pkt.position, ex.position) > ex.comm_radius_m * ex.comm_radius_m:
        ex.dropped["out_of_range"] += 1
    else:
        return True
    return False


@dataclass
class GnnExchange:
    """Robot ``robot``'s exact GNN for one step: feed it packets, send what it returns.

    ``start()`` returns the first packet; ``receive(pkt)`` returns the packets that became due
    (possibly several rounds at once when buffered packets complete them); ``done`` / ``features``
    give the last layer's output, ``action()`` the normalised action (net.action).
    """
    net: LpacNet
    robot: int
    step: int
    position: np.ndarray
    neighbours: list[int]
    x0: torch.Tensor                      # perception features (cnn_feature_dim,)
    comm_radius_m: float
    silent_rounds: int = 0                # missed rounds in a row that leave a neighbour out of the step (0: never)
    dropped: Counter = field(default_factory=Counter)
    used: int = 0
    layer: int = field(init=False, default=0)
    hop: int = field(init=False, default=0)
    _hops: list = field(init=False)
    _inbox: dict = field(init=False, default_factory=dict)      # (layer, hop) -> {sender: (y, deg)}
    _started: bool = field(init=False, default=False)
    _sent_rounds: set = field(init=False, default_factory=set)
    _skipped: dict = field(init=False, default_factory=dict)    # (layer, hop) -> neighbours given up on
    missing_links: Counter = field(default_factory=Counter)     # neighbour -> rounds done without its packet
    silent: set = field(init=False, default_factory=set)       # neighbours left out of the rest of the step
    _missed_in_a_row: Counter = field(init=False, default_factory=Counter)

    def __post_init__(self):
        self.neighbours = sorted(int(j) for j in self.neighbours)
        if self.robot in self.neighbours:
            raise GnnProtocolError(f"robot {self.robot} lists itself as a neighbour")
        self._nbset = set(self.neighbours)
        self.degree = len(self.neighbours)
        self.position = np.asarray(self.position, np.float64)
        self.x0 = self.x0.detach().to(torch.float32).reshape(-1)
        self._hops = [self.x0]
        self._layers = list(self.net.gnn)              # indexed per packet: a list, not the ModuleList
        self._layer_hops = [g.hops for g in self._layers]
        self.num_layers = len(self._layers)
        self.widths = [self._layers[0].taps[0].in_features] + [g.taps[0].out_features for g in self._layers]

    @property
    def done(self) -> bool:
        return self.layer >= self.num_layers

    @property
    def features(self) -> torch.Tensor:
        if not self.done:
            raise GnnProtocolError(f"robot {self.robot} step {self.step}: GNN still at layer {self.layer} hop {self.hop}")
        return self._hops[0]

    def action(self) -> torch.Tensor:
        return self.net.action(self.features)

    def _packet(self) -> Packet:
        return Packet(self.robot, self.step, self.layer, self.hop, self.degree, self.position,
                      self._hops[-1].numpy().astype(np.float32, copy=True))

    def start(self) -> list[Packet]:
        if self._started:
            raise GnnProtocolError(f"robot {self.robot} step {self.step}: exchange started twice")
        self._started = True
        return self._advance()

    def _advance(self) -> list[Packet]:
        """Complete every round whose packets are all in; return the packets now due (one per round)."""
        out = []
        while self.layer < self.num_layers:
            key = (self.layer, self.hop)
            if key not in self._sent_rounds:
                self._sent_rounds.add(key)
                if self.degree:                 # nobody in range: nobody to send to
                    out.append(self._packet())
            box = self._inbox.get(key, {})
            if key not in self._skipped and any(j not in box for j in self.neighbours if j not in self.silent):
                break
            # ascending sender, as staged_forward; a silent neighbour's packet is not used even if it came
            received = [box[j] for j in self.neighbours if j in box and j not in self.silent]
            for j in self.neighbours:
                if j in box and j not in self.silent:
                    self._missed_in_a_row[j] = 0
                else:
                    self.missing_links[j] += 1
            self._inbox.pop(key, None)
            self.used += len(received)
            with torch.no_grad():                 # entered per completed round, not per packet
                self._hops.append(neighbour_sum(self._hops[0], self.degree, received))
                self.hop += 1
                if self.hop == self._layer_hops[self.layer]:
                    self._hops = [torch.relu(self._layers[self.layer].combine(self._hops))]
                    self.layer += 1
                    self.hop = 0
        return out

    def receive(self, pkt: Packet) -> list[Packet]:
        """Take one packet (dropped and counted unless it is a valid in-range round value)."""
        if not _from_a_neighbour(self, pkt):
            return []
        if not 0 <= pkt.layer < self.num_layers or not 0 <= pkt.hop < self._layer_hops[pkt.layer]:
            self.dropped["bad_round"] += 1
            return []
        feats = np.asarray(pkt.features, np.float32).reshape(-1)
        if feats.shape != (self.widths[pkt.layer],) or not np.isfinite(feats).all() or pkt.degree < 1:
            self.dropped["malformed"] += 1
            return []
        if pkt.mode != MODE_EXACT:
            self.dropped["wrong_mode"] += 1
            return []
        if pkt.sender in self.silent:            # left out of this step after missing rounds in a row
            self.dropped["late"] += 1
            return []
        if (pkt.layer, pkt.hop) < (self.layer, self.hop):
            # its round is complete: a re-delivery, or a packet that came after the round timed out
            self.dropped["late" if pkt.sender in self._skipped.get((pkt.layer, pkt.hop), ()) else "duplicate"] += 1
            return []
        box = self._inbox.setdefault((pkt.layer, pkt.hop), {})
        y = torch.from_numpy(feats.copy())
        if pkt.sender in box:
            # A second, different value for one round (a peer restarted mid-step): keep the first.
            same = torch.equal(box[pkt.sender][0], y) and box[pkt.sender][1] == pkt.degree
            self.dropped["duplicate" if same else "conflicting"] += 1
            return []
        box[pkt.sender] = (y, int(pkt.degree))
        return self._advance() if self._started else []

    def missing(self) -> list[int]:
        """Neighbours whose packet for the current round has not arrived (silent ones not counted)."""
        box = self._inbox.get((self.layer, self.hop), {})
        return [j for j in self.neighbours if j not in box and j not in self.silent]

    def give_up_round(self) -> list[Packet]:
        """Complete the current round with the links that arrived (a lost packet's term is left out of
        the sum; degrees are unchanged).  A neighbour that has now missed ``silent_rounds`` rounds in a
        row (a dead or frozen robot) is not waited for in the step's later rounds: waiting for it round
        after round would outlast world_sim's step timeout, and this robot would be marked dead too.
        Which rounds are missed depends only on which packets never came, so runs with injected loss
        stay reproducible.  Returns the packets now due."""
        if self.done:
            return []
        missing = self.missing()
        self._skipped[(self.layer, self.hop)] = set(missing)
        for j in missing:
            self._missed_in_a_row[j] += 1
            if self.silent_rounds and self._missed_in_a_row[j] >= self.silent_rounds:
                self.silent.add(j)
        return self._advance()


@dataclass
class DelayedExchange:
    """Robot ``robot``'s delayed graph filter for one step: one packet per neighbour.

    It sends its hop values of its previous step (``previous``: per layer (K, width), zeros before its
    first step) with its degree now, takes the same from each neighbour, and applies
    ``lpac.delayed_robot_step``.  ``sent`` is what it will send at its next step.  Same interface as
    ``GnnExchange``, so robot_node drives both alike.
    """
    net: LpacNet
    robot: int
    step: int
    position: np.ndarray
    neighbours: list[int]
    x0: torch.Tensor
    comm_radius_m: float
    previous: list | None = None
    dropped: Counter = field(default_factory=Counter)
    used: int = 0
    missing_links: Counter = field(default_factory=Counter)
    silent: frozenset = frozenset()       # one packet per step: no later round to leave anyone out of
    sent: list | None = field(init=False, default=None)
    _inbox: dict = field(init=False, default_factory=dict)
    _out: torch.Tensor | None = field(init=False, default=None)
    _started: bool = field(init=False, default=False)
    _gave_up: bool = field(init=False, default=False)

    def __post_init__(self):
        self.neighbours = sorted(int(j) for j in self.neighbours)
        self._nbset = set(self.neighbours)
        self.degree = len(self.neighbours)
        self.position = np.asarray(self.position, np.float64)
        self.x0 = self.x0.detach().to(torch.float32).reshape(-1)
        if self.previous is None:
            self.previous = [torch.zeros(g.hops, g.taps[0].in_features) for g in self.net.gnn]
        self.width = sum(g.hops * g.taps[0].in_features for g in self.net.gnn)
        self.layer = self.hop = 0       # for log messages: the single round of the step

    @property
    def done(self) -> bool:
        return self._out is not None

    def action(self) -> torch.Tensor:
        if self._out is None:
            raise GnnProtocolError(f"robot {self.robot} step {self.step}: delayed GNN still waits for {self.missing()}")
        return self._out

    def start(self) -> list[Packet]:
        if self._started:
            raise GnnProtocolError(f"robot {self.robot} step {self.step}: exchange started twice")
        self._started = True
        # Only this step's neighbours use this step's packet: with none, nothing is sent.
        out = [Packet(self.robot, self.step, 0, 0, self.degree, self.position, pack_delayed(self.previous),
                      MODE_DELAYED)] if self.degree else []
        return out + self._finish()

    def _finish(self) -> list[Packet]:
        if self._out is None and (len(self._inbox) == self.degree or self._gave_up):
            received = [self._inbox[j] for j in self.neighbours if j in self._inbox]
            self.used += len(received)
            with torch.no_grad():
                self._out, self.sent = delayed_robot_step(self.net, self.x0, self.degree, received)
        return []

    def receive(self, pkt: Packet) -> list[Packet]:
        if not _from_a_neighbour(self, pkt):
            return []
        if pkt.mode != MODE_DELAYED:
            self.dropped["wrong_mode"] += 1
            return []
        feats = np.asarray(pkt.features, np.float32).reshape(-1)
        if feats.shape != (self.width,) or not np.isfinite(feats).all() or pkt.degree < 1:
            self.dropped["malformed"] += 1
            return []
        if pkt.sender in self._inbox or self.done:
            self.dropped["late" if self.done and pkt.sender not in self._inbox else "duplicate"] += 1
            return []
        self._inbox[pkt.sender] = (unpack_delayed(self.net, feats), int(pkt.degree))
        return self._finish() if self._started else []

    def missing(self) -> list[int]:
        return [j for j in self.neighbours if j not in self._inbox]

    def give_up_round(self) -> list[Packet]:
        if not self.done:
            self.missing_links.update(self.missing())
            self._gave_up = True
        return self._finish()

