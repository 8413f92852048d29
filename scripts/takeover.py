"""Where LPAC's gap to the clairvoyant lies: rollouts in which the label takes over part of the action.

Issue 19's diagnosis.  In each fair environment (seed = --seed + e) the LPAC policy drives, and the
clairvoyant's label replaces part of its action (``robot_node.imitation.takeover_velocity``):

  none              the policy alone (LPAC as evaluated);
  within_pixel      the label for robots whose label goal is within one CNN pixel (8 m), the policy elsewhere;
  beyond_pixel      the label for the other robots, the policy within one pixel;
  expert_speed      the policy's direction at the label's speed;
  expert_direction  the label's direction at the policy's speed;
  before_step_100   the label for every robot over steps 0-99, the policy after;
  from_step_100     the policy over steps 0-99, the label after.

C-CVT and the clairvoyant run on the same environments.  Each rule's final max cost is reported against
C-CVT (mean of per-environment ratios, as evaluate.py's lpac_over_ccvt, and the ratio of means) and
against ``none`` on the same environment: the share of the policy's gap that this part of the action
holds.  The rollouts read the true field, so none of them is a controller a robot could run.  Each
(env, rule) result is written to OUT/results/ as it finishes (keyed like evaluate.py's: a rerun resumes).

    python scripts/takeover.py --envs 8 --robots 32 --seed 33000 --out runs/takeover_n32
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # one BLAS thread per worker process

import argparse
import json
import time
from pathlib import Path

import numpy as np

from robot_node.imitation import PHASE_RULES, TAKEOVER_RULES  # noqa: E402
from robot_node.model_files import sha256_file  # noqa: E402
from scripts.evaluate import (check_model, job_config, job_path, load, model_choice, write_result,  # noqa: E402
                              write_table)
from scripts.executor import local_copy, make_executor, run_writing, share_file  # noqa: E402
from scripts.result_key import config_digest, make_key, to_run  # noqa: E402
from world_sim.config import ConfigError, read_toml  # noqa: E402

BASELINES = ("ccvt", "clairvoyant")
REPORT_STEPS = (100, 200, 300, 400, 500)


def build_parser():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None, help="LPAC variant name or checkpoint (default: the shipped model)")
    ap.add_argument("--config", default=None)
    ap.add_argument("--envs", type=int, default=8)
    ap.add_argument("--seed", type=int, default=33000, help="env e uses seed + e (tuning seeds: no eval or training)")
    ap.add_argument("--robots", type=int, default=32)
    ap.add_argument("--fields", type=int, default=4)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--rules", default=",".join(TAKEOVER_RULES + PHASE_RULES))
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", default="runs/takeover")
    ap.set_defaults(formulation="fair")          # what evaluate.job_config reads
    return ap


def check_args(args) -> list[str]:
    for name in ("envs", "robots", "fields", "steps", "workers"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name} must be >= 1, got {getattr(args, name)}")
    rules = [r for r in args.rules.split(",") if r]
    known = TAKEOVER_RULES + PHASE_RULES
    unknown = [r for r in rules if r not in known]
    if unknown or not rules:
        raise SystemExit(f"--rules: unknown {unknown} (known: {', '.join(known)})")
    if "none" not in rules:
        rules = ["none"] + rules           # every rule is compared with the policy alone
    return rules


def run_job(job) -> dict:
    """One episode on a worker: a baseline controller, or the policy with a takeover rule."""
    args, env, name, tables, model = job
    import torch
    torch.set_num_threads(1)
    from dual_coordinator.episode import Episode, EpisodeSetup
    from robot_node.imitation import TakeoverDriver
    from robot_node.lpac import LpacPolicy
    from robot_node.perception import cnn_pixel_m
    from robot_node.registry import make_controller
    cfg = job_config(args, tables, None)
    setup = EpisodeSetup.make(cfg, seed=args.seed + env)
    if name in BASELINES:
        controller = make_controller(name, cfg)
    else:
        controller = TakeoverDriver(LpacPolicy.load(local_copy(model), cfg), name, cnn_pixel_m(cfg))
    t = time.perf_counter()
    records = Episode(setup, controller).run()
    return dict(costs=np.stack([r.costs for r in records]), lam=np.stack([r.lam for r in records]),
                thresholds=np.array([]), seconds=time.perf_counter() - t, steps=len(records) - 1)


def job_key(args, tables: dict, env: int, name: str, model_sha256: str) -> str:
    return make_key(config_sha256=config_digest(job_config(args, tables, None)), seed=args.seed + env,
                    controller=name if name in BASELINES else f"lpac_takeover_{name}",
                    model_sha256="" if name in BASELINES else model_sha256)


def summary_rows(res: dict, rules: list[str], steps: int) -> list[dict]:
    """Per rule: against C-CVT, the clairvoyant and the policy alone, at the final step and on the way.  A last
    row is the clairvoyant itself (the label driving every robot): the floor the rules are measured against."""
    def at(name, step):
        return np.array([r["costs"][min(step, len(r["costs"]) - 1)].max() for r in res[name]])
    final = {n: at(n, steps) for n in res}
    rows = []
    for rule in rules + ["clairvoyant"]:
        rel = final[rule] / final["ccvt"]
        row = {"rule": rule, "over_ccvt": rel.mean(),
               "over_ccvt_ratio_of_means": final[rule].mean() / final["ccvt"].mean(),
               "beats_ccvt_pct": 100 * float((rel < 1).mean()),
               "over_clairvoyant": float((final[rule] / final["clairvoyant"]).mean()),
               "over_none_ratio_of_means": final[rule].mean() / final["none"].mean(),
               "better_than_none_pct": 100 * float((final[rule] < final["none"]).mean()),
               # the share of the policy's excess over the clairvoyant that this rule removes
               "gap_closed_pct": 100 * float((final["none"] - final[rule]).sum()
                                             / (final["none"] - final["clairvoyant"]).sum())}
        row |= {f"over_ccvt_step{s}": float((at(rule, s) / at("ccvt", s)).mean()) for s in REPORT_STEPS if s <= steps}
        rows.append(row)
    return rows


def plot(res: dict, rules: list[str], out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9.5, 4.5))
    ccvt = np.stack([r["costs"].max(1) for r in res["ccvt"]])
    for rule in rules:
        cost = np.stack([r["costs"].max(1) for r in res[rule]])
        ax.plot((cost / ccvt).mean(0), label=rule)
    floor = np.stack([r["costs"].max(1) for r in res["clairvoyant"]])
    ax.plot((floor / ccvt).mean(0), "k--", lw=1, label="clairvoyant (every robot the label)")
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_xlabel("step")
    ax.set_ylabel("max cost / C-CVT's (mean over envs)")
    ax.set_title("LPAC with the label taking over part of the action")
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5))     # outside: the curves fill the axes
    fig.tight_layout()
    fig.savefig(out / "takeover.png", dpi=120)
    plt.close(fig)


def main():
    args = build_parser().parse_args()
    rules = check_args(args)
    try:
        tables = {} if args.config is None else read_toml(args.config)
    except ConfigError as exc:
        raise SystemExit(str(exc)) from None
    model_file = model_choice(args.model)
    check_model(model_file, tables)
    model_sha = sha256_file(model_file)
    out = Path(args.out)
    names = rules + list(BASELINES)
    jobs = [(e, n) for e in range(args.envs) for n in names]
    try:
        keys = {j: (job_path(out, *j, None), job_key(args, tables, *j, model_sha)) for j in jobs}
    except ConfigError as exc:
        raise SystemExit(str(exc)) from None
    todo = to_run(keys, "--out")
    (out / "results").mkdir(parents=True, exist_ok=True)
    (out / "args.json").write_text(json.dumps(vars(args), indent=2))
    t0 = time.time()
    from scripts.takeover import run_job as job_fn      # by module name: workers cannot import __main__
    with make_executor(args.workers) as ex:
        model = share_file(ex, model_file)
        todo = [(args, e, n, tables, None if n in BASELINES else model) for e, n in todo]
        run_writing(ex, job_fn, todo, lambda job, result: write_result(*keys[job[1:3]], result), "episodes")
    res = load(out, range(args.envs), names, None)
    rows = summary_rows(res, rules, args.steps)
    print(write_table(rows, out / "table.md", out / "table.csv"))
    plot(res, rules, out)
    head = [f"{r['rule']}_over_ccvt={r['over_ccvt']:.3f}" for r in rows]
    print(" ".join([f"envs={args.envs}", f"robots={args.robots}", f"fields={args.fields}"] + head
                   + [f"wall_s={time.time() - t0:.0f}"]))


if __name__ == "__main__":
    main()
