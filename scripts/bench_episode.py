"""Benchmark: in-process episode speed (32 robots, 4 fields, 1024^2) and the evaluation budget.

Times --steps steps of each controller (the CVT family and LPAC, built by
``robot_node.registry.make_controller`` as the sweep workers do) on one core, and, as the baseline
in the same process, the centralized CVT step done naively: kd-tree labelling of every pixel for
the scores and the centroids (--baseline-steps 0 skips it).  Estimates the wall time of the
100-env x 500-step evaluation of the timed controllers on --workers cores.  Last line: key=value
headline figures, <controller>_ms_per_step among them.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time

import numpy as np
import torch

from robot_node.controllers import CvtController  # noqa: E402
from robot_node.registry import make_controller  # noqa: E402
from scripts.bench_geometry import brute_force  # noqa: E402
from world_sim.config import load_config  # noqa: E402
from dual_coordinator.episode import Episode, EpisodeSetup  # noqa: E402
from world_sim.world import goal_velocity, integrate  # noqa: E402


def naive_ccvt_step(ep: Episode):
    """Centralized CVT step with brute-force geometry (the pre-optimisation way)."""
    cfg = ep.cfg
    team = ep.team_maps.weighted(ep.dual.field_weights())[None].astype(np.float64)
    _, _, centroids = brute_force(team, ep.positions, cfg.world.resolution_m_per_px)
    goals = np.where(np.isfinite(centroids[0]), centroids[0], ep.positions)
    ep.positions = integrate(ep.positions, goal_velocity(ep.positions, goals, cfg), cfg)
    ep._sense()
    brute_force(ep.world.fields, ep.positions, cfg.world.resolution_m_per_px)      # scoring


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--baseline-steps", type=int, default=10)
    ap.add_argument("--controllers", default="clairvoyant,ccvt,dcvt,sfcc,lpac")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = load_config(None, {"episode.num_steps": args.steps})
    setup = EpisodeSetup.make(cfg, seed=args.seed)
    ms = {}
    for name in args.controllers.split(","):
        ep = Episode(setup, make_controller(name, cfg))
        t = time.perf_counter()
        ep.run(args.steps)
        ms[name] = 1e3 * (time.perf_counter() - t) / args.steps
        print(f"{name:12s} {ms[name]:7.1f} ms/step  ({1e3 / ms[name]:6.1f} steps/s)  final max cost "
              f"{ep.records[-1].max_cost:.3f}")
    headline = [f"{name}_ms_per_step={v:.1f}" for name, v in ms.items()]
    ccvt = ms.get("ccvt", float("nan"))
    if args.baseline_steps > 0:
        ep = Episode(setup, CvtController("ccvt"))
        t = time.perf_counter()
        for _ in range(args.baseline_steps):
            naive_ccvt_step(ep)
        naive_ms = 1e3 * (time.perf_counter() - t) / args.baseline_steps
        print(f"{'naive ccvt':12s} {naive_ms:7.1f} ms/step  (kd-tree labelling; {args.baseline_steps} steps)")
        headline.append(f"ccvt_speedup_vs_naive={naive_ms / ccvt:.1f}")
    total_ms = sum(ms.values())
    eval_min = 100 * 500 * total_ms / 1e3 / args.workers / 60
    print(f"estimated 100-env x 500-step evaluation of {list(ms)}: {eval_min:.1f} min on {args.workers} cores")
    first = [f"ccvt_steps_per_s={1e3 / ccvt:.1f}"] if "ccvt" in ms else []
    print(" ".join(first + headline + [f"eval_100x500_min={eval_min:.1f}"]))


if __name__ == "__main__":
    main()
