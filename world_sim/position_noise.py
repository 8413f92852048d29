"""Noisy position estimates for the in-process episode (issue 18, experiment 7; beyond the paper).

A robot believes it is at p_hat = clip(p + N(0, sigma^2 I)), sigma = ``robots.position_noise_std_m``,
drawn afresh at every state.  Everything the robots and their maps take from their positions uses
p_hat; the world (dynamics, sensing, scoring) uses the true p:

- maps: the window read at the true pixel is filed at the believed pixel (``registered``);
- the view: positions, Voronoi cells, centroids and the neighbours' positions are the believed ones;
- the communication graph stays the true one (radio range is physical, not estimated).

With sigma = 0 nothing is drawn and every call returns its input: today's episode bit for bit.
"""
from __future__ import annotations

import numpy as np

from .config import Config, ConfigError
from .sensing import Observation, position_to_pixel

# The noise's own random stream of the episode seed: the scenario's draws (fields, starts,
# thresholds) stay what they were, and every controller of an environment sees the same errors.
NOISE_STREAM = 0x706F736E            # "posn"


class PositionEstimate:
    """The positions the robots believe they are at, one draw per state of the episode."""

    def __init__(self, cfg: Config, seed: int):
        self.std_m = cfg.robots.position_noise_std_m
        self.size_m = cfg.world.size_m
        self.res_m_per_px, self.size_px = cfg.world.resolution_m_per_px, cfg.world.size_px
        self.rng = np.random.default_rng([int(seed), NOISE_STREAM]) if self.std_m > 0 else None

    @property
    def exact(self) -> bool:
        return self.rng is None

    def estimate(self, positions_m: np.ndarray) -> np.ndarray:
        """(N, 2) believed positions; clamped into the world, which the robots know the bounds of."""
        if self.rng is None:
            return positions_m
        noisy = positions_m + self.rng.normal(0.0, self.std_m, np.shape(positions_m))
        return np.clip(noisy, 0.0, self.size_m)

    def pixels(self, believed_m: np.ndarray) -> np.ndarray:
        return position_to_pixel(believed_m, self.res_m_per_px, self.size_px)


def registered(obs: Observation, true_px: np.ndarray, believed_px: np.ndarray) -> Observation:
    """The reading of the window around the true pixel, filed where the robot believes it is."""
    shift = np.asarray(believed_px, np.int64) - np.asarray(true_px, np.int64)
    if not shift.any():
        return obs
    return Observation(obs.origin_col_px + int(shift[0]), obs.origin_row_px + int(shift[1]), obs.values,
                       obs.inside_world)


def refuse_on_ros(cfg: Config) -> None:
    """The ROS stack has no position noise of its own (a real robot's driver brings its own error)."""
    if cfg.robots.position_noise_std_m:
        raise ConfigError(f"config key 'robots.position_noise_std_m' ({cfg.robots.position_noise_std_m}) is for "
                          f"the in-process episode only; on the ROS stack use the stand-in driver's "
                          f"--standin-noise-m or a real driver")
