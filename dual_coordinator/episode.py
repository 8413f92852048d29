"""In-process episode: world, sensing, a controller and the primal-dual coordinator, no ROS.

It lives in dual_coordinator because it is the primal-dual outer loop run in one process and needs
both packages: world_sim (which every node depends on) and the dual's algorithm.

This is the reference loop that the ROS stack reproduces in lockstep mode:
  state 0: robots sense, the world scores J(0) and fixes J_ref = mean_m J_m(0);
  step t = 0 .. S-1: the controller acts under lambda(t); the world integrates; robots sense;
  the world scores J(t+1); the dual sees J(t+1) and, every T steps, updates lambda.
Advance, sensing, scoring and J_ref are ``stepper.WorldStepper`` (world_sim's too), the lambda
timing is ``dual_coordinator.coordinator.DualFeed`` (the coordinator node's too).  With
``robots.position_noise_std_m`` > 0 the robots' maps and view use noisy position estimates
(``world_sim.position_noise``); the world keeps the true positions.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from world_sim.position_noise import PositionEstimate, registered
from world_sim.scenario import EpisodeSetup  # noqa: F401 - callers take both from here
from world_sim.sensing import ObservationMaps
from world_sim.stepper import WorldStepper
from world_sim.world import SwarmView, comm_adjacency

from .coordinator import DualFeed
from .dual import DualState


@dataclass
class StepRecord:
    step: int
    costs: np.ndarray          # (M,) normalised J_m / J_ref
    lam: np.ndarray            # (M,) field weights lambda(t) that hold from this step on
    positions_m: np.ndarray    # (N, 2)

    @property
    def max_cost(self) -> float:
        return float(self.costs.max())


@dataclass
class Episode:
    setup: EpisodeSetup
    controller: Callable            # f(view, cfg) -> velocities (N, 2); attribute .needs optional
    formulation: str | None = None
    records: list = field(default_factory=list)

    def __post_init__(self):
        cfg = self.cfg = self.setup.cfg
        self.world = self.setup.world
        m = self.world.fields.shape[0]
        self.stepper = WorldStepper.from_setup(self.setup)       # scores state 0 and fixes J_ref
        needs = getattr(self.controller, "needs", {"robot_maps", "team_maps"})
        pad = cfg.sensing.local_map_px // 2
        n = len(self.positions)
        self.robot_maps = [ObservationMaps(m, cfg.world.size_px, pad) for _ in range(n)] \
            if "robot_maps" in needs else []
        self.team_maps = ObservationMaps(m, cfg.world.size_px, pad) if "team_maps" in needs else None
        self.dual = DualState(cfg, m, self.setup.thresholds, self.formulation)
        self.feed = DualFeed(self.dual)
        self.cost_ref = self.stepper.cost_ref
        seed = cfg.episode.seed if self.setup.seed is None else self.setup.seed
        self.noise = PositionEstimate(cfg, seed)
        self.believed = self.noise.estimate(self.positions)     # what the robots think (the truth when exact)
        self._sensed_px = None          # pixel each robot last sensed from (and believed it was on)
        self._sense()
        self._raw_costs = self.stepper.raw_costs_0
        self.records.append(StepRecord(0, self.stepper.normalised(self._raw_costs), self.dual.field_weights(),
                                       self.positions.copy()))

    @property
    def positions(self) -> np.ndarray:
        return self.stepper.positions

    @positions.setter
    def positions(self, value: np.ndarray) -> None:      # benchmarks place the robots directly
        self.stepper.positions = value

    @property
    def step_index(self) -> int:
        return self.stepper.step

    def _sense(self):
        """Every robot senses and integrates (the maps the controller needs).  A robot still on the
        pixel it sensed last reads the same window of the same static fields, which its maps and
        the team's already hold: integrating it again changes nothing, so it is skipped."""
        if not self.robot_maps and self.team_maps is None:
            return
        pixels = self.stepper.pixels()
        believed_px = pixels if self.noise.exact else self.noise.pixels(self.believed)
        key = pixels if self.noise.exact else np.hstack([pixels, believed_px])
        last = self._sensed_px
        fresh = np.ones(len(pixels), bool) if last is None else (key != last).any(axis=1)
        for i in np.flatnonzero(fresh):
            obs = registered(self.stepper.observe(pixels[i]), pixels[i], believed_px[i])
            if self.robot_maps:
                self.robot_maps[i].integrate(obs)
            if self.team_maps is not None:
                self.team_maps.integrate(obs)
        self._sensed_px = key

    def view(self) -> SwarmView:
        st = self.stepper
        adjacency = comm_adjacency(st.positions, self.cfg.comm.comm_radius_m)    # radio range: true positions
        if self.noise.exact:
            return SwarmView(st.positions, self.dual.field_weights(), adjacency, self.robot_maps, self.team_maps,
                             st.intervals, st.masses, st.centroids)
        # The cells and centroids of the believed positions (the clairvoyant knows the fields, not the truth).
        intervals, masses, centroids = st.cells_at(self.believed)
        return SwarmView(self.believed, self.dual.field_weights(), adjacency, self.robot_maps, self.team_maps,
                         intervals, masses, centroids)

    def step(self) -> StepRecord:
        self.stepper.advance(self.controller(self.view(), self.cfg))
        self.believed = self.noise.estimate(self.positions)
        self._sense()
        self._raw_costs = self.stepper.score()
        costs = self.stepper.normalised(self._raw_costs)
        self.feed.offer(self.step_index, costs)
        rec = StepRecord(self.step_index, costs, self.dual.field_weights(), self.positions.copy())
        self.records.append(rec)
        return rec

    def run(self, num_steps: int | None = None, on_step: Callable[[StepRecord], None] | None = None):
        if on_step:
            on_step(self.records[0])
        for _ in range(self.cfg.episode.num_steps if num_steps is None else num_steps):
            rec = self.step()
            if on_step:
                on_step(rec)
        return self.records
