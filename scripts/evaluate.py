"""Evaluate controllers over many environments, in-process, for fair or constrained coverage.

Every controller gets the same fields, initial positions and thresholds in environment e
(seed = --seed + e).  Environments run in parallel (scripts/executor.py: local processes, or a Dask
cluster with --scheduler tcp://HOST:PORT); each (env, controller, mu) result is written to
OUT/results/ as soon as it finishes, so a rerun resumes where it stopped.

Fair: the final max cost normalised by the clairvoyant's in the same environment (mean +- std;
the paper's "+81% / +246% / +250% / +258%"), how often each non-clairvoyant controller is best
(the paper's Table I columns) and the mean final max cost.  Constrained: the share of infeasible
fields (J_m > alpha_m at the end) and of infeasible problems (any field), per mu.

    python scripts/evaluate.py --envs 20 --robots 32 --fields 4 \\
        --controllers clairvoyant,ccvt,dcvt,sfcc --formulation fair --seed 0 --out runs/eval_fair
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # one BLAS thread per worker process

import argparse
import json
import time
from pathlib import Path

import numpy as np

from robot_node.registry import CONTROLLER_NAMES  # noqa: E402
from scripts.executor import (ExecutorError, check_scheduler, local_copy, make_executor, run_writing,
                              share_file)  # noqa: E402
from robot_node.model_files import sha256_file  # noqa: E402
from scripts.result_key import config_digest, make_key, to_run  # noqa: E402
from world_sim.atomic_file import write_npz_atomic  # noqa: E402
from world_sim.config import ConfigError, read_toml  # noqa: E402


def build_parser():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, default=20)
    ap.add_argument("--robots", type=int, default=32)
    ap.add_argument("--fields", type=int, default=4)
    ap.add_argument("--controllers", default="clairvoyant,ccvt,dcvt,sfcc")
    ap.add_argument("--formulation", default="fair", choices=("fair", "constrained"))
    ap.add_argument("--mu", default="0.3,0.4,0.5,0.6,0.7,0.8,0.9",
                    help="constrained: comma-separated constraint levels, alpha_m ~ N(mu, 0.1)")
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", default=None)
    ap.add_argument("--model", default=None, help="LPAC model: a shipped variant (robot_node/model_files.py) "
                    "or a checkpoint file (default: the default variant)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--scheduler", default=None, help="run on the Dask cluster at tcp://HOST:PORT (default: local)")
    ap.add_argument("--out", default="runs/eval")
    return ap


def job_path(out: Path, env: int, controller: str, mu) -> Path:
    tag = "" if mu is None else f"_mu{mu:.2f}"
    return out / "results" / f"env{env:04d}_{controller}{tag}.npz"


def run_job(job) -> dict:
    """One episode on a worker; the config's tables and the model travel with the job (no shared files)."""
    args, env, controller, mu, tables, model = job
    import torch
    torch.set_num_threads(1)
    from robot_node.registry import make_controller
    from dual_coordinator.episode import Episode, EpisodeSetup
    cfg = job_config(args, tables, mu)
    setup = EpisodeSetup.make(cfg, seed=args.seed + env)
    model_path = local_copy(model) if model is not None else None
    t = time.perf_counter()
    records = Episode(setup, make_controller(controller, cfg, model_path)).run()
    elapsed = time.perf_counter() - t
    return dict(costs=np.stack([r.costs for r in records]), lam=np.stack([r.lam for r in records]),
                thresholds=np.array([]) if setup.thresholds is None else setup.thresholds,
                seconds=elapsed, steps=len(records) - 1)


def job_config(args, tables: dict, mu):
    """The episode config of one job: the --config file's tables and these flags."""
    from world_sim.config import config_from_dict
    over = {"robots.num_robots": args.robots, "fields.num_fields": args.fields, "episode.num_steps": args.steps,
            "dual.formulation": args.formulation}
    if mu is not None:
        over["dual.constraint_mu"] = mu
    return config_from_dict(tables).replace(**over)


def job_key(args, tables: dict, env: int, controller: str, mu, model_sha256: str) -> str:
    """What makes a result: the episode's config, its seed, the controller and (LPAC) the model."""
    return make_key(config_sha256=config_digest(job_config(args, tables, mu)), seed=args.seed + env,
                    controller=controller, model_sha256=model_sha256 if controller.startswith("lpac") else "")


def model_choice(choice: str | None) -> Path:
    """--model: a shipped variant's name or a checkpoint file (one line when it is neither)."""
    from robot_node.model_files import ModelFileError, resolve_model
    try:
        return resolve_model(choice)
    except ModelFileError as exc:
        raise SystemExit(f"--model: {exc}") from None


def check_model(model_file: Path, tables: dict) -> None:
    """The checkpoint loads for the config (missing, or built for other keys, e.g. another
    sensing.fine_map_px): one line before any episode runs, not a worker's traceback."""
    from robot_node.lpac import CheckpointError, LpacPolicy
    from world_sim.config import config_from_dict
    try:
        cfg = config_from_dict(tables)
    except ConfigError as exc:
        raise SystemExit(str(exc)) from None
    try:
        LpacPolicy.load(model_file, cfg)        # the flags set no model key
    except CheckpointError as exc:
        raise SystemExit(f"--model: {exc}") from None


def write_result(path: Path, key: str, result: dict) -> None:
    """One episode's result with the key of what made it (scripts/result_key.py); always whole."""
    write_npz_atomic(path, key=np.array(key), **result)


def load(out: Path, envs, controllers, mu):
    res = {}
    for c in controllers:
        res[c] = [dict(np.load(job_path(out, e, c, mu))) for e in envs]
    return res


def fair_table(res, controllers):
    final = {c: np.array([r["costs"][-1].max() for r in res[c]]) for c in controllers}
    rivals = [c for c in controllers if c != "clairvoyant"]
    best = np.argmin(np.stack([final[c] for c in rivals]), axis=0) if rivals else np.array([])
    rows = []
    for c in controllers:
        row = {"controller": c, "final_max_cost_mean": final[c].mean(), "final_max_cost_std": final[c].std()}
        if "clairvoyant" in controllers:
            ratio = final[c] / final["clairvoyant"]
            row |= {"ratio_to_clairvoyant_mean": ratio.mean(), "ratio_to_clairvoyant_std": ratio.std()}
        if c in rivals:
            row["best_envs"] = int((best == rivals.index(c)).sum())
        rows.append(row)
    return rows, final


def constrained_rows(res, controllers, mu):
    rows = []
    for c in controllers:
        infeasible = np.stack([r["costs"][-1] > r["thresholds"] for r in res[c]])     # (envs, M)
        rows.append({"controller": c, "mu": mu, "infeasible_fields_pct": 100 * infeasible.mean(),
                     "infeasible_problems_pct": 100 * infeasible.any(axis=1).mean()})
    return rows


def write_table(rows, path_md: Path, path_csv: Path):
    keys = list(dict.fromkeys(k for r in rows for k in r))
    fmt = lambda v: f"{v:.3f}" if isinstance(v, float) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(fmt(r.get(k, "")) for k in keys) + " |" for r in rows]
    path_md.write_text("\n".join(lines) + "\n")
    with open(path_csv, "w") as f:
        f.write(",".join(keys) + "\n")
        for r in rows:
            f.write(",".join(fmt(r.get(k, "")) for k in keys) + "\n")
    return "\n".join(lines)


def plot_curves(res, controllers, dt_s, out: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.5))
    header, cols = ["time_s"], []
    for c in controllers:
        curves = np.stack([r["costs"].max(axis=1) for r in res[c]])                 # (envs, S+1)
        mean, std = curves.mean(0), curves.std(0)
        t = np.arange(curves.shape[1]) * dt_s
        ax.plot(t, mean, label=c)
        ax.fill_between(t, mean - std, mean + std, alpha=0.2)
        header += [c, f"{c}_std"]
        cols += [mean, std]
    ax.set_xlabel("time [s]")
    ax.set_ylabel("max normalised coverage cost")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "cost_curves.png", dpi=120)
    plt.close(fig)
    np.savetxt(out / "cost_curves.csv", np.column_stack([t] + cols), delimiter=",", header=",".join(header),
               comments="", fmt="%.6g")


def plot_constrained(rows, controllers, out: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, c in enumerate(controllers):     # one colour per controller; fields solid, problems dashed
        rs = [r for r in rows if r["controller"] == c]
        mus = [r["mu"] for r in rs]
        color = f"C{i}"
        ax.plot(mus, [r["infeasible_fields_pct"] for r in rs], "o-", color=color, label=f"{c} (fields)")
        ax.plot(mus, [r["infeasible_problems_pct"] for r in rs], "s--", color=color, label=f"{c} (problems)")
    ax.set_xlabel("constraint level mu")
    ax.set_ylabel("infeasible [%]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "infeasibility.png", dpi=120)
    plt.close(fig)


def main():
    args = build_parser().parse_args()
    controllers = [c for c in args.controllers.split(",") if c]
    unknown = [c for c in controllers if c not in CONTROLLER_NAMES]
    if unknown:
        raise SystemExit(f"--controllers: unknown {unknown} (known: {', '.join(CONTROLLER_NAMES)})")
    mus = [float(m) for m in args.mu.split(",")] if args.formulation == "constrained" else [None]
    try:
        tables = {} if args.config is None else read_toml(args.config)
        if args.scheduler:
            check_scheduler(args.scheduler)
    except (ConfigError, ExecutorError) as exc:
        raise SystemExit(str(exc)) from None
    uses_lpac = any(c.startswith("lpac") for c in controllers)
    model_file = model_choice(args.model) if uses_lpac else None
    if uses_lpac:
        check_model(model_file, tables)
    out = Path(args.out)
    envs = list(range(args.envs))
    # Slowest controllers first keeps both cores busy to the end.
    order = {"dcvt": 0, "lpac": 1, "sfcc": 2, "ccvt": 3, "clairvoyant": 4}
    jobs = [(args, e, c, mu) for mu in mus for e in envs for c in sorted(controllers, key=lambda c: order.get(c, 0))]
    model_sha = sha256_file(model_file) if uses_lpac else ""
    try:
        keys = {j[1:]: (job_path(out, *j[1:]), job_key(args, tables, *j[1:], model_sha)) for j in jobs}
    except ConfigError as exc:
        raise SystemExit(str(exc)) from None
    todo = [(args, *j) for j in to_run(keys, "--out")]     # resume: what is there must be of these settings
    t0 = time.time()
    try:
        executor = make_executor(args.workers, args.scheduler)
    except ExecutorError as exc:
        raise SystemExit(str(exc)) from None
    (out / "results").mkdir(parents=True, exist_ok=True)
    (out / "args.json").write_text(json.dumps(vars(args), indent=2))
    from scripts.evaluate import run_job as job_fn      # by module name: workers cannot import __main__
    with executor as ex:
        model = share_file(ex, model_file) if any(j[2].startswith("lpac") for j in todo) else None
        todo = [(a, e, c, mu, tables, model if c.startswith("lpac") else None) for a, e, c, mu in todo]
        run_writing(ex, job_fn, todo, lambda job, result: write_result(*keys[job[1:4]], result), "episodes")
    wall = time.time() - t0
    ran = len(todo)
    from world_sim.config import load_config
    dt_s = load_config(args.config).dynamics.dt_s      # the plot's time axis follows the config
    if args.formulation == "fair":
        res = load(out, envs, controllers, None)
        rows, final = fair_table(res, controllers)
        table = write_table(rows, out / "table.md", out / "table.csv")
        plot_curves(res, controllers, dt_s, out)
        print(table)
        head = {f"{c}_ratio": f"{r['ratio_to_clairvoyant_mean']:.3f}" for c, r in zip(controllers, rows)
                if "ratio_to_clairvoyant_mean" in r}
        if "lpac" in controllers and "ccvt" in controllers:
            rel = final["lpac"] / final["ccvt"]
            head |= {"lpac_over_ccvt": f"{rel.mean():.3f}", "lpac_beats_ccvt_pct": f"{100 * (rel < 1).mean():.1f}",
                     "lpac_over_ccvt_ratio_of_means": f"{final['lpac'].mean() / final['ccvt'].mean():.3f}"}
        if "lpac" in controllers and "lpac_delayed" in controllers:       # what the delayed GNN costs
            head["lpac_delayed_over_lpac"] = f"{(final['lpac_delayed'] / final['lpac']).mean():.3f}"
    else:
        rows = [r for mu in mus for r in constrained_rows(load(out, envs, controllers, mu), controllers, mu)]
        table = write_table(rows, out / "table.md", out / "table.csv")
        plot_constrained(rows, controllers, out)
        print(table)
        head = {f"{c}_infeasible_fields_pct": f"{np.mean([r['infeasible_fields_pct'] for r in rows if r['controller'] == c]):.1f}"
                for c in controllers}
    secs = [float(np.load(job_path(out, e, c, mu))["seconds"]) for mu in mus for e in envs for c in controllers]
    print(f"wall {wall:.0f} s for {ran} new episodes ({len(jobs) - ran} resumed); "
          f"mean episode {np.mean(secs):.1f} s on one core")
    print(" ".join([f"envs={args.envs}", f"formulation={args.formulation}"] + [f"{k}={v}" for k, v in head.items()]
                   + [f"wall_s={wall:.0f}"]))


if __name__ == "__main__":
    main()
