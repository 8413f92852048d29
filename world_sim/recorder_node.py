"""The recorder node: writes the run's episode files from /coverage/costs and /coverage/dual_weights.

    python -m world_sim.recorder_node --config OUT/config.toml --ros-args --params-file OUT/params/recorder.yaml

Wiring only (the logic is world_sim/recorder.py): every message is validated there, rows go to
episode.csv (RunLog) and episode_exact.jsonl (full float64, with this run's id), and
recorder_summary.json is rewritten atomically with each row and each second (rows written, last step,
heartbeat, rejections, foreign publishers on our topics).  Options: ``run_dir`` and
``launcher_pid``: when the launcher is gone at exit (SIGKILLed: the kernel sent us SIGTERM), the
recorder itself writes the final rows into launch_summary.json, so it never lies.
"""
from __future__ import annotations

import json
import os
import time
from fnmatch import fnmatch
from pathlib import Path

from world_sim import ros_common as rc
from world_sim.atomic_file import write_json_atomic
from world_sim.recorder import BEACON_CELL_TOPICS, EpisodeFiles, RecorderCore, merge_summary

GRAPH_POLL_S = 1.0
TOPICS = (rc.WORLD_INFO, rc.TICK, rc.COSTS, rc.DUAL, rc.BEACON, rc.STATUS)


def make_node(base):
    from rclpy.node import Node
    from coverage_interfaces.msg import CoverageCosts, DualWeights, WorldInfo

    class RecorderNode(Node):
        def __init__(self):
            super().__init__("recorder", **rc.node_kwargs(base))
            self.cfg = rc.declare_config(self, base)
            opts = rc.declare_options(self, {"run_dir": ("", "run folder of the episode files"),
                                             "launcher_pid": (0, "the launcher's PID (0: none)")})
            self.out, self.launcher_pid = Path(opts["run_dir"]), int(opts["launcher_pid"])
            self.core = RecorderCore(self.cfg, self.cfg.runtime.run_id)
            self.files = EpisodeFiles(self.out, self.cfg)
            self.row_mono: list[float] = []           # first, second and last row (CLOCK_MONOTONIC)
            self.last_costs = None
            s, period = self.cfg.episode.num_steps, self.cfg.dual.period_steps
            self.create_subscription(WorldInfo, rc.WORLD_INFO, rc.guard(self, self._on_info), rc.input_qos())
            self.create_subscription(CoverageCosts, rc.COSTS, rc.guard(self, self._on(self.core.on_costs)),
                                     rc.input_qos(min(s + 1, 100_000)))
            self.create_subscription(DualWeights, rc.DUAL, rc.guard(self, self._on(self.core.on_weights)),
                                     rc.input_qos(min(s // period + 2, 100_000)))
            self.create_timer(GRAPH_POLL_S, rc.guard(self, self._poll_graph), clock=rc.steady_clock())
            self._write_summary()

        def _logged(self, rejection):
            if rejection is not None:
                self.get_logger().warning(f"dropped {rejection.kind} input: {rejection.reason}")

        def _on_info(self, msg):
            self._logged(self.core.on_info(msg))
            self._write_rows()

        def _on(self, handler):
            def on_msg(msg):
                self._logged(handler(msg))
                self._write_rows()
            return on_msg

        def _write_rows(self):
            rows = self.files.write(self.core)
            for r in rows:
                self.row_mono = self.row_mono[:2] + [time.monotonic()]
                self.last_costs = r.costs
            if rows:            # the launcher stops us once done: it reads every process's CPU time first
                self._write_summary()

        def _poll_graph(self):
            cells = [t for t, _ in self.get_topic_names_and_types() if fnmatch(t, BEACON_CELL_TOPICS)]
            pubs = {t: [f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in self.get_publishers_info_by_topic(t)]
                    for t in (*TOPICS, *cells)}
            for f in self.core.on_graph(pubs):
                self.get_logger().warning(f"foreign publisher: {f['node']} on {f['topic']} ({f['publishers']} "
                                          f"publishers, {f['expected']} expected; dropped by run id)")
            self._write_summary()

        def summary(self) -> dict:
            return self.core.summary() | {
                "heartbeat_s": time.time(), "row_mono_s": self.row_mono, "done": self.core.done,
                "final_max_cost": None if self.last_costs is None else float(self.last_costs.max())}

        def _write_summary(self):
            write_json_atomic(self.out / "recorder_summary.json", self.summary())

        def close(self):
            self.files.close()
            self._write_summary()
            if self.launcher_pid and launcher_gone(self.launcher_pid):
                merge_orphaned(self.out / "launch_summary.json", self.summary())

    return RecorderNode()


def launcher_gone(pid: int) -> bool:
    """Our launcher has died (not: it is stopping us).  Its death sends us SIGTERM (PR_SET_PDEATHSIG)
    while it may still be our parent, as a zombie: so its state is read too."""
    if os.getppid() != pid:
        return True
    try:
        state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state in ("Z", "X")


def merge_orphaned(path: Path, rec: dict) -> None:
    """The launcher died without its final summary: record what was written, and why it stopped."""
    try:
        summary = json.loads(path.read_text())
    except (OSError, ValueError):
        summary = {}
    summary = merge_summary(summary, rec)
    if summary.get("stop_reason", "running") == "running":
        summary["stop_reason"] = (f"launcher gone (pid {summary.get('launcher_pid', '?')}) after "
                                  f"{rec['rows_written']} rows; the recorder wrote this")
    write_json_atomic(path, summary)


main = rc.node_main(make_node, __doc__)


def entry() -> None:
    """Console entry point: the node, then ``os._exit`` (ros_common.exit_process), as under ``python -m``."""
    rc.exit_process(main())


if __name__ == "__main__":
    entry()
