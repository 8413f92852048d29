"""Train LPAC by imitation of the clairvoyant CVT (paper, Sec. III-C).  One file, config on top.

Paper profile (--profile paper): Adam, lr 1e-4, weight decay 1e-3, batch 100 graphs, 100 epochs,
MSE on normalised actions, best validation model kept.  CPU profile (--profile cpu, the default):
the same loss and optimiser on this 2-core machine within a time budget: batch 8 graphs, lr 3e-4
with cosine decay over the budget (more, smaller steps fit it), 8-fold dihedral augmentation,
bf16 autocast where the CPU has AVX512-BF16 (--bf16 1, 2.3x here), stops at --max-minutes.
Shards of different swarm sizes mix: each batch holds graphs of one size (``Graphs.batches``).

    python scripts/train.py --data data/lpac/bc --out runs/train_cpu --bf16 1
Resumes from OUT/last.pt, saved every --checkpoint-minutes (10) and after each epoch, mid-epoch too:
the batch order, the next batch, the generator and the training time used, so a resumed run ends
with the weights of one never stopped, and the --max-minutes budget runs on across restarts.
Ctrl-C or SIGTERM saves after the current batch and exits 130 / 143.
Logs OUT/loss.csv (+ loss.png) per epoch; best model in OUT/best.pt.
--init CKPT warm-starts from a checkpoint; a 4-channel one under a config with sensing.fine_map_px > 0,
or one with fewer perception features (model.cnn_feature_dim, the first GNN layer's messages), is
widened (robot_node/lpac.widen_to: it starts out acting as CKPT does):

    python scripts/train.py --config config/lpac_multiscale.toml --init robot_node/models/lpac_cpu.pt \
        --data data/lpac/multiscale --out runs/train_multiscale
--widened-lr-scale K gives the weights the widening added K times the learning rate (from zero, at the
shipped rate the fine channels' weights barely moved in 90 min: docs/lpac_diagnosis.md, section 9).
The loss can be aimed where LPAC's gap lies (docs/lpac_diagnosis.md, section 10): --far-weight W
counts each robot whose label goal lies beyond one CNN pixel W times (the shards must hold the goals),
--direction-weight D adds D x (1 - cos) between the action and the label.  Both default to the
paper's plain MSE; the validation loss is the same objective, and its plain MSE is printed beside it.
"""
from __future__ import annotations

import argparse
import csv
import signal
import sys
import time
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from robot_node.lpac import LpacPolicy
from robot_node.perception import cnn_pixel_m, dihedral, goal_within_pixel, num_channels
from world_sim.atomic_file import write_file_atomic
from world_sim.config import load_config

PROFILES = {
    "cpu": dict(batch_graphs=8, lr=3e-4, epochs=100, max_minutes=60.0, cosine=1),
    "paper": dict(batch_graphs=100, lr=1e-4, epochs=100, max_minutes=0.0, cosine=0),
}


@dataclass
class Args:
    data: str = "data/lpac/bc"          # comma-separated shard folders
    out: str = "runs/train_cpu"
    config: str | None = None
    profile: str = "cpu"
    batch_graphs: int = 0               # 0: from the profile
    lr: float = 0.0
    weight_decay: float = 1e-3          # paper
    epochs: int = 0
    max_minutes: float = -1.0           # <0: from the profile; 0: no limit
    val_fraction: float = 0.125         # whole environments held out
    augment: int = 1                    # 8-fold dihedral symmetry
    threads: int = 2
    seed: int = 0
    device: str = "cpu"
    bf16: int = 0                       # bf16 autocast (CPU AVX512-BF16 or GPU)
    init: str | None = None             # warm start from an LPAC checkpoint (keeps its normalisation; widened
                                        # to the config's fine channels or wider perception features)
    cosine: int = -1                    # cosine lr decay over the budget or the epochs; <0: profile
    checkpoint_minutes: float = 10.0    # mid-epoch saves of OUT/last.pt (0: after every batch)
    widened_lr_scale: float = 1.0       # learning rate x this for the weights that --init was widened with
                                        # (new channels or features; zero at the start: they learn slowly)
    far_weight: float = 1.0             # weight of robots whose label goal is beyond one CNN pixel (1: paper)
    direction_weight: float = 0.0       # + this x (1 - cos(action, label)) per robot whose label moves (0: paper)
    channels_last: int = -1             # the convolutions in channels-last layout (the same function): 1 on,
                                        # 0 off, -1 in fp32 only (1.36x there, no gain in bf16: scripts/bench_lpac.py)


def parse_args() -> Args:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for name, default in vars(Args()).items():
        p.add_argument("--" + name.replace("_", "-"), type=type(default) if default is not None else str,
                       default=default)
    a = Args(**vars(p.parse_args()))
    if a.profile not in PROFILES:
        raise SystemExit(f"--profile must be one of {list(PROFILES)}, got {a.profile!r}")
    prof = PROFILES[a.profile]
    a.batch_graphs = a.batch_graphs or prof["batch_graphs"]
    a.lr = a.lr or prof["lr"]
    a.epochs = a.epochs or prof["epochs"]
    a.max_minutes = prof["max_minutes"] if a.max_minutes < 0 else a.max_minutes
    a.cosine = prof["cosine"] if a.cosine < 0 else a.cosine
    if not a.widened_lr_scale > 0:
        raise SystemExit(f"--widened-lr-scale must be > 0, got {a.widened_lr_scale}")
    if a.bf16 and a.device == "cpu" and cpu_has_bf16() is False:
        print("warning: --bf16 1 on a CPU without AVX512-BF16 or AMX-BF16: bf16 is emulated, about 9x slower than "
              "fp32 here (AMD EPYC: 10-11 s against 1.1-1.3 s a batch); drop --bf16", file=sys.stderr)
    if not a.far_weight > 0 or not a.direction_weight >= 0:
        raise SystemExit(f"--far-weight must be > 0 and --direction-weight >= 0, got {a.far_weight} and "
                         f"{a.direction_weight}")
    return a


def cpu_has_bf16(cpuinfo: str = "/proc/cpuinfo") -> bool | None:
    """Whether the CPU computes bf16 natively (the AVX512-BF16 or AMX-BF16 flag); None where unknown."""
    try:
        flags = next((line.split(":", 1)[1].split() for line in open(cpuinfo) if line.startswith("flags")), None)
    except OSError:
        return None
    return None if flags is None else bool({"avx512_bf16", "amx_bf16"} & set(flags))


class ScaledNewWeights:
    """The optimiser's step on the weights a warm start was widened with made ``scale`` times larger.

    ``parts``: (parameter, index) pairs, e.g. the first convolution's weights on the new input channels.
    Adam's step is per element, so this is exactly a learning rate ``scale`` times larger for those
    weights and for nothing else; the new weights that the old ones read start at zero, so the network
    still starts as the checkpoint it was widened from."""

    def __init__(self, parts: list[tuple[torch.Tensor, tuple]], scale: float):
        self.parts, self.scale = parts, scale
        self._before: list[torch.Tensor] = []

    def before_step(self):
        self._before = [w.detach()[index].clone() for w, index in self.parts]

    @torch.no_grad()
    def after_step(self):
        for (w, index), before in zip(self.parts, self._before):
            w[index] += (self.scale - 1.0) * (w[index] - before)


def widened_weights(policy: LpacPolicy) -> list[tuple[torch.Tensor, tuple]]:
    """What ``widen_to`` added, from the meta it left: new input channels' first-layer weights; new
    perception features' head rows and their first-GNN-layer columns."""
    net, meta, rest = policy.net, policy.meta, slice(None)
    parts = []
    if "widened_from_channels" in meta:
        parts.append((net.perception.convs[0].weight, (rest, slice(int(meta["widened_from_channels"]), None))))
    if "widened_from_features" in meta:
        new = slice(int(meta["widened_from_features"]), None)
        head = net.perception.head[1]
        parts += [(head.weight, (new, rest)), (head.bias, (new,))]
        parts += [(tap.weight, (rest, new)) for tap in net.gnn[0].taps]
    return parts


def scaled_new_weights(policy: LpacPolicy, scale: float) -> ScaledNewWeights | None:
    if scale == 1.0:
        return None
    parts = widened_weights(policy)
    if not parts:
        raise SystemExit("--widened-lr-scale: --init must be a checkpoint with fewer input channels or perception "
                         "features than the config's network (it is widened); this one was not")
    return ScaledNewWeights(parts, scale)


def imitation_loss(pred: torch.Tensor, label: torch.Tensor, far: torch.Tensor | None = None,
                   far_weight: float = 1.0, direction_weight: float = 0.0) -> torch.Tensor:
    """The imitation objective on normalised actions (..., N, 2): the paper's MSE, with the robots of
    ``far`` (label goal beyond one CNN pixel) weighted ``far_weight`` and ``direction_weight`` x
    (1 - cos) added for each robot whose label moves.  With the defaults it is the MSE itself."""
    if far_weight == 1.0 and not direction_weight:
        return ((pred - label) ** 2).mean()           # as the earlier stages trained, to the last bit
    per_robot = ((pred - label) ** 2).mean(-1)
    if direction_weight:
        moving = label.norm(dim=-1) > 1e-6
        cos = (pred * label).sum(-1) / (pred.norm(dim=-1).clamp_min(1e-3) * label.norm(dim=-1).clamp_min(1e-6))
        per_robot = per_robot + direction_weight * (1.0 - cos) * moving
    if far_weight == 1.0:
        return per_robot.mean()
    if far is None:
        raise ValueError("far_weight != 1 needs the far mask (shards with the label goals)")
    w = 1.0 + (far_weight - 1.0) * far.to(per_robot.dtype)
    return (w * per_robot).sum() / w.sum()


class Graphs:
    """Every sampled state of the shards, grouped by swarm size: a batch stacks graphs of one size.

    Graph g is row ``local[g]`` of group ``group[g]``; ``env[g]`` is its environment's seed.  With
    ``pixel_m``, ``far`` marks the robots whose label goal lies beyond that distance (shards with goals)."""

    def __init__(self, shards: list[Path], channels: int | None = None, heads: list[dict] | None = None,
                 pixel_m: float | None = None):
        # Two passes: the array headers (``shard_shapes``, or ``heads`` read already), then each shard
        # copied into its place.  Concatenating lists instead held every input twice.
        heads = heads if heads is not None else [shard_shapes(f) for f in shards]
        self.channels = sorted({h["inputs"][2] for h in heads})
        if channels is None and len(self.channels) > 1:
            raise ValueError(f"the shards mix input channels {self.channels}: say how many to keep")
        keep = channels or self.channels[0]
        if keep > min(self.channels):
            raise ValueError(f"asked for {keep} input channels, some shards have only {min(self.channels)}")
        self.sizes = sorted({h["inputs"][1] for h in heads})
        self.groups = []
        for n in self.sizes:
            mine = [(f, h) for f, h in zip(shards, heads) if h["inputs"][1] == n]
            total = sum(h["inputs"][0] for _, h in mine)
            g = {"inputs": np.empty((total, n, keep) + mine[0][1]["inputs"][3:], np.float16),
                 "adjacency": np.empty((total, n, n), np.uint8),
                 "actions": np.empty((total, n, 2), np.float32), "env": np.empty(total, np.int64)}
            if pixel_m is not None:
                g["far"] = np.empty((total, n), bool)
            at = 0
            for f, h in mine:
                count = h["inputs"][0]
                with np.load(f) as d:
                    g["inputs"][at:at + count] = d["inputs"][:, :, :keep]
                    g["adjacency"][at:at + count] = d["adjacency"]
                    g["actions"][at:at + count] = d["actions"]
                    g["env"][at:at + count] = int(d["env_seed"])
                    if pixel_m is not None:
                        g["far"][at:at + count] = far_goals(f, d, pixel_m)
                at += count
            self.groups.append(g)
        self.group = np.concatenate([np.full(len(g["env"]), i) for i, g in enumerate(self.groups)])
        self.local = np.concatenate([np.arange(len(g["env"])) for g in self.groups])
        self.env = np.concatenate([g["env"] for g in self.groups])
        self.files = [str(f) for f in shards]

    def __len__(self) -> int:
        return len(self.env)

    def get(self, key: str, idx: np.ndarray) -> np.ndarray:
        """``key`` of graphs ``idx``, all of one swarm size."""
        groups = np.unique(self.group[idx])
        if len(groups) != 1:
            raise ValueError(f"a batch mixes swarm sizes {[self.sizes[i] for i in groups]}")
        return self.groups[groups[0]][key][self.local[idx]]

    def batches(self, idx: np.ndarray, size: int, rng: np.random.Generator | None) -> list[np.ndarray]:
        """``idx`` cut into batches of at most ``size`` graphs of one swarm size, shuffled with ``rng``
        (kept in order without).  With one swarm size: one permutation, cut in order."""
        order = rng.permutation(idx) if rng is not None else np.asarray(idx)
        out = []
        for gi in range(len(self.groups)):
            mine = order[self.group[order] == gi]
            out += [mine[s:s + size] for s in range(0, len(mine), size)]
        if rng is not None and len(self.groups) > 1:
            out = [out[i] for i in rng.permutation(len(out))]
        return out


def far_goals(path: Path, shard, pixel_m: float) -> np.ndarray:
    """(states, robots): the label goal lies beyond ``pixel_m`` of the robot (a shard's goals and positions)."""
    if "goals" not in shard.files:
        raise SystemExit(f"{path}: this shard has no label goals (made before they were recorded): regenerate it "
                         f"with scripts/generate_dataset.py, or train without --far-weight")
    goals, pos = shard["goals"], shard["positions"]
    if goals.shape != pos.shape or goals.shape != shard["actions"].shape or not np.isfinite(goals).all():
        raise SystemExit(f"{path}: goals {goals.shape} must be finite and shaped as positions {pos.shape} and "
                         f"actions {shard['actions'].shape}")
    return ~goal_within_pixel(goals.astype(np.float64) - pos, pixel_m)


SHARD_DTYPES = {"inputs": np.float16, "adjacency": np.uint8, "actions": np.float32}   # generate_dataset.py
SHARD_SHAPES = {"inputs": "(states, robots, channels, px, px)", "adjacency": "(states, robots, robots)",
                "actions": "(states, robots, 2)"}
HEADER_READERS = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}


def shard_shapes(path: Path) -> dict[str, tuple]:
    """The array shapes of one shard, read from the npz headers without loading the arrays."""
    shapes = {}
    with zipfile.ZipFile(path) as z:
        for name in ("inputs", "adjacency", "actions"):
            with z.open(name + ".npy") as f:
                read_header = HEADER_READERS.get(np.lib.format.read_magic(f))
                if read_header is None:
                    raise SystemExit(f"{path}: {name}.npy has an npy format version this loader does not read")
                shape, _, dtype = read_header(f)
                if dtype != SHARD_DTYPES[name] or len(shape) != SHARD_SHAPES[name].count(",") + 1:
                    raise SystemExit(f"{path}: {name} is {dtype} {shape}, a shard's {name} is "
                                     f"{SHARD_DTYPES[name]} of shape {SHARD_SHAPES[name]}")
                shapes[name] = shape
    if not (shapes["inputs"][:2] == shapes["adjacency"][:2] == shapes["actions"][:2]):
        raise SystemExit(f"{path}: inputs, adjacency and actions disagree on states and robots: {shapes}")
    return shapes


def shard_files(folders: str) -> list[Path]:
    shards = sorted(f for d in folders.split(",") for f in Path(d).glob("shard_*.npz"))
    if not shards:
        raise SystemExit(f"no shard_*.npz files under {folders!r}: run scripts/generate_dataset.py first")
    return shards


def input_channels(heads: list[dict], cfg) -> int:
    """How many of the shards' input channels the config's network takes: all of them, or the
    paper's 4 of 6-channel (multi-scale) shards, which come first (a 4-channel run on the same
    data).  Anything else stops with a clear error."""
    want = num_channels(cfg)
    have = sorted({int(h["inputs"][2]) for h in heads})
    if have == [want] or (cfg.sensing.fine_map_px == 0 and have == [want + 2]):
        return want
    raise SystemExit(f"the shards' inputs have {have} channels, the config's network takes {want} "
                     f"(sensing.fine_map_px = {cfg.sensing.fine_map_px}): generate them with the same --config")


def main():
    args = parse_args()
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    # Weight decay drives weights below the float32 normal range, where CPU math is far slower: an fp32
    # training step on the shipped weights ran 3.7x faster with subnormals flushed (1.2 vs 4.5 graphs/s).
    torch.set_flush_denormal(True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = load_config(args.config)
    shards = shard_files(args.data)
    heads = [shard_shapes(f) for f in shards]
    aimed = args.far_weight != 1.0
    # only the channels the network takes; with --far-weight, which robots' goals lie beyond one pixel
    data = Graphs(shards, input_channels(heads, cfg), heads, cnn_pixel_m(cfg) if aimed else None)
    envs = np.unique(data.env)
    rng = np.random.default_rng(args.seed)
    val_envs = rng.choice(envs, max(1, int(round(len(envs) * args.val_fraction))), replace=False)
    val = np.isin(data.env, val_envs)
    train_idx, val_idx = np.flatnonzero(~val), np.flatnonzero(val)

    policy = LpacPolicy.load(args.init, cfg, widen=True) if args.init else LpacPolicy.new(cfg)
    net = policy.net.to(args.device)
    if args.channels_last == 1 or (args.channels_last < 0 and not args.bf16):
        net.perception.to(memory_format=torch.channels_last)
    if not args.init:
        acts = np.concatenate([data.get("actions", b).reshape(-1, 2) for b in data.batches(train_idx, len(data), None)])
        # Isotropic scale, zero mean: keeps the normalisation invariant under the dihedral group.
        net.action_mean.zero_()
        net.action_std.fill_(float(np.sqrt((acts.astype(np.float64) ** 2).mean())))
    opt = torch.optim.Adam(net.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    new_weights = scaled_new_weights(policy, args.widened_lr_scale)
    # What the saved batch order indexes into: a resume on other data or another split would train on
    # the wrong graphs.
    split = {"files": data.files, "graphs": len(data), "val_fraction": args.val_fraction, "seed": args.seed}
    run = TrainingState(split=split)
    last = out / "last.pt"
    if last.exists():
        run = TrainingState.resume(last, net, opt, rng, args.device)
        if run.split is not None and run.split != split:
            changed = [k for k in split if run.split.get(k) != split[k]]
            raise SystemExit(f"{last} was trained on other data or another split ({', '.join(changed)} differ): "
                             f"use another --out, or the same --data, --val-fraction and --seed")
        print(f"resumed from {last} at epoch {run.epoch}, batch {run.next_batch}, {run.elapsed_s / 60:.1f} min in")

    def batch(idx, k=0):
        x = torch.from_numpy(data.get("inputs", idx).astype(np.float32)).to(args.device)
        y = torch.from_numpy(data.get("actions", idx)).to(args.device)
        a = torch.from_numpy(data.get("adjacency", idx).astype(bool)).to(args.device)
        far = torch.from_numpy(data.get("far", idx)).to(args.device) if aimed else None   # dihedral-invariant
        if k:
            x, y = dihedral(x, y, k)
        return x, a, (y - net.action_mean) / net.action_std, far

    def predict(x, a):
        with torch.autocast(device_type=args.device.split(":")[0], dtype=torch.bfloat16, enabled=bool(args.bf16)):
            return net(x, a).float()

    def objective(pred, y, far):
        return imitation_loss(pred, y, far, args.far_weight, args.direction_weight)

    @torch.no_grad()
    def validate():
        """The objective and its plain MSE on the validation graphs."""
        net.eval()
        total = mse = 0.0
        for idx in data.batches(val_idx, 16, None):
            x, a, y, far = batch(idx)
            pred = predict(x, a)
            total += objective(pred, y, far).item() * len(idx)
            mse += imitation_loss(pred, y).item() * len(idx)
        net.train()
        return total / len(val_idx), mse / len(val_idx)

    def save_state():
        run.elapsed_s = time.time() - t0
        run.save(last, net, opt, rng)
        net.to(args.device)

    from tqdm import tqdm
    log_path = out / "loss.csv"
    new_log = not log_path.exists() or (run.epoch == 0 and run.next_batch == 0)
    log = open(log_path, "w" if new_log else "a", newline="")
    writer = csv.writer(log)
    if new_log:
        writer.writerow(["epoch", "train_loss", "val_loss", "elapsed_s", "samples_per_s"])
    budget_s = args.max_minutes * 60
    run.finished = run.finished and bool(budget_s) and run.elapsed_s >= budget_s    # a longer budget trains on
    stop = StopRequest()
    t0 = time.time() - run.elapsed_s            # the budget and the cosine run on across restarts
    meta = {"args": asdict(args), "data_files": data.files, "swarm_sizes": data.sizes, "train_graphs": len(train_idx),
            "val_graphs": len(val_idx), "val_env_seeds": sorted(int(e) for e in val_envs)}
    while run.epoch < args.epochs and not run.finished:
        net.train()
        if run.batches is None:
            run.start_epoch(data.batches(train_idx, args.batch_graphs, rng))
        epoch, batches = run.epoch, run.batches
        bar = tqdm(range(run.next_batch, len(batches)), desc=f"epoch {epoch}", leave=False, initial=run.next_batch,
                   total=len(batches))
        out_of_time, t_part, t_saved = False, time.time(), time.time()
        for b in bar:
            if args.cosine:
                done = ((time.time() - t0) / budget_s if budget_s else (epoch + b / len(batches)) / args.epochs)
                for group in opt.param_groups:
                    group["lr"] = args.lr * 0.5 * (1.0 + np.cos(np.pi * min(done, 1.0)))
            idx = np.sort(batches[b])
            x, a, y, far = batch(idx, int(rng.integers(8)) if args.augment else 0)
            loss = objective(predict(x, a), y, far)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if new_weights:
                new_weights.before_step()
            opt.step()
            if new_weights:
                new_weights.after_step()
            run.add_batch(loss.item(), len(idx), y.shape[0] * y.shape[1])
            bar.set_postfix(loss=f"{run.train_loss:.4f}")
            run.elapsed_s = time.time() - t0
            if budget_s and run.elapsed_s > budget_s:
                out_of_time = True
                break
            if stop.signal or time.time() - t_saved >= args.checkpoint_minutes * 60:
                run.epoch_s += time.time() - t_part
                t_part = t_saved = time.time()
                save_state()                        # mid-epoch: a kill from here on loses at most this much
                if stop.signal:
                    log.close()
                    print(f"interrupted ({stop.name}) at epoch {epoch}, batch {run.next_batch}: "
                          f"state saved to {last}; rerun the same command to resume")
                    raise SystemExit(128 + stop.signal)
        run.epoch_s += time.time() - t_part
        val_loss, val_mse = validate()
        rate = run.robots_seen / max(run.epoch_s, 1e-9)
        writer.writerow([epoch, run.train_loss, val_loss, round(time.time() - t0, 1), round(rate, 1)])
        log.flush()
        print(f"epoch={epoch} train_loss={run.train_loss:.5f} val_loss={val_loss:.5f} val_mse={val_mse:.5f} "
              f"robot_samples_per_s={rate:.0f}")
        if val_loss < run.best_val:
            run.best_val = val_loss
            LpacPolicy(net.cpu(), cfg).save(out / "best.pt", meta | {"epoch": epoch, "val_loss": val_loss,
                                                                      "val_mse": val_mse})
            net.to(args.device)
        run.end_epoch(finished=out_of_time)
        save_state()
        plot_loss(log_path, out / "loss.png")
        if out_of_time:
            print(f"stopped: time budget of {args.max_minutes} min reached")
    log.close()
    print(f"best_val_loss={run.best_val:.5f} epochs_done={run.epoch} minutes={(time.time() - t0) / 60:.1f}")


@dataclass
class TrainingState:
    """Where a run stands, saved in OUT/last.pt every --checkpoint-minutes and at each epoch's end: the
    epoch, its batch order and the next batch, the numpy generator (batch order and augmentation), the
    training time used, and the epoch's running sums.  A resumed run continues as if never stopped."""
    epoch: int = 0
    batches: list | None = None         # this epoch's batches (graph indices); None between epochs
    next_batch: int = 0
    elapsed_s: float = 0.0
    best_val: float = float("inf")
    finished: bool = False              # the time budget ran out: a rerun trains no more
    loss_sum: float = 0.0
    graphs_seen: int = 0
    robots_seen: int = 0
    epoch_s: float = 0.0
    split: dict | None = None           # the data files, graph count and validation split; None: older state

    @property
    def train_loss(self) -> float:
        return self.loss_sum / max(self.graphs_seen, 1)

    def start_epoch(self, batches: list) -> None:
        self.batches, self.next_batch = batches, 0
        self.loss_sum, self.graphs_seen, self.robots_seen, self.epoch_s = 0.0, 0, 0, 0.0

    def add_batch(self, loss: float, graphs: int, robots: int) -> None:
        self.loss_sum += loss * graphs
        self.graphs_seen += graphs
        self.robots_seen += robots
        self.next_batch += 1

    def end_epoch(self, finished: bool) -> None:
        self.epoch, self.batches, self.next_batch, self.finished = self.epoch + 1, None, 0, finished

    def save(self, path: Path, net, opt, rng: np.random.Generator) -> None:
        state = {"net": net.state_dict(), "opt": opt.state_dict(), "rng": rng.bit_generator.state,
                 "run": asdict(self) | {"batches": None if self.batches is None
                                        else [b.tolist() for b in self.batches]}}
        write_file_atomic(path, lambda f: torch.save(state, f))

    @classmethod
    def resume(cls, path: Path, net, opt, rng: np.random.Generator, device: str) -> "TrainingState":
        state = torch.load(path, map_location=device, weights_only=False)
        net.load_state_dict(state["net"])
        opt.load_state_dict(state["opt"])
        if "run" not in state:          # a last.pt of before mid-epoch checkpoints: whole epochs only
            return cls(epoch=state["epoch"] + 1, best_val=state["best_val"])
        rng.bit_generator.state = state["rng"]
        run = cls(**state["run"])
        if run.batches is not None:
            run.batches = [np.asarray(b, dtype=np.int64) for b in run.batches]
        return run


class StopRequest:
    """SIGINT / SIGTERM ask the loop to save its state after the current batch and stop (a second
    signal stops at once)."""

    def __init__(self):
        self.signal, self.name = 0, ""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum, frame):
        if self.signal:
            raise KeyboardInterrupt
        self.signal, self.name = signum, signal.Signals(signum).name


def plot_loss(csv_path: Path, png_path: Path):
    """Loss curves of one run, or of several stages in one CSV (a `stage` column, as the shipped model's
    log): then epochs run on across stages, with a labelled line where each stage starts."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = list(csv.DictReader(open(csv_path)))
    if not rows:
        return
    staged = "stage" in rows[0]
    ep = list(range(len(rows))) if staged else [int(r["epoch"]) for r in rows]
    fig, ax = plt.subplots(figsize=(8.3, 4.8) if staged else (6, 4))
    ax.plot(ep, [float(r["train_loss"]) for r in rows], "o-" if staged else "-", ms=4, label="train")
    ax.plot(ep, [float(r["val_loss"]) for r in rows], "o-" if staged else "-", ms=4,
            label="validation (split of that stage)" if staged else "validation")
    for i, r in enumerate(rows):
        if staged and (i == 0 or r["stage"] != rows[i - 1]["stage"]):
            ax.axvline(i - 0.5, color="0.7", lw=1)
            ax.text(i - 0.35, 0.97, r["stage"], rotation=90, va="top", fontsize=8, transform=ax.get_xaxis_transform())
    ax.set_xlabel("epoch (all stages in order)" if staged else "epoch")
    ax.set_ylabel("MSE (normalised actions)")
    ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="lower left") if staged else ax.legend()
    fig.tight_layout()
    fig.savefig(png_path, dpi=100 if staged else 120)
    plt.close(fig)


if __name__ == "__main__":
    main()
