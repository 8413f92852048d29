"""How well an LPAC checkpoint imitates the clairvoyant CVT over the episode, on its own rollouts.

The policy drives 4-field fair episodes of phi_lambda under the running dual, as in a DAgger round
(the expert takes a step with --expert-prob).  Every step, each robot's action is scored against the
clairvoyant's label: speeds, the cosine between them, and where the label's goal lies -- how far
away, outside the robot's local crop, or closer than one pixel of the CNN's input (where the
downsampled map cannot show which way it is).  Every UNSEEN_EVERY steps it also measures where the
label's information lies: how much of the true mass of each robot's Voronoi cell no one in reach
has seen.  One CSV row per environment and step, written as each environment finishes; a per-bucket
table, OUT/imitation_fit.png, and key=value last line.

    python scripts/imitation_fit.py --envs 4 --out runs/imitation_fit
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # one BLAS thread per worker process

import argparse
import csv
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from robot_node.imitation import ExpertLabelledDriver, LabelledStep  # noqa: E402
from robot_node.perception import goal_within_pixel, neighbour_pixels  # noqa: E402
from world_sim.sensing import position_to_pixel  # noqa: E402
from scripts.generate_dataset import make_env_config  # noqa: E402  (the same episodes as a DAgger round)
from dual_coordinator.episode import Episode, EpisodeSetup  # noqa: E402

# Degree, the dual's concentration and the neighbour grid, where 64 robots or 8 fields may leave the
# states the policy was trained on (issue 19's diagnosis).  The last two: how well the robot's own
# information points to the label's goal -- the cosine between the way to the goal of its own map
# and neighbours (the D-CVT goal) and the way to the label's, for goals within / beyond one pixel.
# Where the label's information lies (``unseen_cell_mass``), every UNSEEN_EVERY steps (NaN between):
# a pass over every pixel of the world per robot and hop count.
INFORMATION_COLUMNS = ["cell_mass_unseen_own", "cell_mass_unseen_hop1", "cell_mass_unseen_hop2",
                       "cell_mass_unseen_team", "crop_seen_zero_frac"]
UNSEEN_EVERY = 10
COLUMNS = ["env", "step", "expert_drives", "expert_speed_mps", "policy_speed_mps", "cosine", "error_mps",
           "goal_dist_mean_m", "goal_dist_median_m", "outside_crop_frac", "within_cnn_pixel_frac",
           "cosine_goal_within_pixel", "cosine_goal_beyond_pixel", "degree_mean", "degree_p90", "lambda_max",
           "neighbour_shared_pixel_frac", "own_goal_cosine_within_pixel", "own_goal_cosine_beyond_pixel",
           *INFORMATION_COLUMNS]


def build_parser():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None, help="LPAC checkpoint (default: the shipped model)")
    ap.add_argument("--config", default=None)
    ap.add_argument("--envs", type=int, default=4)
    ap.add_argument("--seed", type=int, default=5000, help="env e uses seed + e (neither eval nor training seeds)")
    ap.add_argument("--robots", type=int, default=32)
    ap.add_argument("--fields", type=int, default=4)
    ap.add_argument("--gaussians", type=int, default=8, help="per field")
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--expert-prob", type=float, default=0.25)
    ap.add_argument("--bucket-steps", type=int, default=100)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", default="runs/imitation_fit")
    return ap


def check_args(args):
    for name in ("envs", "robots", "fields", "gaussians", "steps", "bucket_steps", "workers"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if not 0.0 <= args.expert_prob < 1.0:
        raise SystemExit(f"--expert-prob must be in [0, 1) (the policy must drive), got {args.expert_prob}")


def _nanmean(values: np.ndarray) -> float:
    """The mean of the finite values; NaN, without numpy's warning, where there are none (no robot
    qualifies, or a bucket without a step of the information columns)."""
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else float("nan")


def cosines(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cosine of two (N, 2) arrays; NaN where either row is (nearly) zero."""
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    out = np.full(len(a), np.nan)
    ok = (na > 1e-9) & (nb > 1e-9)
    out[ok] = np.sum(a * b, 1)[ok] / (na * nb)[ok]
    return out


def step_row(env: int, s: LabelledStep, half_crop_m: float, cnn_pixel_m: float, comm_radius_m: float,
             nbr_px: int, own_goals_m: np.ndarray | None = None) -> list:
    """``own_goals_m``: each robot's goal from its own map and neighbours (the two last columns; NaN
    without)."""
    e, p = s.expert_velocity, s.policy_velocity
    se, sp = np.linalg.norm(e, axis=1), np.linalg.norm(p, axis=1)
    offset = s.expert_goals_m - s.view.positions_m
    dist = np.linalg.norm(offset, axis=1)
    cos = cosines(e, p)
    own = cosines(own_goals_m - s.view.positions_m, offset) if own_goals_m is not None else np.full(len(e), np.nan)

    near = goal_within_pixel(offset, cnn_pixel_m)
    degree = s.view.adjacency.sum(axis=1)
    return [env, s.step, int(s.expert_drives), se.mean(), sp.mean(), _nanmean(cos),
            np.linalg.norm(p - e, axis=1).mean(),
            dist.mean(), np.median(dist), np.mean(np.abs(offset).max(1) > half_crop_m), np.mean(near),
            _nanmean(cos[near]), _nanmean(cos[~near]), degree.mean(), np.percentile(degree, 90),
            float(np.max(s.view.field_weights)), shared_pixel_frac(s.view, comm_radius_m, nbr_px),
            _nanmean(own[near]), _nanmean(own[~near])]


def pixel_owners(intervals) -> np.ndarray:
    """(rows, cols) robot index of every pixel, from the exact Voronoi row intervals (rows, N) each."""
    lo, hi = intervals
    row, robot = np.nonzero(hi >= lo)
    order = np.lexsort((lo[row, robot], row))               # row-major, left to right within a row
    counts = (hi - lo + 1)[row, robot][order]
    per_row = np.bincount(row[order], weights=counts, minlength=lo.shape[0])
    if not (per_row == per_row[0]).all():
        raise ValueError("Voronoi intervals that do not tile the rows")
    return np.repeat(robot[order], counts).reshape(lo.shape[0], -1)


def unseen_cell_mass(view, phi_true: np.ndarray, resolution_m_per_px: float, local_map_px: int) -> list[float]:
    """Where the label's information lies.  The label is the centroid of the robot's Voronoi cell on
    the true phi_lambda (``phi_true``, (rows, cols)); returns the share of that cell's true mass on
    pixels that the robot has not seen itself; that neither it nor its in-range neighbours have seen
    (what one-hop messages could carry); the same within two hops; that no robot has seen (what no
    controller that reads the robots' maps can know).  Means over the robots whose cell has mass.
    Last, the share of the robot's local crop (inside the world) that it has seen with zero phi_lambda
    on its own map: such pixels read like unseen ones in the CNN's importance channel."""
    n = len(view.positions_m)
    owner = pixel_owners(view.intervals).ravel()
    by_robot = np.argsort(owner, kind="stable")
    bounds = np.searchsorted(owner[by_robot], np.arange(n + 1))
    phi = np.asarray(phi_true, np.float64).ravel()
    seen = np.stack([m.seen.ravel() for m in view.robot_maps])           # (N, pixels)
    hop1 = view.adjacency.astype(bool) | np.eye(n, dtype=bool)
    hop2 = (hop1.astype(np.int64) @ hop1.astype(np.int64)) > 0
    shares = []
    for i in range(n):
        cell = by_robot[bounds[i]:bounds[i + 1]]
        phi_cell, seen_cell = phi[cell], seen[:, cell]                    # every robot's view of cell i
        mass = phi_cell.sum()
        if not mass > 0:
            continue
        unseen = [~seen_cell[i], ~seen_cell[hop1[i]].any(axis=0), ~seen_cell[hop2[i]].any(axis=0),
                  ~seen_cell.any(axis=0)]
        shares.append(np.array([phi_cell[u].sum() for u in unseen]) / mass)
    size = view.robot_maps[0].seen.shape[0]
    pixels = position_to_pixel(view.positions_m, resolution_m_per_px, size)
    half = local_map_px // 2
    seen_zero = []
    for i, (c, r) in enumerate(pixels):
        rows, cols = slice(max(r - half, 0), min(r + half, size)), slice(max(c - half, 0), min(c + half, size))
        own = view.robot_maps[i].weighted(view.field_weights, rows, cols)
        seen_zero.append(float(((own == 0) & view.robot_maps[i].seen[rows, cols]).mean()))
    mean_shares = np.mean(shares, axis=0).tolist() if shares else [float("nan")] * 4
    return mean_shares + [float(np.mean(seen_zero))]


def shared_pixel_frac(view, comm_radius_m: float, out_px: int) -> float:
    """Share of neighbour deposits on the perception's neighbour grid that land on a pixel holding
    another neighbour too (their offsets add there, so the CNN cannot tell them apart)."""
    shared = total = 0
    for i in range(len(view.positions_m)):
        d, idx = neighbour_pixels(view.positions_m[view.adjacency[i]] - view.positions_m[i], comm_radius_m, out_px)
        if len(d) == 0:
            continue
        _, inverse, counts = np.unique(idx[:, 1] * out_px + idx[:, 0], return_inverse=True, return_counts=True)
        shared += int((counts[inverse] > 1).sum())
        total += len(d)
    return shared / total if total else float("nan")


def run_env(job) -> list:
    args, env = job
    import torch
    torch.set_num_threads(1)
    from robot_node.lpac import LpacPolicy
    from robot_node.controllers import decentralized_goals
    from robot_node.model_files import resolve_model
    from robot_node.perception import cnn_pixel_m
    cfg = make_env_config(args)
    policy = LpacPolicy.load(resolve_model(args.model), cfg)
    m_per_px = cfg.world.resolution_m_per_px
    half_crop_m = cfg.sensing.local_map_px / 2 * m_per_px
    pixel_m = cnn_pixel_m(cfg)
    rows = []
    setup = EpisodeSetup.make(cfg, seed=args.seed + env)

    def observe(s: LabelledStep):
        info = [float("nan")] * len(INFORMATION_COLUMNS)
        if s.step % UNSEEN_EVERY == 0:
            phi = np.tensordot(s.view.field_weights, setup.world.fields, 1)
            info = unseen_cell_mass(s.view, phi, m_per_px, cfg.sensing.local_map_px)
        rows.append(step_row(env, s, half_crop_m, pixel_m, cfg.comm.comm_radius_m, cfg.sensing.cnn_map_px,
                             decentralized_goals(s.view, cfg)) + info)

    driver = ExpertLabelledDriver(policy, args.expert_prob, np.random.default_rng(args.seed + env), observe,
                                  score_policy=True)
    Episode(setup, driver).run(args.steps)
    return rows


def bucket_table(rows: np.ndarray, bucket: int, steps: int) -> list[dict]:
    col = {c: i for i, c in enumerate(COLUMNS)}
    table = []
    for lo in range(0, steps, bucket):
        r = rows[(rows[:, col["step"]] >= lo) & (rows[:, col["step"]] < lo + bucket)]
        table.append({"steps": f"{lo}-{min(lo + bucket, steps) - 1}",
                      **{c: _nanmean(r[:, col[c]]) for c in COLUMNS[3:]}})
    return table


def plot(table: list[dict], out: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    x = np.arange(len(table))
    fig, (a, b, d) = plt.subplots(1, 3, figsize=(16, 4))
    a.plot(x, [t["expert_speed_mps"] for t in table], "o-", label="|expert| (m/s)")
    a.plot(x, [t["policy_speed_mps"] for t in table], "o-", label="|policy| (m/s)")
    a.plot(x, [t["cosine"] for t in table], "o-", label="cosine(policy, expert)")
    a.plot(x, [t["cosine_goal_within_pixel"] for t in table], "^:", label="cosine, goal within 1 CNN pixel")
    a.plot(x, [t["cosine_goal_beyond_pixel"] for t in table], "v:", label="cosine, goal beyond")
    a.set_ylim(0, 1.05)
    a.set_title("policy vs label")
    b.plot(x, [t["goal_dist_median_m"] for t in table], "o-", label="median goal distance (m)")
    b.set_yscale("log")
    c = b.twinx()
    c.plot(x, [100 * t["within_cnn_pixel_frac"] for t in table], "s--", color="C3", label="goal within 1 CNN pixel (%)")
    c.set_ylim(0, 100)
    b.set_title("where the label's goal is")
    for key, label in (("own", "by the robot"), ("hop1", "by it and its neighbours"),
                       ("hop2", "within two hops"), ("team", "by any robot")):
        d.plot(x, [100 * t[f"cell_mass_unseen_{key}"] for t in table], "o-", label=label)
    d.set_ylim(0, 100)
    d.set_title("true mass of the robot's cell not seen (%)")
    d.legend(loc="upper right")
    for ax in (a, b, d):
        ax.set_xticks(x, [t["steps"] for t in table], rotation=30)
        ax.set_xlabel("episode steps")
    a.legend(loc="lower left")
    b.legend(loc="upper right")
    c.legend(loc="center right")
    fig.tight_layout()
    fig.savefig(out / "imitation_fit.png", dpi=120)
    plt.close(fig)


def main():
    from tqdm import tqdm
    args = build_parser().parse_args()
    check_args(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(args, e) for e in range(args.envs)]
    rows = []
    with open(out / "imitation_fit.csv", "w", newline="") as f, get_context("spawn").Pool(args.workers) as pool:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        for env_rows in tqdm(pool.imap_unordered(run_env, jobs), total=len(jobs), desc="envs"):
            writer.writerows([[f"{v:.6g}" if isinstance(v, float) else v for v in r] for r in env_rows])
            f.flush()
            rows += env_rows
    r = np.array(rows, float)
    table = bucket_table(r, args.bucket_steps, args.steps)
    print("| steps | " + " | ".join(COLUMNS[3:]) + " |")
    for t in table:
        print(f"| {t['steps']} | " + " | ".join(f"{t[c]:.3f}" for c in COLUMNS[3:]) + " |")
    plot(table, out)
    first, last = table[0], table[-1]
    print(f"envs={args.envs} cos_first={first['cosine']:.3f} cos_last={last['cosine']:.3f} "
          f"cos_last_within_pixel={last['cosine_goal_within_pixel']:.3f} "
          f"cos_last_beyond_pixel={last['cosine_goal_beyond_pixel']:.3f} "
          f"policy_speed_last={last['policy_speed_mps']:.3f} expert_speed_last={last['expert_speed_mps']:.3f} "
          f"goal_median_m_last={last['goal_dist_median_m']:.2f} "
          f"within_cnn_pixel_pct_last={100 * last['within_cnn_pixel_frac']:.1f} "
          f"outside_crop_pct={100 * np.mean(r[:, COLUMNS.index('outside_crop_frac')]):.2f} "
          f"own_goal_cos_last_within_pixel={last['own_goal_cosine_within_pixel']:.3f} "
          f"cell_mass_unseen_own_last={last['cell_mass_unseen_own']:.3f} "
          f"cell_mass_unseen_hop1_last={last['cell_mass_unseen_hop1']:.3f} "
          f"cell_mass_unseen_team_last={last['cell_mass_unseen_team']:.3f}")


if __name__ == "__main__":
    main()
