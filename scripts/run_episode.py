"""One in-process episode: one environment, one controller, one formulation, no ROS.

Writes OUT/episode.csv as it runs (per-field normalised cost, max cost, lambda, positions) and
OUT/episode.png (per-field costs and lambda over time).

    python scripts/run_episode.py --controller ccvt --formulation fair --seed 3 --out runs/episode
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
from pathlib import Path

from robot_node.registry import CONTROLLER_NAMES, make_controller  # noqa: E402
from world_sim.config import load_config  # noqa: E402
from dual_coordinator.episode import Episode, EpisodeSetup  # noqa: E402
from world_sim.run_log import RunLog, plot_run  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", help="TOML config (defaults: the paper's)")
    ap.add_argument("--controller", default="ccvt", choices=CONTROLLER_NAMES)
    ap.add_argument("--formulation", default=None, choices=("fair", "constrained"))
    ap.add_argument("--mu", type=float, default=None, help="constrained: alpha_m ~ N(mu, 0.1)")
    ap.add_argument("--robots", type=int, default=None)
    ap.add_argument("--fields", type=int, default=None)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", default=None, help="LPAC checkpoint (default: the shipped model)")
    ap.add_argument("--out", default="runs/episode")
    return ap


def run(args) -> dict:
    from tqdm import tqdm
    overrides = {k: v for k, v in {"robots.num_robots": args.robots, "fields.num_fields": args.fields,
                                   "episode.num_steps": args.steps, "dual.formulation": args.formulation,
                                   "dual.constraint_mu": args.mu, "episode.seed": args.seed}.items() if v is not None}
    cfg = load_config(args.config, overrides)
    setup = EpisodeSetup.make(cfg, seed=args.seed)
    episode = Episode(setup, make_controller(args.controller, cfg, args.model))
    out = Path(args.out)
    csv_path = out / "episode.csv"
    meta = {"controller": args.controller, "seed": args.seed, "cost_ref_m2": episode.cost_ref,
            "thresholds": None if setup.thresholds is None else setup.thresholds.tolist(), "config": cfg.to_dict()}
    with RunLog(csv_path, setup.world.fields.shape[0], cfg.robots.num_robots, cfg.dynamics.dt_s, meta) as log, \
            tqdm(total=cfg.episode.num_steps, desc=f"{args.controller} {cfg.dual.formulation}") as bar:
        def on_step(rec):
            log.write(rec.step, rec.costs, rec.lam, rec.positions_m)
            if rec.step:
                bar.update(1)
                bar.set_postfix(max_cost=f"{rec.max_cost:.3f}")
        records = episode.run(on_step=on_step)
    png = plot_run(csv_path, out / "episode.png", f"{args.controller}, {cfg.dual.formulation} coverage, seed {args.seed}")
    final = records[-1]
    result = {"controller": args.controller, "formulation": cfg.dual.formulation, "steps": final.step,
              "final_max_cost": round(final.max_cost, 4), "initial_max_cost": round(records[0].max_cost, 4),
              "csv": str(csv_path), "plot": str(png)}
    return result


def main():
    result = run(build_parser().parse_args())
    print(" ".join(f"{k}={v}" for k, v in result.items()))


if __name__ == "__main__":
    main()
