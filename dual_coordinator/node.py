"""dual_coordinator: the ROS 2 node that runs the primal-dual re-weighting (``dual.DualState``).

It takes /world/info (the episode's thresholds alpha_m for constrained coverage) and
/coverage/costs (normalised J_m / J_ref per step), feeds the costs of steps 1, 2, ... to
``DualState.observe`` in order, and publishes /coverage/dual_weights (DualWeights, reliable and
transient-local, so late joiners get the latest): update 0 (uniform lambda) at start, then update k
after the costs of step kT, with valid_from_step = kT.  ``lambdas`` are the weights of every field in
phi_lambda (``DualState.field_weights()``: with an objective field, field 0 has weight 1), ``slack``
the dual slack of the update.

    python -m dual_coordinator.node --config run/config.toml
"""
from __future__ import annotations

import argparse

import numpy as np
from rclpy.node import Node

from coverage_interfaces.msg import CoverageCosts, DualWeights, WorldInfo
from world_sim import ros_common as rc
from world_sim.config import Config, load_config

from .dual import DualState


class DualCoordinatorNode(Node):
    def __init__(self, cfg: Config):
        super().__init__("dual_coordinator")
        self.cfg = cfg
        self.finished, self.fatal, self.exit_code = False, None, 0
        self.formulation = cfg.dual.formulation
        self.declare_parameter("formulation", self.formulation)
        self.declare_parameter("period_steps", cfg.dual.period_steps)
        self.dual: DualState | None = None
        self.last_step = 0
        self.pending: dict[int, np.ndarray] = {}
        # Every update stays in the history, so a late or slow subscriber (the launcher's log) misses none.
        self.pub = self.create_publisher(DualWeights, rc.DUAL,
                                         rc.qos(cfg.episode.num_steps // cfg.dual.period_steps + 2, latched=True))
        self.create_subscription(WorldInfo, rc.WORLD_INFO, rc.guard(self, self._on_info), rc.qos(1, latched=True))
        self.create_subscription(CoverageCosts, rc.COSTS, rc.guard(self, self._on_costs),
                                 rc.qos(cfg.episode.num_steps + 1, latched=True))

    def _on_info(self, msg: WorldInfo):
        if self.dual is not None:
            return
        if msg.formulation != self.formulation or msg.num_fields != self.cfg.fields.num_fields:
            raise ValueError(f"world_sim runs formulation={msg.formulation!r} with num_fields={msg.num_fields}, "
                             f"this coordinator formulation={self.formulation!r} with "
                             f"num_fields={self.cfg.fields.num_fields}")
        thresholds = np.asarray(msg.thresholds, np.float64) if len(msg.thresholds) else None
        self.dual = DualState(self.cfg, int(msg.num_fields), thresholds, self.formulation)
        self.get_logger().info(f"{self.formulation} coverage, T={self.dual.period}, thresholds="
                               f"{None if thresholds is None else thresholds.round(4).tolist()}")
        self._publish(0, 0)
        self._drain()

    def _on_costs(self, msg: CoverageCosts):
        if msg.step == 0:
            return                           # the dual sees J(t) of the states t >= 1
        if msg.step <= self.last_step:
            return                           # re-delivery (transient-local history)
        self.pending[int(msg.step)] = np.asarray(msg.costs, np.float64)
        self._drain()

    def _drain(self):
        """Observe pending costs strictly in step order (a gap waits for the missing step)."""
        if self.dual is None:
            return
        while self.last_step + 1 in self.pending:
            step = self.last_step + 1
            costs = self.pending.pop(step)
            self.last_step = step
            if self.dual.observe(step, costs):
                self._publish(step, self.dual.updates)

    def _publish(self, valid_from: int, update_index: int):
        d = self.dual
        m = DualWeights(valid_from_step=valid_from, formulation=self.formulation,
                        lambdas=d.field_weights().tolist(), slack=d.slack.tolist(), update_index=update_index)
        m.header.stamp = self.get_clock().now().to_msg()
        self.pub.publish(m)
        self.get_logger().info(f"update {update_index} valid from step {valid_from}: lambda={np.round(d.lam, 4).tolist()}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True, help="resolved TOML config of the run")
    args, ros_args = ap.parse_known_args(argv)
    cfg = load_config(args.config)
    return rc.run_node(lambda: DualCoordinatorNode(cfg), ros_args)


if __name__ == "__main__":
    rc.exit_process(main())
