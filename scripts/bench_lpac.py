"""Benchmark: LPAC per-robot inference (one thread) and training throughput.

Per robot and step, as the ROS node runs it: building the perception input, the CNN (BatchNorm
folded; the unfolded layers are the baseline, timed in alternating blocks), one graph-filter hop
(neighbour sum) and one layer's combine, the action MLP.  Each figure is a median over blocks.
Training: robot samples per second for fp32 (the convolutions channels-last, as scripts/train.py
trains them, against contiguous, in alternating blocks) and bf16 autocast on --threads threads
(ratios printed; --train 0 leaves it out).  --config FILE times that config's network and input (e.g.
config/lpac_multiscale.toml: 6 input channels).  Last line key=value.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from robot_node.lpac import LpacNet, neighbour_sum
from robot_node.perception import num_channels, perception_input
from world_sim.config import load_config
from world_sim.fields import generate_fields
from world_sim.sensing import ObservationMaps, sense


def timed_ms(fn, repeats=50, blocks=7):
    """Median over blocks of the mean time per call: this VM's speed jumps by tens of percent."""
    fn()
    per_block = []
    for _ in range(blocks):
        t = time.perf_counter()
        for _ in range(repeats):
            fn()
        per_block.append(1e3 * (time.perf_counter() - t) / repeats)
    return float(np.median(per_block))


def paired_ms(fn, baseline, repeats=50, blocks=15):
    """Medians of fn and baseline timed in alternating blocks, and the median per-pair speedup."""
    t = np.array([[timed_ms(f, repeats, blocks=1) for f in (fn, baseline)] for _ in range(blocks)])
    return float(np.median(t[:, 0])), float(np.median(t[:, 1])), float(np.median(t[:, 1] / t[:, 0]))


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--threads", type=int, default=2, help="training threads")
    ap.add_argument("--batch-graphs", type=int, default=8)
    ap.add_argument("--neighbours", type=int, default=6)
    ap.add_argument("--config", default=None, help="TOML config (default: the schema defaults, the paper's)")
    ap.add_argument("--train", type=int, default=1, help="0: per-robot inference only")
    args = ap.parse_args()
    cfg = load_config(args.config)
    rng = np.random.default_rng(0)
    net = LpacNet.for_config(cfg).eval()

    torch.set_num_threads(1)
    fields = generate_fields(cfg, rng)
    maps = ObservationMaps(fields.shape[0], cfg.world.size_px, cfg.sensing.local_map_px // 2)
    pos = np.array([500.3, 400.7])
    for dx in range(-60, 61, 20):
        maps.integrate(sense(fields, np.array([500 + dx, 400]), cfg.sensing.sensor_window_px))
    nbrs = pos + rng.uniform(-150, 150, (args.neighbours, 2))
    lam = np.full(fields.shape[0], 0.25)
    t_input = timed_ms(lambda: perception_input(maps, pos, nbrs, lam, cfg))
    x = torch.from_numpy(perception_input(maps, pos, nbrs, lam, cfg))[None]
    with torch.no_grad():
        t_cnn, t_cnn_unfolded, fold_speedup = paired_ms(lambda: net.perception(x),  # BatchNorm folded
                                                        lambda: net.perception.head(net.perception.convs(x)))
        feat = torch.randn(cfg.model.gnn_hidden_dim)
        received = [(torch.randn(cfg.model.gnn_hidden_dim), 5) for _ in range(args.neighbours)]
        t_hop = timed_ms(lambda: neighbour_sum(feat, args.neighbours, received))
        hops = [torch.randn(cfg.model.gnn_hidden_dim) for _ in range(cfg.model.gnn_hops + 1)]
        t_combine = timed_ms(lambda: net.gnn[1].combine(hops))
        t_action = timed_ms(lambda: net.action(feat[None]))
    per_robot = t_input + t_cnn + t_action
    gnn = cfg.model.gnn_layers * (cfg.model.gnn_hops * t_hop + t_combine)
    print(f"per robot, 1 thread: input {t_input:.3f} ms, CNN {t_cnn:.3f} ms, action {t_action:.3f} ms "
          f"-> perception+action {per_robot:.3f} ms")
    print(f"CNN with BatchNorm unfolded {t_cnn_unfolded:.3f} ms -> folding is {fold_speedup:.2f}x (median of paired blocks)")
    print(f"GNN per robot: hop sum ({args.neighbours} nbrs) {t_hop:.3f} ms, layer combine {t_combine:.3f} ms "
          f"-> {cfg.model.gnn_layers} layers x {cfg.model.gnn_hops} hops {gnn:.3f} ms (+ network rounds)")
    inference = (f"perception_action_ms={per_robot:.3f} input_ms={t_input:.3f} cnn_ms={t_cnn:.3f} "
                 f"channels={num_channels(cfg)} bn_fold_speedup={fold_speedup:.2f} gnn_compute_ms={gnn:.3f}")
    if not args.train:
        print(inference)
        return

    torch.set_num_threads(args.threads)
    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-4, weight_decay=1e-3)
    b, n = args.batch_graphs, cfg.robots.num_robots
    px = cfg.sensing.cnn_map_px
    xb = torch.randn(b, n, num_channels(cfg), px, px)
    adj = torch.rand(b, n, n) < 0.2
    adj = adj | adj.transpose(1, 2)
    yb = torch.randn(b, n, 2)

    def step(bf16=False):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = net(xb, adj)
        loss = ((out.float() - yb) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    def layout(memory_format):
        def run():
            net.perception.to(memory_format=memory_format)
            step()
        return run

    # scripts/train.py's default layout (channels last) against the contiguous one, alternating blocks
    t_last, t_contiguous, last_speedup = paired_ms(layout(torch.channels_last), layout(torch.contiguous_format),
                                                   repeats=3, blocks=5)
    net.perception.to(memory_format=torch.contiguous_format)
    fp32_sps, last_sps = b * n / (t_contiguous / 1e3), b * n / (t_last / 1e3)
    print(f"training fp32: {fp32_sps:.0f} robot samples/s on {args.threads} threads, {last_sps:.0f} with the "
          f"convolutions channels-last ({last_speedup:.2f}x, paired blocks)")
    bf16_sps = b * n / (timed_ms(lambda: step(True), 5, blocks=1) / 1e3)
    print(f"training bf16: {bf16_sps:.0f} robot samples/s on {args.threads} threads")
    print(f"{inference} train_fp32_sps={fp32_sps:.0f} train_fp32_channels_last_sps={last_sps:.0f} "
          f"channels_last_speedup={last_speedup:.2f} train_bf16_sps={bf16_sps:.0f} "
          f"bf16_speedup={bf16_sps / fp32_sps:.2f}")


if __name__ == "__main__":
    main()
