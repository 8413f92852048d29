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
from .perception import goal_within_pixel, swarm_inputs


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


# -- diagnostic rollouts: the clairvoyant takes over part of the policy's action ----------------------
TAKEOVER_RULES = ("none", "within_pixel", "beyond_pixel", "expert_speed", "expert_direction")
# By episode phase: the label drives every robot before / from this step (TakeoverDriver).
PHASE_STEP = 100
PHASE_RULES = (f"before_step_{PHASE_STEP}", f"from_step_{PHASE_STEP}")


def takeover_velocity(rule: str, expert_v: np.ndarray, policy_v: np.ndarray, goal_offset_m: np.ndarray,
                      pixel_m: float) -> np.ndarray:
    """The velocities (N, 2) of a rollout in which the label replaces part of the policy's action,
    to measure how much of LPAC's gap each part holds (issue 19):

    none: the policy's; within_pixel / beyond_pixel: the label's for the robots whose label goal is
    closer / not closer than one CNN pixel (``pixel_m``), the policy's for the others; expert_speed:
    the policy's direction at the label's speed; expert_direction: the label's direction at the
    policy's speed.  A robot whose policy (resp. label) velocity is zero keeps the label's (resp. 0).
    """
    if rule not in TAKEOVER_RULES:
        raise ValueError(f"takeover rule must be one of {TAKEOVER_RULES}, got {rule!r}")
    expert_v, policy_v = np.asarray(expert_v, np.float64), np.asarray(policy_v, np.float64)
    if rule == "none":
        return policy_v
    if rule in ("within_pixel", "beyond_pixel"):
        near = goal_within_pixel(goal_offset_m, pixel_m)
        take = near if rule == "within_pixel" else ~near
        return np.where(take[:, None], expert_v, policy_v)
    se, sp = np.linalg.norm(expert_v, axis=1), np.linalg.norm(policy_v, axis=1)
    if rule == "expert_speed":
        out = expert_v.copy()
        moving = sp > 1e-12
        out[moving] = policy_v[moving] * (se[moving] / sp[moving])[:, None]
        return out
    out = np.zeros_like(expert_v)
    moving = se > 1e-12
    out[moving] = expert_v[moving] * (sp[moving] / se[moving])[:, None]
    return out


class _Latest:
    """The newest labelled step an ExpertLabelledDriver observed."""
    step: LabelledStep | None = None

    def __call__(self, s: LabelledStep) -> None:
        self.step = s


class TakeoverDriver:
    """Episode controller: the policy drives, with the clairvoyant's label replacing part of its
    action by ``rule`` (``takeover_velocity``), or all of it before / from step ``PHASE_STEP``
    (``PHASE_RULES``).  A diagnostic: it reads the true field, so it is no controller a robot could run."""
    needs = {"robot_maps"}

    def __init__(self, policy, rule: str, pixel_m: float):
        if rule not in PHASE_RULES:
            takeover_velocity(rule, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)), pixel_m)   # checks it
        self.rule, self.pixel_m = rule, pixel_m
        # A holder, not a bound method of self: a reference cycle would keep each finished episode's
        # driver, and the world its last step holds, until the cyclic GC ran (GBs per worker at 64 robots).
        self._latest = _Latest()
        self._labelled = ExpertLabelledDriver(policy, 0.0, np.random.default_rng(0), self._latest)

    def __call__(self, view: SwarmView, cfg):
        step = self._labelled.step
        self._labelled(view, cfg)
        s = self._latest.step
        if self.rule in PHASE_RULES:
            early = step < PHASE_STEP
            return s.expert_velocity if early == (self.rule == PHASE_RULES[0]) else s.policy_velocity
        return takeover_velocity(self.rule, s.expert_velocity, s.policy_velocity,
                                 s.expert_goals_m - view.positions_m, self.pixel_m)
