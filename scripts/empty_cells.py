"""How often a CVT controller's Voronoi cell is empty, and which empty-cell rule covers better.

A robot whose Voronoi cell has zero mass can stay where it is (``"stay"``) or go to its cell's
geometric centroid (``"geometric_centroid"``, CoverageControl 1.3.1's rule); ``cvt.expert_empty_cell_rule``
picks it for the clairvoyant, ``cvt.empty_cell_rule`` for the baselines, both set to the rule run here.  For each swarm size, this runs fair 4-field episodes of every named
controller under both rules on the same environments and records, per step, the share of robots
whose cell has no mass on the map the controller reads (the true phi_lambda for the clairvoyant,
the team's observations for C-CVT and SFCC, the robot's own window for D-CVT).  ``lpac`` drives
with the shipped policy (whose actions no rule changes) and counts the clairvoyant's labels that
fall on empty cells: what a DAgger round would teach there.

Each (robots, env, controller, rule) episode is written to OUT/results/ as it finishes, so a rerun
resumes.  Then OUT/empty_cells.md / .csv (per setting, controller and rule: final and time-averaged
max cost, the rule's per-environment ratio, empty shares per step band), OUT/empty_cells.png and a
key=value last line.

    python scripts/empty_cells.py --robots 32,64 --envs 20 --out runs/empty_cells
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # one BLAS thread per worker process

import argparse
from pathlib import Path

import numpy as np

from robot_node.model_files import sha256_file  # noqa: E402
from scripts.executor import ExecutorError, local_copy, make_executor, run_writing, share_file  # noqa: E402
from scripts.result_key import config_digest, make_key, to_run  # noqa: E402
from world_sim.atomic_file import folder_problem  # noqa: E402
from world_sim.config import ConfigError, load_config  # noqa: E402

RULES = ("stay", "geometric_centroid")
CVT = ("clairvoyant", "ccvt", "dcvt", "sfcc")
BANDS = ((0, 50), (50, 100), (100, 250), (250, 500))
SEED = 30000            # tuning seeds: no training, evaluation or experiment used 30000 and above


def build_parser():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", default="32,64", help="comma-separated swarm sizes")
    ap.add_argument("--fields", type=int, default=4)
    ap.add_argument("--controllers", default="clairvoyant,ccvt,dcvt,sfcc,lpac")
    ap.add_argument("--envs", type=int, default=20)
    ap.add_argument("--lpac-envs", type=int, default=4, help="environments of the lpac label count (slow)")
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--seed", type=int, default=SEED, help="env e uses seed + e")
    ap.add_argument("--config", default=None)
    ap.add_argument("--model", default=None, help="LPAC model: a shipped variant or a checkpoint file "
                    "(default: the default variant)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", default="runs/empty_cells")
    return ap


def parse(argv=None):
    args = build_parser().parse_args(argv)
    try:
        args.robots = [int(r) for r in args.robots.split(",")]
    except ValueError:
        raise SystemExit(f"--robots: expected comma-separated integers, got {args.robots!r}") from None
    args.controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    unknown = [c for c in args.controllers if c not in CVT + ("lpac",)]
    if unknown:
        raise SystemExit(f"--controllers: unknown {unknown} (known: {', '.join(CVT + ('lpac',))})")
    for name in ("envs", "steps", "workers", "fields"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.lpac_envs < 0 or min(args.robots) < 1:
        raise SystemExit("--lpac-envs must be >= 0 and --robots >= 1")
    problem = folder_problem(args.out)
    if problem:
        raise SystemExit(f"--out {args.out}: {problem}")
    return args


class Counting:
    """Episode controller that records, each step, which robots' cells are empty for ``counted``."""

    def __init__(self, drive, counted: str, needs: set):
        self.drive, self.counted, self.needs = drive, counted, needs
        self.empty_share: list[float] = []
        self.workspace: dict = {}

    def __call__(self, view, cfg):
        from robot_node.controllers import empty_cells
        self.empty_share.append(float(empty_cells(self.counted, view, cfg, self.workspace).mean()))
        return self.drive(view, cfg)


def job_config(base: dict, robots: int, rule: str):
    from world_sim.config import config_from_dict
    return config_from_dict(base).replace(**{"robots.num_robots": robots, "cvt.empty_cell_rule": rule,
                                            "cvt.expert_empty_cell_rule": rule})


def job_key(base: dict, robots: int, env: int, controller: str, rule: str, model_sha256: str) -> str:
    cfg = job_config(base, robots, rule)
    return make_key(config_sha256=config_digest(cfg), seed=cfg.episode.seed + env, controller=controller,
                    model_sha256=model_sha256 if controller == "lpac" else "")


def run_job(job) -> dict:
    robots, env, controller, rule, base, model = job
    import torch
    torch.set_num_threads(1)
    from dual_coordinator.episode import Episode, EpisodeSetup
    from robot_node.controllers import CvtController
    from robot_node.registry import make_controller
    cfg = job_config(base, robots, rule)
    if controller == "lpac":
        drive = make_controller("lpac", cfg, local_copy(model) if model else None)
        counting = Counting(drive, "clairvoyant", {"robot_maps"})
    else:
        drive = CvtController(controller)
        counting = Counting(drive, controller, drive.needs | ({"team_maps"} if controller == "sfcc" else set()))
    records = Episode(EpisodeSetup.make(cfg, seed=cfg.episode.seed + env), counting).run()
    return dict(max_cost=np.array([r.costs.max() for r in records]), empty_share=np.array(counting.empty_share))


def job_path(out: Path, robots: int, env: int, controller: str, rule: str) -> Path:
    return out / "results" / f"n{robots}_env{env:04d}_{controller}_{rule}.npz"


def jobs_of(args):
    for robots in args.robots:
        for controller in args.controllers:
            envs = args.lpac_envs if controller == "lpac" else args.envs
            for rule in (("stay",) if controller == "lpac" else RULES):
                for env in range(envs):
                    yield robots, env, controller, rule


def load_results(args, out: Path) -> dict:
    """{(robots, controller, rule): [episode of env 0, 1, ...]}, read once, in the order of ``jobs_of``."""
    res: dict = {}
    for robots, env, controller, rule in jobs_of(args):
        res.setdefault((robots, controller, rule), []).append(dict(np.load(job_path(out, robots, env, controller, rule))))
    return res


def summarise(res: dict) -> list[dict]:
    rows = []
    for (robots, controller, rule), episodes in res.items():
        final = np.array([d["max_cost"][-1] for d in episodes])
        mean_t = np.array([d["max_cost"].mean() for d in episodes])
        share = np.stack([d["empty_share"] for d in episodes])          # (envs, S)
        row = {"robots": robots, "controller": controller, "rule": rule, "envs": len(episodes),
               "final_max_cost": float(final.mean()), "time_avg_max_cost": float(mean_t.mean())}
        if rule != "stay":
            stay = res[(robots, controller, "stay")]
            stay_final = np.array([d["max_cost"][-1] for d in stay])
            stay_t = np.array([d["max_cost"].mean() for d in stay])
            row |= {"final_ratio_to_stay": float((final / stay_final).mean()),
                    "time_avg_ratio_to_stay": float((mean_t / stay_t).mean()),
                    "final_better_envs": int((final < stay_final).sum())}
        row["empty_share_all"] = float(share.mean())
        for lo, hi in BANDS:
            if lo < share.shape[1]:
                row[f"empty_share_{lo}_{hi}"] = float(share[:, lo:hi].mean())
        rows.append(row)
    return rows


def write_outputs(args, out: Path, res: dict, rows: list[dict], dt_s: float):
    from scripts.evaluate import write_table
    table = write_table(rows, out / "empty_cells.md", out / "empty_cells.csv")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(args.robots), figsize=(6 * len(args.robots), 4), squeeze=False)
    for ax, robots in zip(axes[0], args.robots):
        for controller in args.controllers:
            episodes = res.get((robots, controller, "stay"))
            if not episodes:
                continue
            share = np.stack([d["empty_share"] for d in episodes])
            label = "lpac (clairvoyant labels)" if controller == "lpac" else controller
            ax.plot(np.arange(share.shape[1]) * dt_s, 100 * share.mean(0), label=f"{label} ({len(episodes)} envs)")
        ax.set(title=f"{robots} robots, {args.fields} fields, fair, rule 'stay'", xlabel="time (s)",
               ylabel="robots with an empty cell (%)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "empty_cells.png", dpi=120)
    plt.close(fig)
    return table


def main(argv=None):
    args = parse(argv)
    try:
        cfg = load_config(args.config, {"fields.num_fields": args.fields, "episode.num_steps": args.steps,
                                        "episode.seed": args.seed, "dual.formulation": "fair"})
    except ConfigError as exc:
        raise SystemExit(f"error: {exc}") from None
    out = Path(args.out)
    base = cfg.to_dict()
    from scripts.evaluate import model_choice
    model_file = model_choice(args.model) if "lpac" in args.controllers else None
    model_sha = sha256_file(model_file) if model_file else ""
    keys = {j: (job_path(out, *j), job_key(base, *j, model_sha)) for j in jobs_of(args)}
    todo = to_run(keys, "--out")          # resume: what is there must have been made by these settings
    (out / "results").mkdir(parents=True, exist_ok=True)
    from scripts.evaluate import write_result
    try:
        with make_executor(args.workers) as ex:
            model = share_file(ex, model_file) if model_file else None
            jobs = [(r, e, c, rule, base, model) for r, e, c, rule in todo]
            run_writing(ex, run_job, jobs, lambda job, result: write_result(*keys[job[:4]], result), "episodes")
    except ExecutorError as exc:
        raise SystemExit(f"error: {exc}") from None
    res = load_results(args, out)
    rows = summarise(res)
    print(write_outputs(args, out, res, rows, cfg.dynamics.dt_s))
    head = {f"{r['controller']}_n{r['robots']}_final_ratio": r["final_ratio_to_stay"] for r in rows
            if "final_ratio_to_stay" in r}
    clair = [r for r in rows if r["controller"] == "clairvoyant" and r["rule"] == "stay"]
    head |= {f"clairvoyant_n{r['robots']}_empty_share": r["empty_share_all"] for r in clair}
    print(" ".join(f"{k}={v:.4f}" for k, v in head.items()))


if __name__ == "__main__":
    main()
