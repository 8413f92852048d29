"""Which DualWeights update holds at step t: the bus contract of lambda's timing.

The robots, the recorder and the in-process episode read the dual's updates with this one rule, so it
lives in world_sim (the package every node depends on), not in dual_coordinator (which publishes them).
Update k averages the costs of steps (k-1)T + 1 .. kT and holds from step kT on (paper, Algorithm 1).
"""
from __future__ import annotations

import numpy as np


def weights_for_step(updates: dict[int, tuple[int, np.ndarray]], step: int, period_steps: int,
                     lockstep: bool = True):
    """The field weights that hold for the action at ``step``, or None while they are still due.

    ``updates`` maps update_index -> (valid_from_step, weights).  The weights for step t are those
    valid from the latest update step <= t.  In lockstep, update k = floor(t / T) is due at step kT
    and the robot waits for it (None); in real time it takes the latest it has.
    """
    usable = [(vf, k, w) for k, (vf, w) in updates.items() if vf <= step]
    if lockstep:
        due = step // period_steps
        if due not in updates or updates[due][0] > step:
            return None
    if not usable:
        return None
    return max(usable, key=lambda u: (u[0], u[1]))[2]
