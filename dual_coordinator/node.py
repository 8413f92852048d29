"""dual_coordinator: the ROS 2 node that runs the primal-dual re-weighting (``dual.DualState``).

It takes /world/info (the episode's thresholds alpha_m for constrained coverage) and
/coverage/costs (normalised J_m / J_ref per step), feeds the costs of steps 1, 2, ... to
``DualState.observe`` in order, and publishes /coverage/dual_weights (DualWeights, reliable and
transient-local, so late joiners get the latest): update 0 (uniform lambda) at start, then update k
after the costs of step kT, with valid_from_step = kT.  ``lambdas`` are the weights of every field in
phi_lambda (``DualState.field_weights()``: with an objective field, field 0 has weight 1), ``slack``
the dual slack of the update.

With --state-file it writes every update it publishes (lambda, index, valid-from step, slack) to that
JSON file, atomically.  A coordinator restarted with the same file resumes from the last update it
published instead of uniform lambda: it re-publishes that update and observes the costs of the later
steps (world_sim keeps the whole cost history on its transient-local topic), so the following updates
are those of an uninterrupted run.

    python -m dual_coordinator.node --config run/config.toml --state-file run/dual_state.json
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
from rclpy.node import Node

from coverage_interfaces.msg import CoverageCosts, DualWeights, WorldInfo
from world_sim import ros_common as rc
from world_sim.config import Config, load_config

from .dual import DualState


class DualCoordinatorNode(Node):
    def __init__(self, cfg: Config, state_file: Path | None = None):
        super().__init__("dual_coordinator")
        self.cfg = cfg
        self.state_file = state_file
        self.resume_from = None
        if state_file is not None and state_file.exists():
            try:
                self.resume_from = json.loads(state_file.read_text())
                int(self.resume_from["update_index"]), int(self.resume_from["valid_from_step"])
            except (ValueError, KeyError, TypeError) as exc:
                raise ValueError(f"dual state file '{state_file}' is unreadable: {exc}") from exc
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
        if self.resume_from is None:
            self._publish(0, 0)
        else:
            r = self.resume_from
            self.dual.resume(np.asarray(r["lambda"]), int(r["update_index"]), np.asarray(r["slack"]))
            self.last_step = int(r["valid_from_step"])
            for step in [s for s in self.pending if s <= self.last_step]:
                del self.pending[step]
            self.get_logger().warning(f"restarted: resuming from update {r['update_index']} (valid from step "
                                      f"{self.last_step}), lambda={np.round(self.dual.lam, 4).tolist()}")
            self._publish(self.last_step, self.dual.updates)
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
        if self.state_file is not None:
            state = {"update_index": update_index, "valid_from_step": valid_from, "lambda": d.lam.tolist(),
                     "slack": d.slack.tolist(), "formulation": self.formulation}
            tmp = self.state_file.with_suffix(".tmp")
            tmp.write_text(json.dumps(state))
            os.replace(tmp, self.state_file)          # atomic: a kill never leaves half a file
        self.get_logger().info(f"update {update_index} valid from step {valid_from}: lambda={np.round(d.lam, 4).tolist()}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True, help="resolved TOML config of the run")
    ap.add_argument("--state-file", default=None, help="JSON file of the last published update (resume on restart)")
    args, ros_args = ap.parse_known_args(argv)
    cfg = load_config(args.config)
    state = Path(args.state_file) if args.state_file else None
    return rc.run_node(lambda: DualCoordinatorNode(cfg, state), ros_args)


if __name__ == "__main__":
    rc.exit_process(main())
