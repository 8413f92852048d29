"""Primal-dual re-weighting of the fields (paper, Sec. III-A, Algorithm 1).

Costs enter in normalised units: J_m / J_ref with J_ref = mean_m J_m(t = 0), one scalar per
environment.  A common scalar keeps the fair problem's argmax and the ratios between fields, and
makes the step size eta mean the same thing whatever the world size, robot count or units.

Timing: the dual variables used for the action at step t are lambda(t).  Update k (k = 1, 2, ...)
averages the costs J(t) of the states t = (k-1)T + 1 .. kT and holds from step kT on.
"""
from __future__ import annotations

import numpy as np

from world_sim.config import Config


def project_simplex(v: np.ndarray) -> np.ndarray:
    """Euclidean projection onto {x >= 0, sum x = 1} (Duchi et al. 2008, sorting method)."""
    v = np.asarray(v, dtype=np.float64)
    if v.ndim != 1 or len(v) == 0 or not np.isfinite(v).all():
        raise ValueError(f"cannot project {v!r} onto the simplex: need a finite 1-D vector")
    u = np.sort(v)[::-1]
    css = np.cumsum(u) - 1.0
    k = np.arange(1, len(v) + 1)
    rho = np.nonzero(u - css / k > 0)[0][-1]
    theta = css[rho] / (rho + 1.0)
    return np.maximum(v - theta, 0.0)


def fair_update(lam: np.ndarray, slack: np.ndarray, step_size: float) -> np.ndarray:
    """FMCP: lambda <- P_simplex(lambda + eta s), s_m = mean J_m over the period."""
    return project_simplex(np.asarray(lam) + step_size * np.asarray(slack))


def constrained_update(lam: np.ndarray, slack: np.ndarray, step_size: float) -> np.ndarray:
    """CMCP: lambda <- [lambda + eta s]_+, s_m = mean J_m - alpha_m; no projection."""
    return np.maximum(np.asarray(lam) + step_size * np.asarray(slack), 0.0)


class DualState:
    """The dual variables of one episode and the period bookkeeping around them.

    ``field_weights`` gives the weight of every field in phi_lambda: lambda for fair coverage; for
    constrained coverage with an objective field, field 0 has weight 1 and lambda covers fields 1..M-1.
    """

    def __init__(self, cfg: Config, num_fields: int, thresholds: np.ndarray | None = None,
                 formulation: str | None = None, lam: np.ndarray | None = None):
        self.cfg = cfg
        self.formulation = formulation or cfg.dual.formulation
        if self.formulation not in ("fair", "constrained"):
            raise ValueError(f"dual formulation must be 'fair' or 'constrained', got {self.formulation!r}")
        self.num_fields = num_fields
        self.objective = self.formulation == "constrained" and cfg.dual.objective_field
        n_dual = num_fields - 1 if self.objective else num_fields
        if n_dual < 1:
            raise ValueError(f"{num_fields} field(s) leave no constraint field")
        if self.formulation == "constrained":
            if thresholds is None or len(thresholds) != n_dual:
                raise ValueError(f"constrained coverage needs {n_dual} thresholds alpha, got {thresholds!r}")
            self.thresholds = np.asarray(thresholds, dtype=np.float64)
        else:
            self.thresholds = None
        self.lam = np.full(n_dual, 1.0 / n_dual) if lam is None else np.asarray(lam, np.float64).copy()
        if self.lam.shape != (n_dual,) or not np.isfinite(self.lam).all() or (self.lam < 0).any():
            raise ValueError(f"initial lambda must be {n_dual} finite non-negative values, got {lam!r}")
        self.period = cfg.dual.period_steps
        self.slack = np.zeros(n_dual)
        self.updates = 0
        self._sum = np.zeros(n_dual)
        self._count = 0

    def resume(self, lam: np.ndarray, updates: int, slack: np.ndarray) -> None:
        """Continue from a published update (a restarted coordinator): its lambda, index and slack; the
        next window starts empty, as it did right after that update."""
        lam, slack = np.asarray(lam, np.float64), np.asarray(slack, np.float64)
        if lam.shape != self.lam.shape or not np.isfinite(lam).all() or (lam < 0).any():
            raise ValueError(f"resumed lambda must be {self.lam.size} finite non-negative values, got {lam.tolist()!r}")
        if slack.shape != self.slack.shape or not isinstance(updates, int) or updates < 0:
            raise ValueError(f"resumed update {updates!r} with slack {slack.tolist()!r} does not fit "
                             f"{self.slack.size} dual variables")
        self.lam, self.slack, self.updates = lam.copy(), slack.copy(), updates
        self._sum[:] = 0.0
        self._count = 0

    def field_weights(self) -> np.ndarray:
        return np.concatenate([[1.0], self.lam]) if self.objective else self.lam.copy()

    def observe(self, step: int, normalised_costs: np.ndarray) -> bool:
        """Add the costs of the state at ``step`` (>= 1); update lambda at the period's end.

        Returns True when lambda changed; the new lambda holds from ``step`` on.
        """
        costs = np.asarray(normalised_costs, dtype=np.float64)
        if costs.shape != (self.num_fields,) or not np.isfinite(costs).all():
            raise ValueError(f"costs must be {self.num_fields} finite values, got {costs!r}")
        self._sum += costs[1:] if self.objective else costs
        self._count += 1
        if step % self.period:
            return False
        mean = self._sum / self._count
        if self.formulation == "fair":
            self.slack = mean
            self.lam = fair_update(self.lam, self.slack, self.cfg.dual.step_size_fair)
        else:
            self.slack = mean - self.thresholds
            self.lam = constrained_update(self.lam, self.slack, self.cfg.dual.step_size_constrained)
        self._sum[:] = 0.0
        self._count = 0
        self.updates += 1
        return True
