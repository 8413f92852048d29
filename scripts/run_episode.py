"""One in-process episode: one environment, one controller, one formulation, no ROS.

Writes OUT/config.toml (the resolved config), OUT/world.png (state 0) before the first step, then as
it runs OUT/episode.csv (per-field normalised cost, max cost, lambda, positions) and
OUT/episode_exact.jsonl (the same rows at full float64, the launcher's format); at the end
OUT/episode.png (per-field costs and lambda over time) and OUT/world.png again (start and final
state side by side, trajectories); with --animate OUT/episode.mp4 (ffmpeg) or OUT/episode.gif.
scripts/render.py redraws the folder.  Options and files are checked before anything is written
(a bad one: one line on stderr, exit code 2).

    python scripts/run_episode.py --controller ccvt --formulation fair --seed 3 --out runs/episode --animate
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import sys
from pathlib import Path

from robot_node.lpac import CheckpointError  # noqa: E402
from robot_node.registry import CONTROLLER_NAMES, make_controller  # noqa: E402
from scripts.render import frame_bar  # noqa: E402
from world_sim import render  # noqa: E402
from world_sim.atomic_file import folder_problem  # noqa: E402
from world_sim.config import ConfigError, dump_toml, load_config  # noqa: E402
from dual_coordinator.episode import Episode, EpisodeSetup  # noqa: E402
from world_sim.run_log import RunLog, plot_run  # noqa: E402


class OptionError(ValueError):
    """A bad option or file: one line, exit code 2."""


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
    ap.add_argument("--animate", action="store_true", help="also write episode.mp4 (ffmpeg) or episode.gif")
    return ap


def _check_out(out: Path) -> None:
    if (why := folder_problem(out)) is not None:
        raise OptionError(f"--out: {why}")


def run(args) -> dict:
    from robot_node.perception import perception_input
    from tqdm import tqdm
    overrides = {k: v for k, v in {"robots.num_robots": args.robots, "fields.num_fields": args.fields,
                                   "episode.num_steps": args.steps, "dual.formulation": args.formulation,
                                   "dual.constraint_mu": args.mu, "episode.seed": args.seed}.items() if v is not None}
    try:
        cfg = load_config(args.config, overrides)
        controller = make_controller(args.controller, cfg, args.model)
    except (ConfigError, CheckpointError) as exc:
        raise OptionError(str(exc)) from None
    out = Path(args.out)
    _check_out(out)
    setup = EpisodeSetup.make(cfg, seed=args.seed)
    episode = Episode(setup, controller)
    title = f"{args.controller}, {cfg.dual.formulation} coverage, N={cfg.robots.num_robots}, seed {args.seed}"

    def scene(records) -> render.Scene:
        return render.Scene(render.RunRecords.from_steps(cfg, records, title), setup.world.fields, setup.thresholds)

    out.mkdir(parents=True, exist_ok=True)
    (out / render.CONFIG_FILE).write_text(dump_toml(cfg))
    render.save_world(out / render.WORLD_FILE, scene(episode.records[:1]), [0], 0, perception_input)
    csv_path = out / "episode.csv"
    meta = {"controller": args.controller, "seed": args.seed, "cost_ref_m2": episode.cost_ref,
            "thresholds": None if setup.thresholds is None else setup.thresholds.tolist(), "config": cfg.to_dict()}
    with RunLog(csv_path, setup.world.fields.shape[0], cfg.robots.num_robots, cfg.dynamics.dt_s, meta) as log, \
            open(out / render.EXACT_FILE, "w") as exact, \
            tqdm(total=cfg.episode.num_steps, desc=f"{args.controller} {cfg.dual.formulation}") as bar:
        def on_step(rec):
            log.write(rec.step, rec.costs, rec.lam, rec.positions_m)
            exact.write(render.exact_row(rec.step, rec.costs, rec.lam, rec.positions_m) + "\n")
            exact.flush()
            if rec.step:
                bar.update(1)
                bar.set_postfix(max_cost=f"{rec.max_cost:.3f}")
        records = episode.run(on_step=on_step)
    png = plot_run(csv_path, out / "episode.png", f"{args.controller}, {cfg.dual.formulation} coverage, seed {args.seed}")
    final = records[-1]
    full = scene(records)
    world = render.save_world(out / render.WORLD_FILE, full, [0, final.step] if final.step else [0], 0,
                              perception_input)
    result = {"controller": args.controller, "formulation": cfg.dual.formulation, "steps": final.step,
              "final_max_cost": round(final.max_cost, 4), "initial_max_cost": round(records[0].max_cost, 4),
              "csv": str(csv_path), "plot": str(png), "world": str(world)}
    if args.animate:
        result["animation"] = str(render.animate(out, full, progress=frame_bar))
    return result


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        result = run(args)
    except OptionError as exc:
        print(f"run_episode: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    print(" ".join(f"{k}={v}" for k, v in result.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
