"""The one step of the world, shared by the in-process ``Episode`` and the world_sim node (pure, no ROS).

  advance:  p <- integrate(p, u)  (|u| <= v_max, clamped inside the world)
  sense:    the window each robot sees at its pixel (``sensing.sense``)
  score:    J_m over the live robots (``World.score``); normalised by J_ref
  J_ref:    mean_m J_m(0) over every robot at the start positions, fixed for the episode

Both callers use these methods and nothing else for those four things, so the ROS run and the
in-process run cannot drift apart.  The lambda timing (which costs the dual sees, and from which
step an update holds) is ``dual_coordinator.coordinator.DualFeed``, also shared.
"""
from __future__ import annotations

import numpy as np

from .config import Config
from .geometry import cell_intervals, to_pixel_units
from .sensing import position_to_pixel, sense
from .world import World, integrate


class WorldStepper:
    """Ground-truth positions of one episode and the step operations on them."""

    def __init__(self, cfg: Config, world: World, start_m: np.ndarray):
        self.cfg, self.world = cfg, world
        self.positions = np.array(start_m, np.float64, copy=True)       # (N, 2) m
        self.step = 0
        self.intervals = self.masses = self.centroids = None
        self.raw_costs_0 = self.score()                  # J_m(0), m^2, every robot at its start
        self.cost_ref = float(self.raw_costs_0.mean())   # J_ref = mean_m J_m(0), fixed for the episode

    @classmethod
    def from_setup(cls, setup) -> "WorldStepper":
        """From an ``scenario.EpisodeSetup`` (fields, starts and thresholds of the episode)."""
        return cls(setup.cfg, setup.world, setup.start_m)

    def advance(self, velocity_m_per_s: np.ndarray) -> None:
        """One step of the single integrator; velocities over v_max are clipped by ``integrate``."""
        self.positions = integrate(self.positions, velocity_m_per_s, self.cfg)
        self.step += 1

    def pixels(self) -> np.ndarray:
        """(N, 2) pixel of each robot."""
        return position_to_pixel(self.positions, self.cfg.world.resolution_m_per_px, self.cfg.world.size_px)

    def observe(self, pixel):
        """What a robot on ``pixel`` senses (``sensing.Observation``)."""
        return sense(self.world.fields, pixel, self.cfg.sensing.sensor_window_px)

    def score(self, live: np.ndarray | None = None) -> np.ndarray:
        """Raw J_m in m^2 (M,) over the live robots (all when ``live`` is None or all true).

        With every robot live it also keeps the exact Voronoi intervals, masses and centroids (the
        in-process controllers' view); a dead robot's cell is given to the others (``World.score``)."""
        if live is None or live.all():
            res, size = self.cfg.world.resolution_m_per_px, self.cfg.world.size_px
            self.intervals = cell_intervals(to_pixel_units(self.positions, res), size, size)
            raw, self.masses, self.centroids = self.world.geometry.evaluate(self.positions, self.intervals)
            return raw
        return self.world.score(self.positions, live)[0]

    def cells_at(self, positions_m: np.ndarray):
        """(intervals, masses (M, N), centroids (M, N, 2)) of the Voronoi cells of other positions
        (the robots' estimates under position noise), on the true fields; the episode's state is kept."""
        res, size = self.cfg.world.resolution_m_per_px, self.cfg.world.size_px
        intervals = cell_intervals(to_pixel_units(positions_m, res), size, size)
        _, masses, centroids = self.world.geometry.evaluate(positions_m, intervals)
        return intervals, masses, centroids

    def normalised(self, raw_costs: np.ndarray) -> np.ndarray:
        """J_m / J_ref: the costs the dual, the logs and the robots see."""
        return raw_costs / self.cost_ref
