"""What the sweep measures, and how (docs/experiments.md, "Measures").

An episode's costs are J_m(t) / J_ref, shape (S + 1, M), states t = 0..S (J_ref = mean_m J_m(0)).

- final max cost:        max_m J_m(S)
- time-averaged max cost: mean over t = 1..S of max_m J_m(t) (state 0 is the same for every
  controller of an environment: the shared starts)
- LPAC / C-CVT as a ratio of averages, mean_e a_e / mean_e b_e (what the paper's table gives: the
  ratio of its two "Average Max Objective" columns), and as a mean of per-environment ratios,
  mean_e (a_e / b_e) (what scripts/evaluate.py prints as lpac_over_ccvt);
- a 95% interval for each: the percentile bootstrap over environments, pairs (a_e, b_e) resampled
  together, BOOTSTRAP_RESAMPLES draws from a fixed seed (the same numbers on every run).
"""
from __future__ import annotations

import numpy as np

BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0              # fixed: a table is a function of its results alone
CI_PERCENT = 95.0


def final_max(costs: np.ndarray) -> float:
    return float(np.max(costs[-1]))


def time_avg_max(costs: np.ndarray) -> float:
    return float(np.max(costs[1:], axis=1).mean()) if len(costs) > 1 else float(np.max(costs[0]))


def max_curve(costs: np.ndarray) -> np.ndarray:
    """(S + 1,) the max cost at every state."""
    return np.max(costs, axis=1)


def _bootstrap_indices(n: int, resamples: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, n, size=(resamples, n))


def _interval(samples: np.ndarray) -> tuple[float, float]:
    tail = (100.0 - CI_PERCENT) / 2
    lo, hi = np.percentile(samples, [tail, 100.0 - tail])
    return float(lo), float(hi)


def paired_ratio(a: np.ndarray, b: np.ndarray, resamples: int = BOOTSTRAP_RESAMPLES,
                 seed: int = BOOTSTRAP_SEED) -> dict:
    """a / b over paired environments (a[e], b[e] from the same environment e), both ways, with intervals."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired_ratio needs two equal 1-D arrays, got {a.shape} and {b.shape}")
    n = len(a)
    if n == 0:
        return {"envs": 0}
    per_env = a / b
    out = {"envs": n, "ratio_of_averages": a.mean() / b.mean(), "mean_of_ratios": per_env.mean(),
           "a_better": int((a < b).sum()), "b_better": int((b < a).sum())}
    idx = _bootstrap_indices(n, resamples, seed)
    out["ratio_of_averages_lo"], out["ratio_of_averages_hi"] = _interval(a[idx].mean(1) / b[idx].mean(1))
    out["mean_of_ratios_lo"], out["mean_of_ratios_hi"] = _interval(per_env[idx].mean(1))
    return out


def mean_interval(x: np.ndarray, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED):
    """(mean, lo, hi): the mean over environments and its percentile-bootstrap interval."""
    x = np.asarray(x, np.float64)
    if len(x) == 0:
        return float("nan"), float("nan"), float("nan")
    return (float(x.mean()),) + _interval(x[_bootstrap_indices(len(x), resamples, seed)].mean(1))


def ratio_of_averages_curve(a_curves: np.ndarray, b_curves: np.ndarray) -> np.ndarray:
    """(S + 1,) mean_e a_e(t) / mean_e b_e(t): the paper's LPAC / C-CVT curves, one ratio per step."""
    return np.mean(a_curves, axis=0) / np.mean(b_curves, axis=0)
