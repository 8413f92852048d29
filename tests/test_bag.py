"""The bag recorder's pure core and writer without DDS (world_sim/bag.py): which topics of a run it
records and with which QoS, that /world/tick comes last (world_sim's start gate), what it drops, and
that world_sim's core waits for it; the writer's bag reads back with rosbags.  The recorded ROS run
is tests/test_record.py."""
from pathlib import Path

import numpy as np

from world_sim import bag
from world_sim.bag import BagCore, Endpoint
from world_sim.config import Config, dump_toml
from world_sim.sim_core import Endpoints, SimCore
from tests.test_sim_core import RID, small_cfg, states, status

REPO = Path(__file__).resolve().parents[1]
N = 3


def cfg3(**over):
    """The one all-to-all beacon topic unless asked (cells: the robots' cell topics are not known ahead)."""
    return Config().replace(**({"robots.num_robots": N, "episode.num_steps": 5, "runtime.run_id": RID,
                                "runtime.beacon_mode": "all"} | over))


def run_graph(cfg, missing=(), extra=None) -> dict:
    """The graph of a started run: every run topic with its run publishers (their real QoS), less
    ``missing`` topics; ``extra``: more {topic: [Endpoint]}."""
    latched = {"/world/info", "/world/tick", "/coverage/costs", "/coverage/dual_weights", "/swarm/beacon",
               "/swarm/status"} | {t for t in bag.run_topics(cfg) if t.endswith(("/pose", "/observation", "/gnn"))
                                   or t.startswith("/viz/")}
    graph = {"/rosout": [Endpoint("/world_sim", "rcl_interfaces/msg/Log", True, True)]}
    for topic, spec in bag.run_topics(cfg).items():
        if topic in missing:
            continue
        nodes = spec.publishers or {f"/{topic.split('/')[1]}/standin_driver": 1}
        graph[topic] = [Endpoint(node, spec.type, True, topic in latched)
                        for node, k in nodes.items() for _ in range(k)]
    for topic, ends in (extra or {}).items():
        graph[topic] = graph.get(topic, []) + ends
    return graph


def matched_all(core: BagCore) -> dict:
    return {t: core.topics[t].expected() if t in core.topics else 1 for t in core.subscribed}


def test_run_topics_are_the_documented_ones():
    from world_sim.viz_publisher import FIELD_TOPIC, MARKER_TOPIC, PHI_TOPIC
    cfg = cfg3(**{"runtime.external_robots": (1,), "runtime.cmd_vel_type": "twist"})
    topics = bag.run_topics(cfg)
    viz = {PHI_TOPIC, MARKER_TOPIC} | {FIELD_TOPIC.format(k) for k in range(cfg.fields.num_fields)}
    assert viz <= set(topics) and topics[PHI_TOPIC].type == "nav_msgs/msg/OccupancyGrid"
    assert len(topics) == 7 + 4 * N + len(viz)
    assert set(bag.run_topics(cfg.replace(**{"runtime.viz_rate_hz": 0.0}))) == set(topics) - viz
    assert topics["/robot_2/gnn"].type == "coverage_interfaces/msg/GnnPacket"
    assert topics["/robot_0/cmd_vel"].type == "geometry_msgs/msg/Twist"
    assert topics["/swarm/beacon"].publishers == {f"/robot_{i}/robot_node": 1 for i in range(N)}
    assert set(bag.run_topics(cfg.replace(**{"runtime.beacon_mode": "cells"}))) == set(topics) - {"/swarm/beacon"}
    assert topics["/robot_1/pose"].publishers is None            # a real robot's driver: any name
    assert topics["/robot_0/pose"].publishers == {"/world_sim": 1}
    store = bag.typestore()
    assert {s.type for s in topics.values()} <= set(store.fielddefs)
    # the definitions found are the interface package's own .msg files
    assert sorted(p.name for p in bag.interface_msg_dir().glob("*.msg")) == \
        sorted(p.name for p in (REPO / "msgs_spec" / "msg").glob("*.msg"))


def test_tick_is_subscribed_last_once_every_other_topic_matched():
    cfg = cfg3()
    core = BagCore(cfg, 0.0, frozenset(bag.typestore().fielddefs))
    subs = core.on_graph(run_graph(cfg, missing=("/robot_2/gnn",)), {}, 1.0)
    names = {s.topic for s in subs}
    assert "/world/tick" not in names and "/robot_2/gnn" not in names and "/rosout" not in names
    assert len(names) == len(bag.run_topics(cfg)) - 2
    assert not core.ready
    # all publishers there and matched, but one: still no tick
    subs = core.on_graph(run_graph(cfg), matched_all(core) | {"/swarm/beacon": N - 1}, 2.0)
    assert [s.topic for s in subs] == ["/robot_2/gnn"]
    subs = core.on_graph(run_graph(cfg), matched_all(core) | {"/swarm/beacon": N - 1}, 2.5)
    assert subs == [] and not core.ready
    subs = core.on_graph(run_graph(cfg), matched_all(core), 3.0)
    assert [s.topic for s in subs] == ["/world/tick"] and not core.ready
    assert core.on_graph(run_graph(cfg), matched_all(core), 4.0) == [] and core.ready and core.ready_s == 4.0
    # QoS chosen for the run's publishers: latched topics transient-local, /clock and cmd_vel volatile
    qos = {t: (s.reliable, s.transient_local) for t, s in core.subscribed.items()}
    assert qos["/world/info"] == qos["/robot_0/observation"] == qos["/robot_1/gnn"] == (True, True)
    assert qos["/clock"] == qos["/robot_0/cmd_vel"] == (True, False)
    assert not any(s.late for s in core.subscribed.values())


def test_foreign_publishers_types_and_topics_do_not_steer_it():
    cfg = cfg3()
    core = BagCore(cfg, 0.0, frozenset(bag.typestore().fielddefs))
    forged = {"/world/info": [Endpoint("/intruder", "coverage_interfaces/msg/WorldInfo", False, False)],
              "/coverage/costs": [Endpoint("/intruder", "std_msgs/msg/String", True, True)],
              "/intruder/chatter": [Endpoint("/intruder", "std_msgs/msg/String", True, False)],
              "/robot_7/gnn": [Endpoint("/robot_7/robot_node", "coverage_interfaces/msg/GnnPacket", True, True)]}
    core.on_graph(run_graph(cfg, extra=forged), {}, 1.0)
    info = core.subscribed["/world/info"]
    assert (info.reliable, info.transient_local) == (True, True)      # the run's world_sim, not the forger
    assert [e.node for e in info.offered] == ["/world_sim"]
    assert core.foreign_types == {"/coverage/costs std_msgs/msg/String": ["/intruder"]}
    assert set(core.foreign_topics) == {"/intruder/chatter", "/robot_7/gnn"}     # robot 7 is not of this run
    assert "/intruder/chatter" not in core.subscribed and "/robot_7/gnn" not in core.subscribed


def test_a_publisher_seen_before_its_node_name_is_listed_by_the_name_that_arrives_later():
    """The graph can show a publisher before its node's info (rmw's UNKNOWN_NODE); the summary must name
    it once a later poll does (CI once listed the intruder as _NODE_NAME_UNKNOWN_), and a topic of
    ours first seen that way is recorded, not listed as foreign."""
    cfg = cfg3()
    core = BagCore(cfg, 0.0, frozenset(bag.typestore().fielddefs))
    unknown = bag.UNKNOWN_NODE

    def poll(node_costs, node_viz, never, t):
        extra = {"/coverage/costs": [Endpoint(node_costs, "std_msgs/msg/String", True, True, gid="aa"),
                                     Endpoint(never, "std_msgs/msg/String", True, True, gid="bb")],
                 "/world/extra": [Endpoint(node_viz, "visualization_msgs/msg/MarkerArray", True, True, gid="cc")]}
        return core.on_graph(run_graph(cfg, extra=extra), matched_all(core), t)

    poll(unknown, unknown, unknown, 1.0)
    assert "/world/extra" not in core.subscribed and set(core.foreign_topics) == {"/world/extra"}
    assert core.foreign_types == {"/coverage/costs std_msgs/msg/String": [unknown]}
    poll("/intruder", "/world_sim", unknown, 2.0)
    poll(unknown, "/world_sim", unknown, 3.0)            # a name once known is not forgotten
    assert core.foreign_types == {"/coverage/costs std_msgs/msg/String": ["/intruder", unknown]}  # bb: never named
    assert "/world/extra" in core.subscribed and core.foreign_topics == {}
    assert core.summary()["foreign_types"] == core.foreign_types


def test_other_topics_of_the_run_are_recorded_late_ones_flagged_unknown_types_listed():
    cfg = cfg3()
    core = BagCore(cfg, 0.0, frozenset(bag.typestore().fielddefs))
    markers = {"/world/extra": [Endpoint("/world_sim", "visualization_msgs/msg/MarkerArray", True, True)]}
    subs = core.on_graph(run_graph(cfg, extra=markers), {}, 1.0)
    assert {s.topic for s in subs} >= {"/world/extra"} and not core.subscribed["/world/extra"].late
    core.on_graph(run_graph(cfg, extra=markers), matched_all(core), 2.0)
    core.on_graph(run_graph(cfg, extra=markers), matched_all(core), 3.0)
    assert core.ready
    later = markers | {"/world/cells": [Endpoint("/world_sim", "geometry_msgs/msg/PolygonStamped", True, False)],
                       "/world/odd": [Endpoint("/world_sim", "my_pkg/msg/Odd", True, False)]}
    subs = core.on_graph(run_graph(cfg, extra=later), matched_all(core), 4.0)
    assert [(s.topic, s.late) for s in subs] == [("/world/cells", True)]
    assert core.unknown_types == {"/world/odd": "my_pkg/msg/Odd"}
    assert core.summary()["late_topics"] == ["/world/cells"]


def test_drops_too_large_bag_full_write_errors_and_dds_events_are_counted():
    cfg = cfg3(**{"runtime.record_max_mib": 1.0})
    core = BagCore(cfg, 0.0)
    big = core.max_message_bytes
    assert big >= 4 * (4 * 4 * 64 * 64)              # 4 x an observation of M = 4 fields, 64 x 64 float32
    fine = cfg3(**{"runtime.viz_cell_m": 1.0})        # a 1024 x 1024 /viz grid, one byte per cell
    assert bag.largest_message_bytes(fine) > 1024 * 1024 > bag.largest_message_bytes(cfg)
    assert core.admit("/a", big) and not core.admit("/a", big + 1)
    for _ in range(5):                              # 1 MiB holds four of 250 kB
        if core.admit("/b", 250_000):
            core.wrote("/b", 250_000)
    assert core.messages["/b"] == 4 and core.bytes["/b"] == 1_000_000
    core.dds_event("/c", "message_lost", 2)
    core.dds_event("/c", "incompatible_qos", 0)
    core.write_failed("/d")
    assert not core.admit("/e", 10)
    s = core.summary()
    assert s["dropped"] == {"/a:too_large": 1, "/b:bag_full": 1, "/c:message_lost": 2, "/d:write_error": 1,
                            "/e:write_error": 1}
    assert s["dropped_total"] == 6 and s["messages"] == 4 and s["bytes"] == 1_000_000
    stamps = [core.stamp(t) for t in (5, 5, 3, 9)]
    assert stamps == [5, 6, 7, 9]                   # strictly increasing: the bag keeps the arrival order


def test_world_sim_waits_for_the_bag_recorders_tick_subscription():
    n = 4
    cfg = small_cfg(**{"runtime.record": True})
    core = SimCore(cfg, RID, 0.0)
    for i in range(n):
        core.on_status(status(i), 0.0)
    ends = [1] * n, [1] * n, [1] * n
    assert states(core.on_timer(0.1, Endpoints(*ends, n))) == []                       # no bag yet
    assert states(core.on_timer(0.2, Endpoints(*ends, n, bag_subscribed=True))) == []   # not matched to it
    assert states(core.on_timer(0.3, Endpoints(*ends, n + 1, bag_subscribed=False))) == []   # another reader
    assert [s.step for s in states(core.on_timer(0.4, Endpoints(*ends, n + 1, bag_subscribed=True)))] == [0]
    plain = SimCore(small_cfg(), RID, 0.0)                                             # not recorded: as before
    for i in range(n):
        plain.on_status(status(i), 0.0)
    assert [s.step for s in states(plain.on_timer(0.1, Endpoints(*ends, n)))] == [0]


def test_the_writer_embeds_definitions_qos_and_the_config(tmp_path):
    from rosbags.highlevel import AnyReader
    cfg = cfg3()
    store = bag.typestore()
    w = bag.BagWriter(tmp_path / "bag", store, {bag.CONFIG_KEY: dump_toml(cfg), bag.RUN_ID_KEY: str(RID)})
    pub = Endpoint("/world_sim", "coverage_interfaces/msg/WorldInfo", True, True)
    w.add("/world/info", pub.type, [pub])
    Costs = store.types["coverage_interfaces/msg/CoverageCosts"]
    w.add("/coverage/costs", "coverage_interfaces/msg/CoverageCosts", [])
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    for k in range(3):
        msg = Costs(header=Header(stamp=Time(sec=k, nanosec=0), frame_id=""), run_id=RID, step=k,
                    costs=np.array([0.5, 0.25 * k]), max_cost=0.5, live_robots=1, positions_m=np.array([1.0, 2.0]),
                    live=np.array([0], np.uint16))
        w.write("/coverage/costs", 10 + k, bytes(store.serialize_cdr(msg, "coverage_interfaces/msg/CoverageCosts")))
    w.close()
    assert (tmp_path / "bag" / "metadata.yaml").is_file() and w.mcap_path.is_file()
    with AnyReader([tmp_path / "bag"]) as r:            # checks the embedded definitions' hashes
        got = [(c.topic, t, r.deserialize(raw, c.msgtype).step) for c, t, raw in r.messages()]
        assert got == [("/coverage/costs", 10 + k, k) for k in range(3)]
        conns = {c.topic: c for c in r.connections}
        assert conns["/world/info"].msgcount == 0
        assert conns["/world/info"].ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"
        assert conns["/coverage/costs"].digest == store.hash_rihs01("coverage_interfaces/msg/CoverageCosts")
    from scripts.replay import read_metadata
    assert read_metadata(tmp_path / "bag")["config_text"] == dump_toml(cfg)


def test_beacon_cell_topics_are_recorded_as_they_appear_latched():
    cfg = cfg3(**{"runtime.beacon_mode": "cells"})
    core = BagCore(cfg, 0.0, frozenset(bag.typestore().fielddefs))
    core.on_graph(run_graph(cfg), {}, 1.0)
    core.on_graph(run_graph(cfg), matched_all(core), 2.0)
    core.on_graph(run_graph(cfg), matched_all(core), 3.0)
    assert core.ready                                   # no cell topic needed before step 0
    cell = "/swarm/beacon/cell_1_2"
    ends = [Endpoint(f"/robot_{i}/robot_node", "coverage_interfaces/msg/Beacon", True, True) for i in (0, 2)]
    subs = core.on_graph(run_graph(cfg, extra={cell: ends}), matched_all(core), 4.0)
    assert [(s.topic, s.reliable, s.transient_local, s.late) for s in subs] == [(cell, True, True, True)]
