"""The bag recorder node: every topic of the run, raw, into a rosbag2 with MCAP storage (OUT/bag/).

    python -m world_sim.bag_node --config OUT/config.toml --ros-args --params-file OUT/params/bag.yaml

Wiring only (the decisions are world_sim/bag.py's ``BagCore``): it polls the graph, subscribes raw
(serialized CDR straight into the bag, nothing parsed) to each topic the core names, with the QoS the
core chose, and writes with rosbags (message definitions from rosbags' Jazzy store plus
coverage_interfaces' .msg files, the run's config as ``custom_data``).  /world/tick comes last: its
subscription is what world_sim's start gate waits for.  On SIGTERM it takes what is still in its
readers, closes the bag (metadata.yaml, the MCAP summary) and writes ``bag_summary.json`` (also
rewritten every second): messages and bytes per topic, drops per topic and kind, foreign types and
topics, late topics.  Option: ``run_dir`` (the bag is ``run_dir/bag``).  It alone receives every robot's
observation of a step at once: the loopback profile's 4 MiB socket receive buffer is sized for that.
"""
from __future__ import annotations

import importlib
import time
from pathlib import Path

from world_sim import bag
from world_sim import ros_common as rc
from world_sim.atomic_file import write_json_atomic
from world_sim.config import dump_toml

POLL_READY_S = 0.1        # graph polls until ready (start-up waits on us), then
POLL_S = 1.0              # topics appearing later
SUMMARY_S = 1.0
# Reader history: room for every latched history (the costs: S + 1) and for bursts while the
# executor is busy; a keep-last reader that overflows would lose samples without a trace.
MIN_DEPTH = 1000


def message_class(kind: str):
    """The Python class of 'pkg/msg/Type' (raw subscriptions still need its type support)."""
    pkg, _, name = kind.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def make_node(base):
    from rclpy.event_handler import SubscriptionEventCallbacks
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    class BagNode(Node):
        def __init__(self):
            # bag.NODE_NAME: world_sim's start gate looks for it
            super().__init__("bag_recorder", **rc.node_kwargs(base))
            self.cfg = rc.declare_config(self, base)
            opts = rc.declare_options(self, {"run_dir": ("", "run folder: the bag is run_dir/bag")})
            if not opts["run_dir"]:
                raise ValueError("bag_recorder needs the run_dir parameter (the bag is run_dir/bag)")
            self.out = Path(opts["run_dir"])
            self.store = bag.typestore()
            self.core = bag.BagCore(self.cfg, time.monotonic(), frozenset(self.store.fielddefs))
            self.writer = bag.BagWriter(self.out / bag.BAG_DIR, self.store, {
                bag.CONFIG_KEY: dump_toml(self.cfg), bag.RUN_ID_KEY: str(self.cfg.runtime.run_id),
                bag.FORMAT_KEY: bag.FORMAT})
            self.closed = False
            self.subs: dict = {}
            self.depth = max(MIN_DEPTH, min(self.cfg.episode.num_steps + 2, 100_000))
            self.poll = self.create_timer(POLL_READY_S, rc.guard(self, self._poll), clock=rc.steady_clock())
            self.create_timer(SUMMARY_S, rc.guard(self, self._write_summary), clock=rc.steady_clock())
            self._write_summary()

        # -- the graph ---------------------------------------------------------------------------
        def _poll(self):
            graph = {}
            for topic, _types in self.get_topic_names_and_types():
                graph[topic] = [bag.Endpoint(f"{i.node_namespace.rstrip('/')}/{i.node_name}", i.topic_type,
                                             i.qos_profile.reliability == ReliabilityPolicy.RELIABLE,
                                             i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL,
                                             str(i.topic_type_hash), bytes(i.endpoint_gid).hex())
                                for i in self.get_publishers_info_by_topic(topic)]
            matched = {t: s.get_publisher_count() for t, s in self.subs.items()}
            was_ready = self.core.ready
            for sub in self.core.on_graph(graph, matched, time.monotonic()):
                self._subscribe(sub)
            if self.core.ready and not was_ready:
                self.get_logger().info(f"subscribed to {len(self.subs)} topics, every publisher matched, after "
                                       f"{self.core.ready_s:.2f} s: world_sim may start")
                self.destroy_timer(self.poll)
                self.poll = self.create_timer(POLL_S, rc.guard(self, self._poll), clock=rc.steady_clock())

        def _subscribe(self, s: bag.Subscribe):
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.depth,
                             reliability=ReliabilityPolicy.RELIABLE if s.reliable else ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if s.transient_local
                             else DurabilityPolicy.VOLATILE)
            events = SubscriptionEventCallbacks(
                message_lost=rc.guard(self, lambda e, t=s.topic: self.core.dds_event(t, "message_lost",
                                                                                     e.total_count_change)),
                incompatible_qos=rc.guard(self, lambda e, t=s.topic: self.core.dds_event(t, "incompatible_qos",
                                                                                         e.total_count_change)))
            try:
                cls = message_class(s.type)
                self.writer.add(s.topic, s.type, s.offered)
                self.subs[s.topic] = self.create_subscription(cls, s.topic, rc.guard(self, self._on(s.topic)), qos,
                                                              raw=True, event_callbacks=events)
            except Exception as exc:  # noqa: BLE001 - an unusable type or an rcl error is counted, not fatal
                self.core.subscribe_failed(s.topic, f"{type(exc).__name__}: {exc}")
                self.get_logger().warning(f"not recording {s.topic} [{s.type}]: {exc}")
                return
            for e in s.offered:
                self.core.check_hash(s.topic, s.type, e.type_hash, self.store.hash_rihs01(s.type))
            if s.late:
                self.get_logger().warning(f"topic {s.topic} [{s.type}] appeared after start: recording from now")

        # -- messages ----------------------------------------------------------------------------
        def _on(self, topic: str):
            def on_raw(data: bytes):
                self._record(topic, data)
            return on_raw

        def _record(self, topic: str, data: bytes) -> None:
            if not self.core.admit(topic, len(data)):
                return
            try:
                self.writer.write(topic, self.core.stamp(time.time_ns()), data)
            except Exception as exc:  # noqa: BLE001 - disk full, I/O error: stop writing, keep running
                self.core.write_failed(topic)
                self.get_logger().error(f"writing the bag failed ({exc}); nothing more is recorded")
                return
            self.core.wrote(topic, len(data))

        def _drain(self) -> int:
            """Take what the readers still hold (the other nodes are gone, their data acknowledged)."""
            taken = 0
            for topic, sub in self.subs.items():
                while True:
                    with sub.handle:
                        got = sub.handle.take_message(sub.msg_type, True)
                    if got is None:
                        break
                    self._record(topic, got[0])
                    taken += 1
            return taken

        # -- summary and exit --------------------------------------------------------------------
        def summary(self) -> dict:
            mcap = self.writer.mcap_path
            return self.core.summary() | {"path": str(self.writer.path), "closed": self.closed,
                                          "heartbeat_s": time.time(),
                                          "file_bytes": mcap.stat().st_size if mcap.exists() else 0}

        def _write_summary(self):
            write_json_atomic(self.out / "bag_summary.json", self.summary())

        def close(self):
            """run_node calls this on SIGTERM: drain, close the bag, the final summary."""
            taken = 0
            try:
                taken = self._drain()
            finally:
                try:
                    self.writer.close()
                    self.closed = True
                except Exception as exc:  # noqa: BLE001 - keep what the file holds; say so
                    self.get_logger().error(f"closing the bag failed: {exc}")
                    self.writer.abort()
            self._write_summary()
            self.get_logger().info(f"bag closed: {self.core.summary()['messages']} messages ({taken} taken at exit), "
                                   f"{self.core.summary()['dropped_total']} dropped")

    return BagNode()


main = rc.node_main(make_node, __doc__)


def entry() -> None:
    """Console entry point: the node, then ``os._exit`` (ros_common.exit_process), as under ``python -m``."""
    rc.exit_process(main())


if __name__ == "__main__":
    entry()
