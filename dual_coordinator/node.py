"""dual_coordinator: the ROS 2 node that runs the primal-dual re-weighting (``dual.DualState``).

Thin wiring of ``coordinator.DualCore``.  It takes /world/info (the run id and the episode's
thresholds alpha_m for constrained coverage) and /coverage/costs (normalised J_m / J_ref per step),
both validated (``world_sim.bus_validation``: a bad or foreign message is dropped and counted, never
raised), feeds the costs of steps 1, 2, ... to ``DualState.observe`` in order (``DualFeed``), and
publishes /coverage/dual_weights (DualWeights with the run id, reliable and transient-local, so late
joiners get the latest): update 0 (uniform lambda) at start, then update k after the costs of step
kT, with valid_from_step = kT.  ``lambdas`` are the weights of every field in phi_lambda, ``slack``
the dual slack of the update.

With the option ``state_file`` it writes every update it publishes (lambda, index, valid-from step,
slack) to that JSON file, atomically, and dual_summary.json (rejection counts, last update) beside
it after each update and at exit.  A coordinator restarted with the same file resumes from the last
update it published instead of uniform lambda: it re-publishes that update and observes the costs
of the later steps (world_sim keeps the whole cost history on its transient-local topic), so the
following updates are those of an uninterrupted run.

    python -m dual_coordinator.node [--config run/config.toml] --ros-args --params-file dual.yaml
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from rclpy.node import Node

from coverage_interfaces.msg import CoverageCosts, DualWeights, WorldInfo
from world_sim import ros_common as rc
from world_sim.atomic_file import write_json_atomic

from .coordinator import DualCore, Update, parse_state

# The node's own parameters (besides every config key): {name: (default, description)}.
OPTIONS = {"state_file": ("", "JSON file of the last published update, resumed from on restart ('' = none)")}


class DualCoordinatorNode(Node):
    def __init__(self, base):
        super().__init__("dual_coordinator", **rc.node_kwargs(base))
        cfg = self.cfg = rc.declare_config(self, base)
        opts = rc.declare_options(self, OPTIONS)
        self.state_file = Path(opts["state_file"]) if opts["state_file"] else None
        resume = None
        if self.state_file is not None and self.state_file.exists():
            try:
                resume = parse_state(self.state_file.read_text())
            except ValueError as exc:
                raise ValueError(f"dual state file '{self.state_file}': {exc}") from None
        self.summary_file = self.state_file.with_name("dual_summary.json") if self.state_file else None
        self.finished, self.fatal, self.exit_code = False, None, 0
        self.core = DualCore(cfg, resume)
        # Every update stays in the history, so a late or slow subscriber (the launcher's log) misses none.
        self.pub = self.create_publisher(DualWeights, rc.DUAL,
                                         rc.qos(cfg.episode.num_steps // cfg.dual.period_steps + 2, latched=True))
        self.create_subscription(WorldInfo, rc.WORLD_INFO, rc.guard(self, lambda m: self._carry(self.core.on_info(m))),
                                 rc.input_qos())
        self.create_subscription(CoverageCosts, rc.COSTS, rc.guard(self, lambda m: self._carry(self.core.on_costs(m))),
                                 rc.input_qos(cfg.episode.num_steps + 1))
        self.summary_total = 0
        self.create_timer(1.0, rc.guard(self, self._on_timer), clock=rc.steady_clock())

    def _carry(self, updates: list[Update]) -> None:
        for line in self.core.logs:
            line.emit(self.get_logger())
        self.core.logs.clear()
        for u in updates:
            self._publish(u)
        if updates:
            self.write_summary()

    def _on_timer(self) -> None:
        if self.core.rejections.total() != self.summary_total:      # new rejections: keep the file truthful
            self.write_summary()

    def _publish(self, u: Update) -> None:
        m = DualWeights(run_id=self.core.run_id, valid_from_step=u.valid_from_step,
                        formulation=self.cfg.dual.formulation, lambdas=u.field_weights.tolist(),
                        slack=u.slack.tolist(), update_index=u.index)
        m.header.stamp = self.get_clock().now().to_msg()
        self.pub.publish(m)
        if self.state_file is not None:
            write_json_atomic(self.state_file, self.core.state(u), indent=None)
        self.get_logger().info(f"update {u.index} valid from step {u.valid_from_step}: "
                               f"lambda={np.round(u.lam, 4).tolist()}")

    def write_summary(self) -> None:
        self.summary_total = self.core.rejections.total()
        if self.summary_file is not None:
            write_json_atomic(self.summary_file, self.core.summary())

    def close(self) -> None:
        self.write_summary()


main = rc.node_main(DualCoordinatorNode, __doc__)


def entry() -> None:
    """Console entry point: the node, then ``os._exit`` (ros_common.exit_process), as under ``python -m``."""
    rc.exit_process(main())


if __name__ == "__main__":
    entry()
