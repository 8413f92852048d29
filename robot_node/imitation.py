"""Expert-labelled rollouts for imitation learning (paper, Sec. III-C): DAgger's driver.

Each step the clairvoyant CVT labels the state; the swarm is then driven by the expert, or by an
LPAC policy (with the expert taking over on a step with probability ``expert_prob``).  An observer
sees every step (dataset generation records samples, diagnostics score the policy against the
label).  Pure numpy/torch: no rclpy.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from world_sim.world import SwarmView, goal_velocity
from .controllers import clairvoyant_goals
from .perception import swarm_inputs


@dataclass
class LabelledStep:
    step: int
    view: SwarmView
    expert_goals_m: np.ndarray          # (N, 2) clairvoyant centroids on the true phi_lambda
    expert_velocity: np.ndarray         # (N, 2) the label
    inputs: np.ndarray | None           # (N, C, px, px) what each robot perceives (None if not built)
    policy_velocity: np.ndarray | None  # (N, 2) the policy's action (None if it did not act)
    expert_drives: bool


class ExpertLabelledDriver:
    """Episode controller: labels each state with the clairvoyant, then the expert or the policy acts.

    ``wants_inputs(step)`` says on which steps the observer needs the perception inputs (they are
    always built when a policy is given, since it may act).  The policy acts only on the steps it
    drives, unless ``score_policy`` asks for its action on every step.
    """
    needs = {"robot_maps"}

    def __init__(self, policy, expert_prob: float, rng: np.random.Generator,
                 observe: Callable[[LabelledStep], None], wants_inputs: Callable[[int], bool] = lambda step: False,
                 score_policy: bool = False):
        if not 0.0 <= expert_prob <= 1.0:
            raise ValueError(f"expert_prob must be in [0, 1], got {expert_prob}")
        self.policy, self.expert_prob, self.rng = policy, expert_prob, rng
        self.observe, self.wants_inputs, self.score_policy, self.step = observe, wants_inputs, score_policy, 0

    def __call__(self, view: SwarmView, cfg):
        goals = clairvoyant_goals(view, cfg)
        expert = goal_velocity(view.positions_m, goals, cfg)
        inputs = policy_v = None
        if self.policy is not None or self.wants_inputs(self.step):
            inputs = swarm_inputs(view.robot_maps, view.positions_m, view.adjacency, view.field_weights, cfg)
        expert_drives = self.policy is None or self.rng.random() < self.expert_prob
        if self.policy is not None and (self.score_policy or not expert_drives):
            policy_v = self.policy.act_batched(inputs, view.adjacency, view.positions_m)
        self.observe(LabelledStep(self.step, view, goals, expert, inputs, policy_v, expert_drives))
        self.step += 1
        return expert if expert_drives else policy_v
