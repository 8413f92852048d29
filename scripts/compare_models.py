"""Compare LPAC models environment by environment, from evaluate.py's fair result folders.

Each RUN is ``label=ROOT``; ROOT holds one evaluate.py ``--out`` folder per setting (``n32/``,
``n64/``, ...).  The first run is the reference.  For every setting that all runs hold, the folders
must have evaluated the same environments (envs, seed, robots, fields, steps): a model's final max
cost is then compared with the reference's on the same environment.

Per setting and run it prints LPAC / C-CVT (mean of per-environment ratios, as evaluate.py's
``lpac_over_ccvt``; ratio of means in brackets), and against the reference the paired ratio of means
of LPAC's final max cost and in how many environments the run is lower.  OUT/compare.csv holds every
environment's values and OUT/compare.png shows them (bars: the means; dots: the environments).

    python scripts/compare_models.py shipped=runs/tune/shipped wide64=runs/tune/wide64 --out runs/tune/compare
"""
from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from scripts.evaluate import job_path

SAME_ENVIRONMENTS = ("envs", "seed", "robots", "fields", "steps")


def build_parser():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", metavar="LABEL=ROOT", help="the first is the reference")
    ap.add_argument("--settings", default="", help="comma-separated setting folders (default: all that every run has)")
    ap.add_argument("--controller", default="lpac", help="the compared controller's result name")
    ap.add_argument("--baseline", default="ccvt", help="the controller each run is normalised by")
    ap.add_argument("--out", required=True)
    return ap


def parse_runs(specs: list[str]) -> dict[str, Path]:
    runs = {}
    for spec in specs:
        label, sep, root = spec.partition("=")
        if not sep or not label or not root:
            raise SystemExit(f"run {spec!r}: expected LABEL=ROOT")
        if label in runs:
            raise SystemExit(f"run label {label!r} is given twice")
        if not Path(root).is_dir():
            raise SystemExit(f"run {label!r}: {root} is not a folder")
        runs[label] = Path(root)
    if len(runs) < 2:
        raise SystemExit("give at least two runs: the reference and one to compare with it")
    return runs


def common_settings(runs: dict[str, Path], asked: str) -> list[str]:
    held = [{p.parent.name for p in root.glob("*/args.json")} for root in runs.values()]
    if asked:
        settings = [s for s in asked.split(",") if s]
        missing = {label: [s for s in settings if s not in h] for label, h in zip(runs, held)}
        missing = {k: v for k, v in missing.items() if v}
        if missing:
            raise SystemExit(f"--settings: missing evaluate.py folders {missing}")
        return settings
    common = set.intersection(*held)
    if not common:
        raise SystemExit("the runs share no setting folder (ROOT/<setting>/args.json)")
    return sorted(common)


def read_args(folder: Path) -> dict:
    try:
        args = json.loads((folder / "args.json").read_text())
    except (OSError, ValueError) as exc:
        raise SystemExit(f"{folder / 'args.json'}: not readable ({exc})") from None
    if args.get("formulation") != "fair":
        raise SystemExit(f"{folder}: formulation {args.get('formulation')!r}; only fair runs are compared")
    return args


def final_max_costs(folder: Path, envs: int, controller: str) -> np.ndarray:
    values = []
    for e in range(envs):
        path = job_path(folder, e, controller, None)
        try:
            with np.load(path) as z:
                costs = np.asarray(z["costs"], dtype=float)
        except (OSError, ValueError, KeyError) as exc:
            raise SystemExit(f"{path}: missing or unreadable ({exc}); finish that evaluate.py run first") from None
        if costs.ndim != 2 or costs.shape[0] == 0 or not np.isfinite(costs[-1]).all():
            raise SystemExit(f"{path}: costs of shape {costs.shape} with a non-finite or empty final step")
        values.append(costs[-1].max())
    return np.array(values)


def compare_setting(runs: dict[str, Path], setting: str, controller: str, baseline: str) -> dict:
    """{label: (its final max costs, the baseline's)} for one setting, after checking the environments."""
    folders = {label: root / setting for label, root in runs.items()}
    args = {label: read_args(f) for label, f in folders.items()}
    ref_label = next(iter(runs))
    for label, a in args.items():
        differ = [f"{k}: {a.get(k)!r} against {args[ref_label].get(k)!r}" for k in SAME_ENVIRONMENTS
                  if a.get(k) != args[ref_label].get(k)]
        if differ:
            raise SystemExit(f"{setting}: {label} evaluated other environments than {ref_label} ({'; '.join(differ)})")
    envs = int(args[ref_label]["envs"])
    out = {}
    for label, folder in folders.items():
        out[label] = (final_max_costs(folder, envs, controller), final_max_costs(folder, envs, baseline))
    return out


def summary_rows(results: dict[str, dict]) -> list[dict]:
    rows = []
    for setting, per_run in results.items():
        ref_final = next(iter(per_run.values()))[0]
        for i, (label, (final, base)) in enumerate(per_run.items()):
            rel = final / base
            row = {"setting": setting, "model": label, "envs": len(final), "over_baseline": rel.mean(),
                   "over_baseline_ratio_of_means": final.mean() / base.mean(),
                   "beats_baseline_pct": 100 * (rel < 1).mean()}
            if i:
                row |= {"paired_over_reference": final.sum() / ref_final.sum(),
                        "lower_than_reference": int((final < ref_final).sum())}
            rows.append(row)
    return rows


def markdown(rows: list[dict], baseline: str) -> str:
    lines = [f"| setting | model | envs | LPAC / {baseline} (ratio of means) | beats {baseline} | "
             "paired: over the reference, ratio of means | lower than the reference in |", "|---" * 7 + "|"]
    for r in rows:
        paired = (f"{r['paired_over_reference']:.3f} | {r['lower_than_reference']} / {r['envs']}"
                  if "paired_over_reference" in r else "reference | ")
        lines.append(f"| {r['setting']} | {r['model']} | {r['envs']} | {r['over_baseline']:.3f} "
                     f"({r['over_baseline_ratio_of_means']:.3f}) | {r['beats_baseline_pct']:.0f}% | {paired} |")
    return "\n".join(lines)


def write_csv(results: dict[str, dict], path: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["setting", "model", "env", "final_max_cost", "final_max_cost_over_baseline"])
        for setting, per_run in results.items():
            for label, (final, base) in per_run.items():
                for e, (c, r) in enumerate(zip(final, final / base)):
                    w.writerow([setting, label, e, f"{c:.6g}", f"{r:.6g}"])


def plot(results: dict[str, dict], baseline: str, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    labels = list(next(iter(results.values())))
    width = 0.8 / len(labels)
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(results) * len(labels) / 2, 4.2))
    rng = np.random.default_rng(0)           # dot jitter only
    for j, label in enumerate(labels):
        x0 = np.arange(len(results)) + (j - (len(labels) - 1) / 2) * width
        rels = [np.divide(*per_run[label]) for per_run in results.values()]     # final / baseline's, per env
        ax.bar(x0, [rel.mean() for rel in rels], width * 0.9, label=label, alpha=0.6)
        for x, rel in zip(x0, rels):
            ax.plot(x + rng.uniform(-width / 4, width / 4, len(rel)), rel, "k.", ms=3)
    ax.axhline(1.0, color="grey", lw=0.8)
    ax.set_xticks(np.arange(len(results)), list(results))
    ax.set_ylabel(f"final max cost / {baseline}'s, per environment")
    ax.legend()
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main():
    args = build_parser().parse_args()
    runs = parse_runs(args.runs)
    settings = common_settings(runs, args.settings)
    results = {s: compare_setting(runs, s, args.controller, args.baseline) for s in settings}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = summary_rows(results)
    write_csv(results, out / "compare.csv")
    plot(results, args.baseline, out / "compare.png")
    table = markdown(rows, args.baseline)
    (out / "compare.md").write_text(table + "\n")
    print(table)
    print(" ".join(f"{r['setting']}_{r['model']}_paired={r['paired_over_reference']:.3f}"
                   for r in rows if "paired_over_reference" in r))


if __name__ == "__main__":
    main()
