"""Benchmark: exact coverage geometry (cost + centroids, all fields in one pass) vs brute force.

Baseline, in the same run: label every pixel centre with a kd-tree nearest-robot query, then
masses, first moments and costs per field with np.bincount.  Both are checked to agree.
Last line: speedup=<baseline/ours> ms_per_call=<ours>.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time

import numpy as np
from scipy.spatial import cKDTree

from world_sim.config import Config  # noqa: E402
from world_sim.fields import generate_fields  # noqa: E402
from world_sim.geometry import CoverageGeometry  # noqa: E402


def brute_force(fields, positions, res):
    m, rows, cols = fields.shape
    u, r = np.meshgrid((np.arange(cols) + 0.5) * res, (np.arange(rows) + 0.5) * res)
    q = np.column_stack([u.ravel(), r.ravel()])
    dist, label = cKDTree(positions).query(q)
    n = len(positions)
    area = res * res
    mass = np.stack([np.bincount(label, f.ravel() * area, n) for f in fields])
    mx = np.stack([np.bincount(label, f.ravel() * area * q[:, 0], n) for f in fields])
    my = np.stack([np.bincount(label, f.ravel() * area * q[:, 1], n) for f in fields])
    cost = (fields.reshape(m, -1) * area * dist ** 2).sum(axis=1)
    return cost, mass, np.stack([mx / mass, my / mass], axis=-1)


def timed(fn, repeats):
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--robots", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--layouts", type=int, default=5, help="random robot layouts to average over")
    args = ap.parse_args()
    cfg = Config()
    rng = np.random.default_rng(0)
    fields = generate_fields(cfg, rng)
    geo = CoverageGeometry(fields, cfg.world.resolution_m_per_px)
    ours, base = [], []
    for _ in range(args.layouts):
        p = rng.uniform(0, cfg.world.size_m, (args.robots, 2))
        c1, m1, g1 = geo.evaluate(p)
        c2, m2, g2 = brute_force(fields, p, cfg.world.resolution_m_per_px)
        # Exact up to float rounding (kd-tree ties are measure-zero for random positions).
        np.testing.assert_allclose(c1, c2, rtol=1e-9)
        np.testing.assert_allclose(m1, m2, rtol=1e-9, atol=1e-15)
        ours.append(timed(lambda: geo.evaluate(p), args.repeats))
        base.append(timed(lambda: brute_force(fields, p, cfg.world.resolution_m_per_px), 3))
    ms, base_ms = 1e3 * np.mean(ours), 1e3 * np.mean(base)
    print(f"world {cfg.world.size_px}^2 px, {args.robots} robots, {fields.shape[0]} fields, {args.layouts} layouts")
    print(f"exact interval geometry : {ms:8.2f} ms/call (median of {args.repeats})")
    print(f"kd-tree + bincount      : {base_ms:8.2f} ms/call")
    print(f"speedup={base_ms / ms:.1f} ms_per_call={ms:.2f}")


if __name__ == "__main__":
    main()
