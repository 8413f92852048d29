"""One episode's scenario from one seed: the fields, the robots' starts and the constraint thresholds.

world_sim draws it (and announces the thresholds in WorldInfo), the in-process episode and the
stand-in driver draw the same one from the same seed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import Config
from .world import World, initial_positions


def sample_thresholds(rng: np.random.Generator, num: int, mu: float, std: float) -> np.ndarray:
    """alpha_m ~ N(mu, std) in normalised cost units (paper, Constrained Coverage)."""
    return rng.normal(mu, std, size=num)


@dataclass
class EpisodeSetup:
    """Everything that makes two controllers' runs comparable: same fields, starts and thresholds."""
    cfg: Config
    world: World
    start_m: np.ndarray
    thresholds: np.ndarray | None = None
    seed: int | None = None            # the seed it was drawn from (seeds the position noise's own stream)

    @classmethod
    def make(cls, cfg: Config, seed: int | None = None, formulation: str | None = None) -> "EpisodeSetup":
        seed = cfg.episode.seed if seed is None else seed
        rng = np.random.default_rng(seed)
        world = World.generate(cfg, int(rng.integers(2**63)))
        start = initial_positions(cfg, rng)
        thresholds = None
        if (formulation or cfg.dual.formulation) == "constrained":
            n = cfg.fields.num_fields - (1 if cfg.dual.objective_field else 0)
            thresholds = sample_thresholds(rng, n, cfg.dual.constraint_mu, cfg.dual.constraint_std)
        return cls(cfg, world, start, thresholds, seed)
