"""LPAC policy: CNN perception, graph-filter GNN communication, MLP action (paper, Sec. III-B).

The network is a short composition of three modules.  Its forward pass splits into the per-robot
stages a decentralized robot runs: perceive its own input, then for each graph-filter layer K
hops of neighbour sums (one network round each), then act.  ``staged_forward`` runs exactly those
stages with explicit neighbour sums; it equals the batched forward.

Graph filter:  Z_l = sum_{k=0..K} S^k X_{l-1} H_lk,  X_l = ReLU(Z_l),  S = D^-1/2 A D^-1/2
(A without self loops; an isolated robot's hops are zero).
"""
from __future__ import annotations

import ctypes
import dataclasses
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from world_sim.atomic_file import write_file_atomic
from world_sim.config import Config, ModelConfig
from .perception import PAPER_CHANNELS, num_channels

CHECKPOINT_FORMAT = 1


def shift_operator(adjacency: torch.Tensor) -> torch.Tensor:
    """S = D^-1/2 A D^-1/2 for (..., N, N) adjacency; rows of isolated nodes are zero."""
    a = adjacency.to(torch.float32)
    deg = a.sum(-1)
    inv = torch.where(deg > 0, deg.clamp(min=1.0).rsqrt(), torch.zeros_like(deg))
    return inv[..., :, None] * a * inv[..., None, :]


class Perception(nn.Module):
    """3 x [3x3 conv, stride 1, zero padding, BatchNorm, LeakyReLU] -> flatten -> linear -> LeakyReLU.

    In eval mode without autograd, each BatchNorm is folded into its convolution: the same function
    with one pass less over the activations, 6-8% faster per robot here (alternating timed blocks).
    The folded weights are cached and rebuilt whenever a parameter or running statistic changes in
    place (an optimiser step, load_state_dict, a training-mode forward).
    """

    def __init__(self, m: ModelConfig, image_px: int, in_channels: int = PAPER_CHANNELS):
        super().__init__()
        layers, ch = [], in_channels
        for _ in range(m.cnn_layers):
            layers += [nn.Conv2d(ch, m.cnn_channels, m.cnn_kernel_px, stride=1, padding=m.cnn_kernel_px // 2),
                       nn.BatchNorm2d(m.cnn_channels), nn.LeakyReLU()]
            ch = m.cnn_channels
        self.convs = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(ch * image_px * image_px, m.cnn_feature_dim), nn.LeakyReLU())
        self._folded: tuple | None = None     # (version key, [(weight, bias, conv, act), ...])

    def _blocks(self):
        mods = list(self.convs)
        return [mods[i:i + 3] for i in range(0, len(mods), 3)]

    def _folded_blocks(self) -> list:
        # A training-mode forward updates the running statistics without bumping their version;
        # it bumps num_batches_tracked's, which stands in for them.
        tensors = [t for conv, bn, _ in self._blocks()
                   for t in (conv.weight, conv.bias, bn.weight, bn.bias, bn.running_mean, bn.running_var,
                             bn.num_batches_tracked)]
        key = tuple((t.data_ptr(), t._version) for t in tensors)
        if self._folded is None or self._folded[0] != key:
            blocks = []
            with torch.no_grad():
                for conv, bn, act in self._blocks():
                    scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
                    weight = conv.weight * scale[:, None, None, None]
                    bias = (conv.bias - bn.running_mean) * scale + bn.bias
                    blocks.append((weight, bias, conv, act))
            self._folded = (key, blocks)
        return self._folded[1]

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if self.training or torch.is_grad_enabled():
            return self.head(self.convs(images))
        x = images
        for weight, bias, conv, act in self._folded_blocks():
            # In place on the fresh convolution output: the same values, one allocation less.
            x = F.leaky_relu(F.conv2d(x, weight, bias, conv.stride, conv.padding), act.negative_slope, inplace=True)
        return self.head(x)


class GraphFilter(nn.Module):
    """Z = sum_{k=0..K} S^k X H_k (+ bias), one linear tap per hop."""

    def __init__(self, in_dim: int, out_dim: int, hops: int):
        super().__init__()
        self.taps = nn.ModuleList(nn.Linear(in_dim, out_dim, bias=(k == 0)) for k in range(hops + 1))

    @property
    def hops(self) -> int:
        return len(self.taps) - 1

    def combine(self, hop_values: list[torch.Tensor]) -> torch.Tensor:
        """Z from the hop values [X, SX, S^2 X, ...] (what a robot holds after K rounds).  F.linear is
        what each tap's forward calls, without the module call's overhead (a robot combines per layer)."""
        return sum(F.linear(y, tap.weight, tap.bias) for tap, y in zip(self.taps, hop_values))

    def forward(self, x: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
        hop_values = [x]
        for _ in range(self.hops):
            hop_values.append(shift @ hop_values[-1])
        return self.combine(hop_values)


class LpacNet(nn.Module):
    def __init__(self, m: ModelConfig, image_px: int, in_channels: int = PAPER_CHANNELS):
        super().__init__()
        self.perception = Perception(m, image_px, in_channels)
        dims = [m.cnn_feature_dim] + [m.gnn_hidden_dim] * m.gnn_layers
        self.gnn = nn.ModuleList(GraphFilter(a, b, m.gnn_hops) for a, b in zip(dims[:-1], dims[1:]))
        mlp, width = [], dims[-1]
        for _ in range(m.mlp_layers):
            mlp += [nn.Linear(width, m.mlp_hidden_dim), nn.LeakyReLU()]
            width = m.mlp_hidden_dim
        self.action = nn.Sequential(*mlp, nn.Linear(width, 2))
        # Actions are learnt normalised; the normalisation travels with the weights.
        self.register_buffer("action_mean", torch.zeros(2))
        self.register_buffer("action_std", torch.ones(2))

    @classmethod
    def for_config(cls, cfg: Config) -> "LpacNet":
        """The network for ``cfg``'s model, CNN image side and input channels (sensing.fine_map_px)."""
        return cls(cfg.model, cfg.sensing.cnn_map_px, num_channels(cfg))

    @property
    def in_channels(self) -> int:
        return self.perception.convs[0].in_channels

    def forward(self, images: torch.Tensor, adjacency: torch.Tensor) -> torch.Tensor:
        """images (B, N, C, H, W), adjacency (B, N, N) -> normalised actions (B, N, 2)."""
        b, n = images.shape[:2]
        x = self.perception(images.reshape(b * n, *images.shape[2:])).reshape(b, n, -1)
        shift = shift_operator(adjacency)
        for layer in self.gnn:
            x = torch.relu(layer(x, shift))
        return self.action(x)


def staged_forward(net: LpacNet, images: torch.Tensor, adjacency: np.ndarray) -> torch.Tensor:
    """Decentralized reference: each robot perceives, sums what its neighbours send, and acts.

    images (N, C, H, W); adjacency (N, N).  Per hop, robot i receives (y_j, deg_j) from each
    in-range j and forms sum_j y_j / sqrt(deg_i deg_j); nothing else crosses between robots.
    """
    n = len(adjacency)
    nbrs = [np.flatnonzero(adjacency[i]) for i in range(n)]
    deg = [len(nb) for nb in nbrs]
    x = [net.perception(images[i:i + 1])[0] for i in range(n)]
    for layer in net.gnn:
        hops = [[x[i]] for i in range(n)]
        for _ in range(layer.hops):
            sent = [h[-1] for h in hops]               # what each robot broadcasts this round
            for i in range(n):
                hops[i].append(neighbour_sum(hops[i][0], deg[i], [(sent[j], deg[j]) for j in nbrs[i]]))
        x = [torch.relu(layer.combine(hops[i])) for i in range(n)]
    return torch.stack([net.action(xi) for xi in x])


def delayed_forward(net: LpacNet, images: torch.Tensor, adjacency: torch.Tensor, previous: list | None = None):
    """The delayed graph filter (batched): one exchange per step instead of L x K rounds.

    Hop k+1 of layer l at step t is S(t) applied to hop k of layer l at step t-1:
    Y_{l,k+1}(t) = S(t) Y_{l,k}(t-1), with Y_{l,0}(t) = X_l(t) and Y(-1) = 0.  ``previous`` is what
    every robot sent at t-1 (per layer a (K, N, width) tensor), None at the first step.  Returns the
    normalised actions (N, 2) and what every robot sends now (the same structure).
    """
    shift = shift_operator(adjacency)
    x = net.perception(images)
    sent = []
    for l, layer in enumerate(net.gnn):
        hops = [x] + [shift @ previous[l][k] if previous is not None else torch.zeros_like(x)
                      for k in range(layer.hops)]
        sent.append(torch.stack(hops[:-1]))
        x = torch.relu(layer.combine(hops))
    return net.action(x), sent


def delayed_staged_forward(net: LpacNet, images: torch.Tensor, adjacency: np.ndarray, previous: list | None = None):
    """The delayed graph filter robot by robot, as robot_node runs it (``DelayedExchange``): robot i
    perceives and applies ``delayed_robot_step`` to one packet from each in-range j (j's hop values of
    the previous step, j's degree now), in ascending sender order.  ``previous``: what each robot sent
    at t-1 (per robot, per layer (K, width)); None at the first step (zeros, a robot's first packet).
    Returns (normalised actions (N, 2), what each robot sends now).  Equals ``delayed_forward`` to
    float rounding."""
    n = len(adjacency)
    nbrs = [np.flatnonzero(adjacency[i]) for i in range(n)]
    deg = [len(nb) for nb in nbrs]
    if previous is None:
        previous = [[torch.zeros(g.hops, g.taps[0].in_features) for g in net.gnn]] * n
    actions, sent = [], []
    for i in range(n):
        a, s = delayed_robot_step(net, net.perception(images[i:i + 1])[0], deg[i],
                                  [(previous[j], deg[j]) for j in nbrs[i]])
        actions.append(a)
        sent.append(s)
    return torch.stack(actions), sent


def delayed_robot_step(net: LpacNet, x0: torch.Tensor, degree: int, received: list[tuple[list, int]]):
    """One robot's delayed graph filter: its perception x0 and its neighbours' packets of this step.

    ``received``: per neighbour (ascending sender), (its previous-step hop values per layer, (K, width)
    each; its degree now).  Equals the robot's row of ``delayed_forward``.  Returns (normalised action,
    what it sends: per layer its hop values 0..K-1, (K, width)).
    """
    x, sent = x0, []
    for l, layer in enumerate(net.gnn):
        hops = [x] + [neighbour_sum(x, degree, [(vals[l][k], d) for vals, d in received]) for k in range(layer.hops)]
        sent.append(torch.stack(hops[:-1]))
        x = torch.relu(layer.combine(hops))
    return net.action(x), sent


def pack_delayed(sent: list[torch.Tensor]) -> np.ndarray:
    """A delayed packet's float32 features: every layer's (K, width) hop values, flattened in order."""
    return torch.cat([v.reshape(-1) for v in sent]).numpy().astype(np.float32)


def unpack_delayed(net: LpacNet, features: np.ndarray) -> list[torch.Tensor]:
    """Inverse of ``pack_delayed``; ValueError if the length does not fit this network."""
    shapes = [(g.hops, g.taps[0].in_features) for g in net.gnn]
    size = sum(k * w for k, w in shapes)
    flat = np.asarray(features, np.float32).reshape(-1)
    if flat.size != size:
        raise ValueError(f"delayed GNN packet has {flat.size} features, this network needs {size}")
    out, at = [], 0
    for k, w in shapes:
        out.append(torch.from_numpy(flat[at:at + k * w].copy()).reshape(k, w))
        at += k * w
    return out


def neighbour_sum(like: torch.Tensor, own_degree: int, received: list[tuple[torch.Tensor, int]]) -> torch.Tensor:
    """One hop at one robot: sum_j y_j / sqrt(deg_i deg_j) over the packets it received, in their order.

    Inference only (a tensor that requires grad raises).  In float32 numpy, term by term from zero: the
    same IEEE operations as float32 torch (tests/test_lpac.py checks the bits), with less dispatch
    overhead per operation; a robot runs it once per GNN round."""
    out = np.zeros(like.shape, np.float32)
    for y, d in received:
        out += y.numpy() / np.float32(np.sqrt(own_degree * d))
    return torch.from_numpy(out)


def flush_subnormal(net: nn.Module) -> int:
    """Set subnormal parameters and buffers (|w| < 1.2e-38, left by weight decay) to zero; returns how many.

    CPUs run float math on subnormals tens of times slower: a quarter of the shipped model's weights
    were subnormal and made each 512 x 512 layer 56x slower (41 vs 0.74 ms per call here).
    """
    count = 0
    with torch.no_grad():
        for t in list(net.parameters()) + list(net.buffers()):
            if t.is_floating_point():
                tiny = (t != 0) & (t.abs() < torch.finfo(t.dtype).tiny)
                count += int(tiny.sum())
                t[tiny] = 0.0
    return count


GLIBC_M_TRIM_THRESHOLD, GLIBC_M_MMAP_THRESHOLD = -1, -3      # mallopt parameters (malloc.h)


def retain_freed_memory(trim_threshold_bytes: int = 256 << 20, mmap_threshold_bytes: int = 32 << 20) -> bool:
    """Let glibc's malloc keep freed memory for the next allocation instead of returning it to the OS.

    The batched forward over a swarm allocates and frees tens of MiB of 4 MiB activations per step;
    glibc's adaptive thresholds often hand them back (trim, munmap) and the next step faults them in
    again: 800-4300 page faults per step at 32 robots, 3-8 ms of a ~45 ms step.  Process-wide and
    harmless to the arithmetic.  Returns False where the C library has no mallopt (not glibc).
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(GLIBC_M_TRIM_THRESHOLD, trim_threshold_bytes)) and \
        bool(mallopt(GLIBC_M_MMAP_THRESHOLD, mmap_threshold_bytes))


class CheckpointError(RuntimeError):
    """A model file is missing, unreadable, or was built for another configuration."""


def _model_keys(cfg: Config) -> dict:
    """The settings a checkpoint must share with the run that loads it."""
    keys = {f"model.{k}": v for k, v in dataclasses.asdict(cfg.model).items()}
    keys |= {f"sensing.{k}": v for k, v in dataclasses.asdict(cfg.sensing).items()}
    return keys | {"comm.comm_radius_m": cfg.comm.comm_radius_m, "world.size_m": cfg.world.size_m}


def checkpoint_keys(payload: dict) -> dict:
    """A checkpoint's stored keys; a key it lacks (added to the schema after it was saved) reads as
    that key's schema default, which is what the network was built with."""
    return _model_keys(Config()) | payload["keys"]


def _read_checkpoint(path: Path) -> dict:
    if not path.is_file():
        raise CheckpointError(f"LPAC model file '{path}' does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for a corrupt file
        raise CheckpointError(f"LPAC model file '{path}' is unreadable or corrupt: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT or "keys" not in payload:
        raise CheckpointError(f"LPAC model file '{path}' is not a format-{CHECKPOINT_FORMAT} checkpoint")
    return payload


# Keys a run may set apart from the checkpoint's to study generalisation (the paper: "the same model
# is used for all experiments without further training"): they change what the robots see, not the
# network's shape.  Only when the caller names them (scripts/sweep.py, from an experiment file).
GENERALIZATION_KEYS = ("comm.comm_radius_m", "sensing.sensor_window_px", "world.size_m")


class LpacPolicy:
    """A trained LpacNet with the config it was built for; produces velocities in m/s."""

    def __init__(self, net: LpacNet, cfg: Config, meta: dict | None = None):
        self.net, self.cfg, self.meta = net.eval(), cfg, meta or {}

    @classmethod
    def new(cls, cfg: Config) -> "LpacPolicy":
        return cls(LpacNet.for_config(cfg), cfg)

    def save(self, path: str | Path, meta: dict | None = None) -> None:
        path = Path(path)
        payload = {"format": CHECKPOINT_FORMAT, "state_dict": self.net.state_dict(),
                   "config": self.cfg.to_dict(), "keys": _model_keys(self.cfg), "meta": meta or self.meta}
        write_file_atomic(path, lambda f: torch.save(payload, f))

    @classmethod
    def load(cls, path: str | Path, cfg: Config, may_differ: tuple = (), widen: bool = False) -> "LpacPolicy":
        """``may_differ``: keys of GENERALIZATION_KEYS the run may set otherwise than the checkpoint.
        ``widen``: a checkpoint with fewer input channels (sensing.fine_map_px 0) or narrower perception
        features (model.cnn_feature_dim) than ``cfg`` loads through ``widen_to`` (a warm start that acts
        as the checkpoint does)."""
        path = Path(path)
        bad = sorted(set(may_differ) - set(GENERALIZATION_KEYS))
        if bad:
            raise CheckpointError(f"keys {bad} cannot differ from the checkpoint's (only {list(GENERALIZATION_KEYS)})")
        payload = _read_checkpoint(path)
        have = checkpoint_keys(payload)
        want = _model_keys(cfg)
        narrower = {k: have[k] for k in WIDENING_KEYS if have[k] < want[k]}
        if widen and narrower:
            return widen_to(cls._from_payload(payload, path, cfg.replace(**narrower), may_differ), cfg)
        return cls._from_payload(payload, path, cfg, may_differ)

    @classmethod
    def _from_payload(cls, payload: dict, path: Path, cfg: Config, may_differ: tuple) -> "LpacPolicy":
        want, have = _model_keys(cfg), checkpoint_keys(payload)
        diffs = [f"{k}: checkpoint {have.get(k)!r} vs config {v!r}" for k, v in want.items()
                 if have.get(k) != v and k not in may_differ]
        if diffs:
            hint = ""
            if any(have.get(k) < v for k, v in want.items() if k in WIDENING_KEYS):
                hint = " (a narrower model warm-starts a wider one: scripts/train.py --init)"
            raise CheckpointError(f"LPAC model file '{path}' was built for another config: " + "; ".join(diffs) + hint)
        net = LpacNet.for_config(cfg)
        try:
            net.load_state_dict(payload["state_dict"])
        except RuntimeError as exc:
            raise CheckpointError(f"LPAC model file '{path}' does not match the network: {exc}") from exc
        flush_subnormal(net)
        return cls(net, cfg, payload.get("meta"))

    def _to_velocity(self, normalised: torch.Tensor) -> np.ndarray:
        v = (normalised * self.net.action_std + self.net.action_mean).double().numpy()
        speed = np.linalg.norm(v, axis=-1, keepdims=True)
        vmax = self.cfg.dynamics.max_speed_m_per_s
        return v * np.minimum(1.0, vmax / np.maximum(speed, 1e-12))

    @torch.no_grad()
    def act_batched(self, inputs: np.ndarray, adjacency: np.ndarray, positions_m=None) -> np.ndarray:
        """Velocities (N, 2) for the whole swarm from the batched network (same graph)."""
        x = torch.from_numpy(np.asarray(inputs, np.float32))[None]
        a = torch.from_numpy(np.asarray(adjacency, bool))[None]
        return self._to_velocity(self.net(x, a)[0])

    @torch.no_grad()
    def act_delayed(self, inputs: np.ndarray, adjacency: np.ndarray, previous: list | None = None):
        """Velocities (N, 2) of the delayed graph filter, and what each robot sends (``delayed_forward``)."""
        x = torch.from_numpy(np.asarray(inputs, np.float32))
        a = torch.from_numpy(np.asarray(adjacency, bool))
        out, sent = delayed_forward(self.net, x, a, previous)
        return self._to_velocity(out), sent

    @torch.no_grad()
    def act_staged(self, inputs: np.ndarray, adjacency: np.ndarray) -> np.ndarray:
        """Velocities (N, 2) computed robot by robot, as the nodes do (``staged_forward``)."""
        return self._to_velocity(staged_forward(self.net, torch.from_numpy(np.asarray(inputs, np.float32)),
                                                np.asarray(adjacency, bool)))

    @torch.no_grad()
    def act_delayed_staged(self, inputs: np.ndarray, adjacency: np.ndarray, previous: list | None = None):
        """``act_delayed`` robot by robot, as the nodes do (``delayed_staged_forward``)."""
        out, sent = delayed_staged_forward(self.net, torch.from_numpy(np.asarray(inputs, np.float32)),
                                           np.asarray(adjacency, bool), previous)
        return self._to_velocity(out), sent


# What a warm start may widen: the input channels (the fine crop, 0 -> > 0 pixels) and the perception
# features, which are also the first GNN layer's messages (issue 19: wider messages).
WIDENING_KEYS = ("sensing.fine_map_px", "model.cnn_feature_dim")


def widen_to(policy: LpacPolicy, cfg: Config) -> LpacPolicy:
    """``policy`` as a network for ``cfg``, which has more input channels (sensing.fine_map_px > 0 where
    the policy has the paper's 4) or more perception features (model.cnn_feature_dim), or both.

    Every weight is copied.  New input channels get zero weights in the first convolution.  New
    features get fresh rows of the perception head (this network's own initialisation) and zero
    columns in every tap of the first graph filter, so nothing downstream reads them yet.  New
    channels and features come last, so the widened network acts as the old one (to float rounding)
    until training moves those weights; the meta says where the new ones start."""
    old, new = _model_keys(policy.cfg), _model_keys(cfg)
    fine_key, features_key = WIDENING_KEYS
    widens = {fine_key: old[fine_key] == 0 < new[fine_key], features_key: old[features_key] < new[features_key]}
    diffs = [f"{k}: model {old[k]!r} vs config {v!r}" for k, v in new.items() if old[k] != v and not widens.get(k)]
    if diffs or not any(widens.values()):
        raise CheckpointError(f"widening adds the fine channels ({fine_key} 0 -> > 0) or perception features "
                              f"({features_key} larger) and keeps every other model key; here: "
                              + ("; ".join(diffs) or "nothing to widen"))
    net = LpacNet.for_config(cfg)
    state, fresh, meta = policy.net.state_dict(), net.state_dict(), dict(policy.meta)
    first = "perception.convs.0.weight"
    w = state[first]
    if widens[fine_key]:
        extra = w.new_zeros((w.shape[0], net.in_channels - w.shape[1], *w.shape[2:]))
        state[first] = torch.cat([w, extra], dim=1)
        meta["widened_from_channels"] = int(w.shape[1])
    if widens[features_key]:
        have, want = old[features_key], new[features_key]
        for name in ("perception.head.1.weight", "perception.head.1.bias"):
            state[name] = torch.cat([state[name], fresh[name][have:]])
        for k in range(len(net.gnn[0].taps)):
            tap = state[f"gnn.0.taps.{k}.weight"]
            state[f"gnn.0.taps.{k}.weight"] = torch.cat([tap, tap.new_zeros((tap.shape[0], want - have))], dim=1)
        meta["widened_from_features"] = int(have)
    net.load_state_dict(state)
    return LpacPolicy(net, cfg, meta)
