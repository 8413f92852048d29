"""The bag recorder's core (pure, no rclpy): what of the run to record, with which QoS, when the
recorder is ready for step 0, what it drops; and the rosbag2 (MCAP) writer over ``rosbags``.

The node (world_sim/bag_node.py) polls the DDS graph and hands it here as ``Endpoint`` lists; the
core answers with ``Subscribe`` decisions.  Like ``ros2 bag record -a``, limited to this run:

- **The run's topics** (``run_topics``: every topic the nodes of docs/ros_stack.md publish, for this
  config's N robots) are subscribed once every publisher of the run on that topic is in the graph,
  with a QoS every one of them matches: reliable unless one is best effort, transient-local when all
  are (so the latched history, /world/info, the first dual update, comes with the match).  A topic
  of ours offered with another type (a forger, a stale build) is listed in ``foreign_types``, not
  recorded: DDS never delivers it to our reader.
- **Other topics published by a node of this run** (e.g. visualisation topics added later) are
  recorded too, as they appear (``late_topics`` after step 0: their messages before the match are
  not in the bag, unless latched).  Topics that no node of this run publishes are not recorded
  (``foreign_topics``), nor /rosout and /parameter_events (the logs are in logs/; the parameter
  events all come at start-up, before any recorder could match).
- **Ready for step 0**: every run topic subscribed and matched to its publishers; only then does the
  recorder subscribe to /world/tick, last, and world_sim, whose start gate (``runtime.record``) waits
  for that subscription of the node ``/bag_recorder``, publishes nothing of step 0 before: so every
  message of the episode reaches the bag.  At the end the launcher stops every other node first (a
  recorded run's node waits until its last messages are acknowledged, ros_common.run_node), then the
  recorder, which takes what is left in its readers and closes the bag.
- **Untrusted bus**: the bytes are recorded as they came (raw CDR, never parsed here), so nothing in
  a message can crash the recorder; a message larger than 4x the run's largest legitimate one is
  dropped (``too_large``), the bag stops growing at ``runtime.record_max_mib`` (``bag_full``), and a
  failed write stops the writing (``write_error``), counted per topic; DDS's own losses
  (``message_lost``) and incompatible offers (``incompatible_qos``) are counted from the reader
  events.

Every message is stamped with its receive time (ns since the epoch), made strictly increasing so
that the bag's time order is the order the recorder received the messages in.  The run's config
(``dump_toml``, with its run id) is the bag's ``custom_data`` ``coverage.config_toml``: the bag alone
rebuilds the run (scripts/replay.py).
"""
from __future__ import annotations

import os
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from .config import Config

CI = "coverage_interfaces/msg/"
TICK = "/world/tick"                  # ros_common's names (that module imports rclpy)
EXCLUDED = ("/rosout", "/parameter_events")
BAG_DIR = "bag"                       # OUT/bag/: metadata.yaml and bag.mcap
NODE_NAME = "bag_recorder"
CONFIG_KEY = "coverage.config_toml"   # custom_data keys
RUN_ID_KEY = "coverage.run_id"
FORMAT_KEY = "coverage.bag_format"
FORMAT = "1"
MAX_LISTED = 64                       # foreign topics / types listed in the summary (the rest counted)
UNKNOWN_NODE = "_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_"   # rmw's name until the node's info arrives


@dataclass(frozen=True)
class TopicSpec:
    type: str                          # pkg/msg/Type
    publishers: dict | None            # {node: count} of this run; None: any one (a real robot's driver)

    def expected(self) -> int:
        return 1 if self.publishers is None else sum(self.publishers.values())


@dataclass(frozen=True)
class Endpoint:
    """A publisher in the DDS graph."""
    node: str                          # /namespace/name ('/world_sim', '/robot_3/robot_node')
    type: str
    reliable: bool
    transient_local: bool
    type_hash: str = ""                # RIHS01_..., '' when unknown
    gid: str = ""                      # the endpoint's GID (hex), '' when unknown


@dataclass(frozen=True)
class Subscribe:
    """Subscribe raw to ``topic`` with this QoS; ``offered``: the run's publishers it was chosen for."""
    topic: str
    type: str
    reliable: bool
    transient_local: bool
    offered: tuple                     # Endpoints
    late: bool                         # after the recorder was ready (step 0 may be out)


def run_topics(cfg: Config) -> dict[str, TopicSpec]:
    """Every topic the run's nodes publish, with its type and publishers (docs/ros_stack.md, "Nodes and topics")."""
    n, rt = cfg.robots.num_robots, cfg.runtime
    world, robots = {"/world_sim": 1}, {f"/robot_{i}/robot_node": 1 for i in range(n)}
    cmd = "geometry_msgs/msg/TwistStamped" if rt.cmd_vel_type == "twist_stamped" else "geometry_msgs/msg/Twist"
    out = {"/clock": TopicSpec("rosgraph_msgs/msg/Clock", world), "/world/info": TopicSpec(CI + "WorldInfo", world),
           TICK: TopicSpec(CI + "StepTick", world), "/coverage/costs": TopicSpec(CI + "CoverageCosts", world),
           "/coverage/dual_weights": TopicSpec(CI + "DualWeights", {"/dual_coordinator": 1}),
           "/swarm/status": TopicSpec(CI + "RobotStatus", robots)}
    if rt.beacon_mode == "all":               # cells: the robots' cell topics appear with their first tick
        out["/swarm/beacon"] = TopicSpec(CI + "Beacon", robots)     # (recorded as they appear, latched)
    for i in range(n):
        me = {f"/robot_{i}/robot_node": 1}
        out[f"/robot_{i}/pose"] = TopicSpec("geometry_msgs/msg/PoseStamped",
                                            None if i in rt.external_robots else world)
        out[f"/robot_{i}/observation"] = TopicSpec(CI + "FieldObservation", world)
        out[f"/robot_{i}/cmd_vel"] = TopicSpec(cmd, me)
        out[f"/robot_{i}/gnn"] = TopicSpec(CI + "GnnPacket", me)
    if rt.viz_rate_hz > 0:                    # world_sim/viz_publisher.py's topics (that module imports rclpy)
        grid = "nav_msgs/msg/OccupancyGrid"
        out["/viz/phi_lambda"] = TopicSpec(grid, world)
        out |= {f"/viz/field_{k}": TopicSpec(grid, world) for k in range(cfg.fields.num_fields)}
        out["/viz/markers"] = TopicSpec("visualization_msgs/msg/MarkerArray", world)
    return out


def run_nodes(cfg: Config) -> set[str]:
    """The nodes of this run (other topics they publish are recorded too)."""
    n = cfg.robots.num_robots
    return ({"/world_sim", "/dual_coordinator", "/recorder"} | {f"/robot_{i}/robot_node" for i in range(n)}
            | {f"/robot_{i}/standin_driver" for i in range(n)})


def largest_message_bytes(cfg: Config) -> int:
    """A bound on the CDR size of the run's largest legitimate message: an observation (M x w x w float32
    and the w x w mask), a delayed GNN packet (K hops of every layer's input), the costs (2N positions),
    a /viz grid (one byte per cell) or the markers (links between all pairs, N outlines and windows)."""
    m, w = cfg.fields.num_fields, cfg.sensing.sensor_window_px
    md = cfg.model
    delayed = max(md.gnn_hops, 1) * (md.cnn_feature_dim + (md.gnn_layers - 1) * md.gnn_hidden_dim)
    exact = max(md.cnn_feature_dim, md.gnn_hidden_dim)
    n = cfg.robots.num_robots
    cells = 0
    if cfg.runtime.viz_rate_hz > 0:
        block = max(1, int(round(cfg.runtime.viz_cell_m / cfg.world.resolution_m_per_px)))
        cells = (-(-cfg.world.size_px // block)) ** 2     # ceil(size / block) cells a side
    return 256 + max(4 * m * w * w + w * w, 4 * max(delayed, exact), 8 * (m + 2 * n) + 2 * n,
                     cells + 512, 48 * n * n + 4096 * n)


def _listed(items: dict, value) -> None:
    if len(items) < MAX_LISTED:
        items.setdefault(value[0], value[1])


def _note_publishers(items: dict, key: str, ends: list[Endpoint]) -> None:
    """Remember each publisher's latest node name under ``key``, by GID: the graph can show a
    publisher before its node's name arrives (UNKNOWN_NODE), and a later poll names it.  Bounded, so
    a flood of forgers cannot grow it."""
    if key not in items and len(items) >= MAX_LISTED:
        return
    seen = items.setdefault(key, {})
    for e in ends:
        ident = e.gid or e.node
        if ident not in seen and len(seen) >= MAX_LISTED:
            continue
        if e.node != UNKNOWN_NODE or ident not in seen:
            seen[ident] = e.node


def _named(items: dict) -> dict:
    return {k: sorted(set(v.values())) for k, v in items.items()}


@dataclass
class BagCore:
    cfg: Config
    now: float                                   # creation time (monotonic s)
    known_types: frozenset = frozenset()         # types the typestore can describe
    topics: dict = field(init=False)
    nodes: set = field(init=False)

    def __post_init__(self):
        self.topics = run_topics(self.cfg)
        self.nodes = run_nodes(self.cfg)
        self.t_created = self.now
        self.max_message_bytes = 4 * largest_message_bytes(self.cfg)
        self.max_bag_bytes = int(self.cfg.runtime.record_max_mib * 2**20)
        self.subscribed: dict[str, Subscribe] = {}
        self.ready_s: float | None = None        # creation to ready (s)
        self.messages: Counter = Counter()       # topic -> messages written
        self.bytes: Counter = Counter()          # topic -> payload bytes written
        self.dropped: Counter = Counter()        # (topic, kind) -> count
        self._foreign_types: dict = {}           # "topic type" -> {publisher GID: node}
        self._foreign_topics: dict = {}          # topic -> {publisher GID: node}
        self.unknown_types: dict = {}            # topic -> type (published by the run, no definition)
        self.hash_mismatch: dict = {}            # "topic type" -> {graph, typestore}
        self.failed: dict = {}                   # topic -> why subscribing failed
        self.writing = True
        self.total_bytes = 0
        self._last_ns = 0

    # -- the graph -----------------------------------------------------------------------------------
    @property
    def ready(self) -> bool:
        return self.ready_s is not None

    @property
    def foreign_types(self) -> dict:
        """"topic type" -> the nodes that publish a topic of this run with another type."""
        return _named(self._foreign_types)

    @property
    def foreign_topics(self) -> dict:
        """topic -> its publishers, for topics no node of this run publishes (one that later turned
        out to be ours, first seen before its node's name, is not listed)."""
        return {t: nodes for t, nodes in _named(self._foreign_topics).items() if t not in self.subscribed}

    def _publishers_present(self, spec: TopicSpec, ends: list[Endpoint]) -> list[Endpoint] | None:
        """The run's publishers of the topic's type, once all expected ones are in the graph."""
        mine = [e for e in ends if e.type == spec.type and (spec.publishers is None or e.node in spec.publishers)]
        if spec.publishers is None:
            return mine or None
        have = Counter(e.node for e in mine)
        return mine if all(have[node] >= k for node, k in spec.publishers.items()) else None

    def on_graph(self, graph: dict[str, list[Endpoint]], matched: dict[str, int], now: float) -> list[Subscribe]:
        """``graph``: topic -> its publishers; ``matched``: publishers matched per subscribed topic.
        Returns the subscriptions to create now (each topic once)."""
        out = []
        for topic in sorted(graph):
            ends = graph[topic]
            if topic in EXCLUDED:
                continue
            spec = self.topics.get(topic)
            if spec is not None:
                for kind in sorted({e.type for e in ends} - {spec.type}):
                    _note_publishers(self._foreign_types, f"{topic} {kind}", [e for e in ends if e.type == kind])
            if topic in self.subscribed or topic in self.failed:
                continue
            if spec is not None:
                if topic == TICK:
                    continue                     # last: it tells world_sim the recorder is ready
                offered = self._publishers_present(spec, ends)
                if offered is not None:
                    out.append(self._subscribe(topic, spec.type, offered))
                continue
            ours = [e for e in ends if e.node in self.nodes]
            if not ours:
                if ends:
                    _note_publishers(self._foreign_topics, topic, ends)
                continue
            kind = sorted({e.type for e in ours})[0]
            if kind not in self.known_types:
                _listed(self.unknown_types, (topic, kind))
                continue
            out.append(self._subscribe(topic, kind, [e for e in ours if e.type == kind]))
        if not self.ready and TICK not in self.subscribed and TICK not in self.failed and self._others_matched(matched):
            offered = self._publishers_present(self.topics[TICK], graph.get(TICK, []))
            if offered is not None:
                out.append(self._subscribe(TICK, self.topics[TICK].type, offered))
        if not self.ready and TICK in self.subscribed and matched.get(TICK, 0) >= 1 and self._others_matched(matched):
            self.ready_s = now - self.t_created
        return out

    def _others_matched(self, matched: dict[str, int]) -> bool:
        return all(t in self.subscribed and matched.get(t, 0) >= s.expected()
                   for t, s in self.topics.items() if t != TICK)

    def _subscribe(self, topic: str, kind: str, offered: list[Endpoint]) -> Subscribe:
        sub = Subscribe(topic, kind, all(e.reliable for e in offered), all(e.transient_local for e in offered),
                        tuple(offered), self.ready)
        self.subscribed[topic] = sub
        return sub

    def subscribe_failed(self, topic: str, why: str) -> None:
        """The node could not create the subscription (no Python class for the type, an rcl error)."""
        self.subscribed.pop(topic, None)
        self.failed[topic] = why

    def check_hash(self, topic: str, kind: str, graph_hash: str, store_hash: str) -> None:
        """The definition the bag embeds must hash as the publishers' type does (RIHS01)."""
        if graph_hash and graph_hash != store_hash:
            _listed(self.hash_mismatch, (f"{topic} {kind}", {"graph": graph_hash, "typestore": store_hash}))

    # -- messages ------------------------------------------------------------------------------------
    def admit(self, topic: str, size_bytes: int) -> bool:
        """Whether to write this message (else it is counted as dropped)."""
        if not self.writing:
            self.dropped[(topic, "write_error")] += 1
            return False
        if size_bytes > self.max_message_bytes:
            self.dropped[(topic, "too_large")] += 1
            return False
        if self.total_bytes + size_bytes > self.max_bag_bytes:
            self.dropped[(topic, "bag_full")] += 1
            return False
        return True

    def wrote(self, topic: str, size_bytes: int) -> None:
        self.messages[topic] += 1
        self.bytes[topic] += size_bytes
        self.total_bytes += size_bytes

    def stamp(self, now_ns: int) -> int:
        """Receive time, strictly increasing: the bag's time order is the order of arrival."""
        self._last_ns = max(now_ns, self._last_ns + 1)
        return self._last_ns

    def write_failed(self, topic: str) -> None:
        """A write raised (disk full, I/O error): counted; nothing more is written."""
        self.dropped[(topic, "write_error")] += 1
        self.writing = False

    def dds_event(self, topic: str, kind: str, count: int) -> None:
        """A reader event: ``message_lost`` (samples DDS lost), ``incompatible_qos`` (an offer we cannot match)."""
        if count > 0:
            self.dropped[(topic, kind)] += count

    def summary(self) -> dict:
        drops = {f"{t}:{k}": c for (t, k), c in sorted(self.dropped.items())}
        return {"run_id": self.cfg.runtime.run_id, "ready": self.ready, "ready_s": self.ready_s,
                "topics": {t: {"type": self.subscribed[t].type if t in self.subscribed else None,
                               "messages": self.messages[t], "bytes": self.bytes[t]}
                           for t in sorted(set(self.subscribed) | set(self.messages))},
                "messages": sum(self.messages.values()), "bytes": self.total_bytes,
                "dropped": drops, "dropped_total": sum(self.dropped.values()),
                "late_topics": sorted(t for t, s in self.subscribed.items() if s.late),
                "missing_topics": sorted(t for t in self.topics if t not in self.subscribed),
                "foreign_types": self.foreign_types, "foreign_topics": self.foreign_topics,
                "unknown_types": self.unknown_types, "type_hash_mismatch": self.hash_mismatch,
                "subscribe_failed": self.failed}


def merge_summary(launch: dict, bag: dict) -> dict:
    """Fold the bag recorder's summary into launch_summary.json's dict (in place)."""
    launch["bag"] = {k: bag.get(k) for k in ("path", "closed", "ready_s", "messages", "bytes", "file_bytes",
                                             "dropped", "dropped_total", "late_topics", "missing_topics",
                                             "foreign_types", "unknown_types", "type_hash_mismatch")}
    return launch


# -- message definitions and the writer (rosbags) ------------------------------------------------------
def interface_msg_dir() -> Path:
    """The .msg files of coverage_interfaces: the installed package's share/coverage_interfaces/msg (a
    colcon prefix on AMENT_PREFIX_PATH, or this venv's), else this checkout's msgs_spec/msg."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p] + [sys.prefix]
    candidates = [Path(p) / "share" / "coverage_interfaces" / "msg" for p in prefixes]
    candidates.append(Path(__file__).resolve().parents[1] / "msgs_spec" / "msg")
    for d in candidates:
        if d.is_dir() and any(d.glob("*.msg")):
            return d
    raise FileNotFoundError("no coverage_interfaces .msg files (looked in " + ", ".join(map(str, candidates)) + ")")


def typestore(msg_dir: Path | None = None):
    """rosbags' ROS 2 Jazzy types plus coverage_interfaces, parsed from its .msg files."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for f in sorted(Path(msg_dir or interface_msg_dir()).glob("*.msg")):
        types.update(get_types_from_msg(f.read_text(), f"coverage_interfaces/msg/{f.stem}"))
    store.register(types)
    return store


def _qos(e: Endpoint):
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
    zero = QosTime(0, 0)
    return Qos(QosHistory.UNKNOWN, 0, QosReliability.RELIABLE if e.reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if e.transient_local else QosDurability.VOLATILE, zero, zero,
               QosLiveliness.AUTOMATIC, zero, False)


class BagWriter:
    """A rosbag2 (version 9, MCAP storage) at ``path``: one connection per topic, with the offered QoS of
    its publishers and the message definition from the typestore (what ros2 bag and Foxglove read).
    MCAP chunks (1 MiB) are zstd-compressed, which MCAP readers undo themselves (measured on an 8-robot
    LPAC bag: 3.7x smaller, 1.5 ms of CPU per MiB)."""

    def __init__(self, path: Path, store, custom: dict[str, str]):
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
        self.path, self.store = Path(path), store
        self.writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for k, v in custom.items():
            self.writer.set_custom_data(k, v)
        self.writer.open()
        self.connections: dict = {}

    def add(self, topic: str, kind: str, offered=()) -> None:
        self.connections[topic] = self.writer.add_connection(topic, kind, typestore=self.store,
                                                             offered_qos_profiles=[_qos(e) for e in offered])

    def write(self, topic: str, stamp_ns: int, data: bytes) -> None:
        self.writer.write(self.connections[topic], stamp_ns, data)

    @property
    def mcap_path(self) -> Path:
        return self.path / f"{self.path.name}.mcap"

    def close(self) -> None:
        self.writer.close()

    def abort(self) -> None:
        self.writer.abort()
