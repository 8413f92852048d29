"""Controllers by name, for the in-process runner, the evaluator and the robot node."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from world_sim.config import Config
from .controllers import CONTROLLERS, CvtController, SwarmView
from .model_files import DEFAULT_VARIANT, MODEL_VARIANTS, resolve_model
from .perception import MapChannelCache, swarm_inputs

# *_staged: the same network computed robot by robot, as the nodes compute it: slower than the batched
# forward, and equal to a lockstep stack run bit for bit (scripts/swarm/exact.py checks runs against it)
CONTROLLER_NAMES = CONTROLLERS + ("lpac", "lpac_delayed", "lpac_staged", "lpac_delayed_staged")
DEFAULT_MODEL = MODEL_VARIANTS[DEFAULT_VARIANT].path


class LpacController:
    """LPAC on phi_lambda: each robot's own perception, the GNN on the communication graph."""
    needs = {"robot_maps"}

    def __init__(self, cfg: Config, model_path: str | Path | None = None, may_differ: tuple = (),
                 staged: bool = False):
        from .lpac import LpacPolicy, retain_freed_memory
        self.policy = LpacPolicy.load(resolve_model(model_path), cfg, may_differ)
        retain_freed_memory()       # the swarm's activations are reused step after step
        self.map_cache = MapChannelCache()
        self.staged = staged        # robot by robot, as the nodes (bit for bit); else the batched network

    def inputs(self, view: SwarmView, cfg: Config) -> np.ndarray:
        return swarm_inputs(view.robot_maps, view.positions_m, view.adjacency, view.field_weights, cfg,
                            self.map_cache)

    def __call__(self, view: SwarmView, cfg: Config) -> np.ndarray:
        act = self.policy.act_staged if self.staged else self.policy.act_batched
        return act(self.inputs(view, cfg), view.adjacency)


class DelayedLpacController(LpacController):
    """LPAC with the delayed graph filter: each robot uses its neighbours' hop values of the previous
    step (one packet per step, what robot_node runs with --gnn delayed).  Holds that state: one
    instance per episode."""

    def __init__(self, cfg: Config, model_path: str | Path | None = None, may_differ: tuple = (),
                 staged: bool = False):
        super().__init__(cfg, model_path, may_differ, staged)
        self.previous = None

    def __call__(self, view: SwarmView, cfg: Config) -> np.ndarray:
        act = self.policy.act_delayed_staged if self.staged else self.policy.act_delayed
        velocity, self.previous = act(self.inputs(view, cfg), view.adjacency, self.previous)
        return velocity


def make_controller(name: str, cfg: Config, model_path: str | Path | None = None, may_differ: tuple = ()):
    """``may_differ``: config keys an LPAC run may set apart from its checkpoint (lpac.GENERALIZATION_KEYS)."""
    if name in ("lpac", "lpac_staged"):
        return LpacController(cfg, model_path, may_differ, staged=name == "lpac_staged")
    if name in ("lpac_delayed", "lpac_delayed_staged"):
        return DelayedLpacController(cfg, model_path, may_differ, staged=name == "lpac_delayed_staged")
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r} (known: {', '.join(CONTROLLER_NAMES)})")
    return CvtController(name)
