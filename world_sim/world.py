"""World model: robot dynamics, the communication graph and per-field coverage scoring."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import Config
from .fields import generate_fields
from .geometry import CoverageGeometry
from .sensing import ObservationMaps


def initial_positions(cfg: Config, rng: np.random.Generator, num_robots: int | None = None) -> np.ndarray:
    """Robots uniform in the world (paper, Environment setup), metres, shape (N, 2)."""
    n = cfg.robots.num_robots if num_robots is None else num_robots
    return rng.uniform(0.0, cfg.world.size_m, size=(n, 2))


def clip_speed(velocity_m_per_s: np.ndarray, max_speed_m_per_s: float) -> np.ndarray:
    """Scale each velocity down to at most v_max, keeping its direction."""
    v = np.asarray(velocity_m_per_s, dtype=np.float64)
    if not np.isfinite(v).all():
        bad = np.argwhere(~np.isfinite(v))[0]
        raise ValueError(f"velocity of robot {bad[0]} is not finite: {v[bad[0]].tolist()}")
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    scale = np.minimum(1.0, max_speed_m_per_s / np.maximum(speed, 1e-300))
    return v * scale


def integrate(positions_m: np.ndarray, velocity_m_per_s: np.ndarray, cfg: Config) -> np.ndarray:
    """Single-integrator step p + dt u with |u| <= v_max, clamped inside the world."""
    v = clip_speed(velocity_m_per_s, cfg.dynamics.max_speed_m_per_s)
    return np.clip(positions_m + cfg.dynamics.dt_s * v, 0.0, cfg.world.size_m)


def goal_velocity(positions_m: np.ndarray, goals_m: np.ndarray, cfg: Config) -> np.ndarray:
    """Velocity that reaches the goal in one step where it can, else v_max towards it."""
    return clip_speed((np.asarray(goals_m) - positions_m) / cfg.dynamics.dt_s, cfg.dynamics.max_speed_m_per_s)


def comm_adjacency(positions_m: np.ndarray, comm_radius_m: float) -> np.ndarray:
    """A[i, j] = 1 when robots i != j are within the communication radius (paper, Sec. II)."""
    p = np.asarray(positions_m, dtype=np.float64)
    d2 = ((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)
    adj = d2 <= comm_radius_m * comm_radius_m
    np.fill_diagonal(adj, False)
    return adj


def weighted_centroids(masses: np.ndarray, centroids_m: np.ndarray, weights: np.ndarray,
                       positions_m: np.ndarray, empty_goals_m: np.ndarray | None = None) -> np.ndarray:
    """Centroid of each cell under phi_w = sum_k w_k phi_k, from the per-map masses and centroids.

    Moments are linear in phi, so no second geometry pass is needed.  A cell of zero weighted mass
    sends its robot to ``empty_goals_m`` (default: where it is).
    """
    w = np.asarray(weights, dtype=np.float64)
    mass = w @ masses                                            # (N,)
    first = np.einsum("k,kn,knd->nd", w, masses, centroids_m)    # (N, 2)
    has = mass > 0
    out = np.array(positions_m if empty_goals_m is None else empty_goals_m, dtype=np.float64, copy=True)
    out[has] = first[has] / mass[has, None]
    return out


class World:
    """Ground truth of one environment: the M fields and the scoring geometry built on them."""

    def __init__(self, cfg: Config, fields: np.ndarray):
        if fields.ndim != 3 or fields.shape[1:] != (cfg.world.size_px,) * 2:
            raise ValueError(f"fields must have shape (M, {cfg.world.size_px}, {cfg.world.size_px}), "
                             f"got {fields.shape}")
        self.cfg = cfg
        self.fields = fields
        self.geometry = CoverageGeometry(fields, cfg.world.resolution_m_per_px)

    @classmethod
    def generate(cls, cfg: Config, seed: int) -> "World":
        return cls(cfg, generate_fields(cfg, np.random.default_rng(seed)))

    def score(self, positions_m: np.ndarray, live: np.ndarray | None = None):
        """(costs J_m in m^2 (M,), masses (M, N), centroids (M, N, 2)) over the live robots.

        Dead robots get zero mass and keep their position as centroid.
        """
        p = np.asarray(positions_m, dtype=np.float64)
        if live is None or live.all():
            return self.geometry.evaluate(p)
        idx = np.flatnonzero(live)
        if len(idx) == 0:
            raise ValueError("no live robot to score")
        cost, mass, cen = self.geometry.evaluate(p[idx])
        full_mass = np.zeros((len(cost), len(p)))
        full_cen = np.broadcast_to(p, (len(cost),) + p.shape).copy()
        full_mass[:, idx], full_cen[:, idx] = mass, cen
        return cost, full_mass, full_cen


@dataclass
class SwarmView:
    """Everything an in-process step knows; each controller takes only its own part of it."""
    positions_m: np.ndarray                 # (N, 2)
    field_weights: np.ndarray               # (M,) weights of phi_lambda
    adjacency: np.ndarray                   # (N, N) bool, communication graph
    robot_maps: list[ObservationMaps]       # each robot's own maps
    team_maps: ObservationMaps              # union of all observations (centralized baselines)
    intervals: tuple                        # exact global Voronoi intervals at positions_m
    true_masses: np.ndarray                 # (M, N) true-field cell masses (clairvoyant only)
    true_centroids_m: np.ndarray            # (M, N, 2)
