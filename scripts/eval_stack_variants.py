"""What the field costs on the ROS stack: exact GNN vs 10% packet loss vs the delayed GNN (LPAC, lockstep).

    python scripts/eval_stack_variants.py --robots 8 --steps 150 --seeds 0,1,2 --out runs/stack_variants

Each variant is one `scripts/launch_swarm.py` run per seed (its own launcher process and ROS domain),
on the paper's config with the shipped model:
  exact    the paper's L x K synchronous rounds per step (the reference);
  loss10   the same with 10% of the GNN packets dropped at the sender (seeded); a round waits
           --packet-timeout-s for a packet, then goes on with the links that arrived;
  delayed  the delayed graph filter: one packet per step with every layer's hop values of the previous
           step (what a real-time swarm runs).
Writes OUT/variants.csv (per run: final and mean max cost, steps/s, lost packets), OUT/variants.png
(max cost over time, mean over seeds) and each run's folder.  Last line: key=value headline figures.
"""
from __future__ import annotations

import argparse
import csv
import json
import subprocess
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

from scripts.swarm.spec import LaunchSpec  # noqa: E402

VARIANTS = {
    "exact": {},
    "loss10": {"gnn_loss": 0.1},
    "delayed": {"gnn": "delayed"},
}


def run_one(args, variant: str, seed: int) -> dict:
    out = Path(args.out) / f"{variant}_seed{seed}"
    # --overwrite: a rerun of the evaluation replaces its earlier runs
    spec = LaunchSpec(args.robots, args.steps, "lpac", "fair", str(out), overwrite=True, config=args.config,
                      seed=seed, model=args.model, no_progress=True, packet_timeout_s=args.packet_timeout_s,
                      loss_seed=seed, **VARIANTS[variant])
    cmd = spec.command()
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"{variant} seed {seed} failed ({r.returncode}):\n{r.stderr[-3000:]}")
    rows = [json.loads(x) for x in (out / "episode_exact.jsonl").read_text().splitlines()]
    max_cost = np.array([max(row["costs"]) for row in rows])
    summary = json.loads((out / "launch_summary.json").read_text())
    lost = 0
    for trace in out.glob("robot_*.trace.jsonl"):
        last = [json.loads(x) for x in trace.read_text().splitlines() if x.strip()][-1]
        lost += last.get("dropped", {}).get("injected_loss", 0)
    return {"variant": variant, "seed": seed, "final_max_cost": float(max_cost[-1]),
            "mean_max_cost": float(max_cost.mean()), "steps_per_s": summary["steps_per_s"], "lost_packets": lost,
            "curve": max_cost.tolist()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, default=8)
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--packet-timeout-s", type=float, default=0.1)
    ap.add_argument("--config", default=None)
    ap.add_argument("--model", default=None)
    ap.add_argument("--out", default="runs/stack_variants")
    args = ap.parse_args()
    variants = args.variants.split(",")
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"--variants: unknown {unknown} (known: {', '.join(VARIANTS)})")
    seeds = [int(s) for s in args.seeds.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from tqdm import tqdm
    results = []
    fields = ["variant", "seed", "final_max_cost", "mean_max_cost", "steps_per_s", "lost_packets"]
    with open(out / "variants.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        for seed in seeds:
            for variant in tqdm(variants, desc=f"seed {seed}"):
                res = run_one(args, variant, seed)
                results.append(res)
                w.writerow(res)
                f.flush()                   # results as the runs finish

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4))
    head = {"robots": args.robots, "steps": args.steps, "seeds": len(seeds)}
    for v in variants:
        curves = np.array([r["curve"] for r in results if r["variant"] == v])
        ax.plot(curves.mean(0), label=v)
        final = np.array([r["final_max_cost"] for r in results if r["variant"] == v])
        head[f"{v}_final_max_cost"] = f"{final.mean():.4f}"
        head[f"{v}_steps_per_s"] = f"{np.mean([r['steps_per_s'] for r in results if r['variant'] == v]):.2f}"
    for v in variants:
        if v != "exact" and "exact" in variants:
            ratio = [r["final_max_cost"] / e["final_max_cost"] for r in results if r["variant"] == v
                     for e in results if e["variant"] == "exact" and e["seed"] == r["seed"]]
            head[f"{v}_over_exact"] = f"{np.mean(ratio):.3f}"
    ax.set(xlabel="step", ylabel="max_m J_m / J_ref (mean over seeds)",
           title=f"ROS stack, LPAC, N={args.robots}: exact vs 10% loss vs delayed GNN")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "variants.png", dpi=120)
    print(" ".join(f"{k}={v}" for k, v in head.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
