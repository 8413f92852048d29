"""The /viz topics: their pure content (world_sim/viz.py) and the messages a real run publishes.

Pure: the grids are block means scaled to 0..100, φ_λ is the weighted sum, a marker sits at each
robot, the links are comm_adjacency's, the outlines are the Voronoi polygons' edges, the windows are
the pixels ``sense`` reads, bad dual weights are dropped and counted.  ROS: during a 4-robot lockstep
run a probe subscribes to /viz/*; every OccupancyGrid and MarkerArray is well formed (frame world,
resolution, size, origin, values) and the robot markers of step t are the recorded positions of step t.
"""
import json
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

from scripts import ros_env
from scripts.swarm.spec import REPO
from tests.stack_helpers import SMALL, _check_hygiene, _launch, _shm
from world_sim.bus_validation import BusRules, RejectionLog
from world_sim.cells import voronoi_polygons
from world_sim.config import load_config
from world_sim.scenario import EpisodeSetup
from world_sim.sensing import position_to_pixel, sense
from world_sim.viz import FieldGrids, VizState, block_mean, markers, to_occupancy
from world_sim.world import comm_adjacency


def _cfg(tmp_path, **over):
    path = tmp_path / "small.toml"
    path.write_text(SMALL.format(seed=1))
    return load_config(path, {"robots.num_robots": 5, **over})


def test_grids_are_block_means_scaled_to_0_100():
    f = np.arange(36, dtype=np.float64).reshape(6, 6)
    assert np.array_equal(block_mean(f, 3), [[7.0, 10.0], [25.0, 28.0]])
    assert block_mean(f, 4).shape == (2, 2) and block_mean(f, 4)[1, 1] == f[4:, 4:].mean()   # edge blocks
    assert np.frombuffer(to_occupancy(np.array([0.0, 1.0, 2.0])), np.int8).tolist() == [0, 50, 100]
    assert np.frombuffer(to_occupancy(np.zeros(3)), np.int8).tolist() == [0, 0, 0]
    fields = np.stack([f, 2 * f[::-1]])
    g = FieldGrids(fields, 1.0, 3.0)
    assert (g.width, g.height, g.cell_m) == (2, 2, 3.0)
    phi = g.phi_lambda(np.array([0.25, 0.75]))
    want = 0.25 * block_mean(fields[0], 3) + 0.75 * block_mean(fields[1], 3)
    assert phi.data == to_occupancy(want) and g.phi_lambda(np.array([0.25, 0.75])) is phi   # cached
    assert g.phi_lambda(np.array([1.0, 0.0])).data == g.fields[0].data


def test_markers_sit_at_the_robots_and_draw_the_links_cells_and_windows(tmp_path):
    cfg = _cfg(tmp_path)
    rng = np.random.default_rng(2)
    p = rng.uniform(0, cfg.world.size_m, (5, 2))
    live = np.array([True, True, False, True, True])
    ms = {m.ns: m for m in markers(cfg, p, live)}
    assert np.array_equal(ms["robots"].points_m, p) and ms["robots"].colors[2] != ms["robots"].colors[0]
    idx = np.flatnonzero(live)
    adj = comm_adjacency(p[live], cfg.comm.comm_radius_m)
    pairs = {tuple(sorted((tuple(a), tuple(b)))) for a, b in ms["links"].points_m.reshape(-1, 2, 2)}
    want = {tuple(sorted((tuple(p[idx[i]]), tuple(p[idx[j]])))) for i in range(4) for j in range(i + 1, 4) if adj[i, j]}
    assert pairs == want and len(want) > 0
    segs = ms["voronoi"].points_m.reshape(-1, 2, 2)
    polys = voronoi_polygons(p[live], cfg.world.size_m)
    assert len(segs) == sum(len(q) for q in polys)
    assert all(any(np.allclose(s[0], v) for q in polys for v in q) for s in segs)
    windows = ms["windows"].points_m.reshape(len(idx), 4, 2, 2)
    fields = np.ones((1, cfg.world.size_px, cfg.world.size_px))
    for k, i in enumerate(idx):
        obs = sense(fields, position_to_pixel(p[i], cfg.world.resolution_m_per_px, cfg.world.size_px),
                    cfg.sensing.sensor_window_px)
        corner = np.array([obs.origin_col_px, obs.origin_row_px]) * cfg.world.resolution_m_per_px
        assert np.allclose(windows[k, 0, 0], corner)
        assert np.allclose(windows[k].reshape(-1, 2).max(axis=0) - corner,
                           cfg.sensing.sensor_window_px * cfg.world.resolution_m_per_px)
    ids = [m for m in markers(cfg, p, live) if m.ns == "ids"]
    assert [m.text for m in ids] == ["0", "1", "2", "3", "4"] and np.allclose(ids[3].points_m[0, 0], p[3, 0])


def test_viz_state_takes_only_valid_weights_and_publishes_only_news(tmp_path):
    cfg = _cfg(tmp_path)
    setup = EpisodeSetup.make(cfg)
    log = RejectionLog()
    st = VizState(cfg, setup.world.fields, BusRules.from_config(cfg, 7), log)
    m = setup.world.fields.shape[0]
    good = SimpleNamespace(run_id=7, formulation="fair", update_index=0, valid_from_step=0,
                           lambdas=[1.0 / m] * m, slack=[])
    assert not st.due()                                       # no state yet
    st.on_state(0, setup.start_m, np.ones(5, bool))
    assert st.field_weights() is None and st.due() and not st.due()
    assert st.on_weights(SimpleNamespace(**{**vars(good), "lambdas": [float("nan")] * m})) != []
    assert st.field_weights() is None and log.as_dict()
    assert st.on_weights(good) == [] and np.allclose(st.field_weights(), 1.0 / m)
    assert st.due() and not st.due()                          # λ arrived: news once
    st.on_state(1, setup.start_m + 1.0, np.ones(5, bool))
    assert st.due()


class _Publisher:
    def __init__(self, topic):
        self.topic, self.subscribers, self.sent = topic, 0, []

    def get_subscription_count(self):
        return self.subscribers

    def publish(self, msg):
        self.sent.append(msg)


class _Node:
    """What VizPublisher asks of its node: publishers it can count and read back."""
    def __init__(self):
        self.pubs = {}

    def create_publisher(self, msg_type, topic, qos):
        return self.pubs.setdefault(topic, _Publisher(topic))

    def create_subscription(self, *args, **kwargs):
        return None

    def create_timer(self, *args, **kwargs):
        return None


def test_viz_builds_nothing_while_nobody_watches_and_the_latest_state_when_a_viewer_comes(tmp_path, monkeypatch):
    from world_sim import viz_publisher
    cfg = _cfg(tmp_path)
    setup = EpisodeSetup.make(cfg)
    node = _Node()
    pub = viz_publisher.VizPublisher(node, cfg, setup.world.fields, BusRules.from_config(cfg, 7), RejectionLog(),
                                     lambda fn: fn)
    built = []
    monkeypatch.setattr(viz_publisher, "markers", lambda *a: built.append(a[1].copy()) or markers(*a))
    for step in range(3):
        pub.on_state(SimpleNamespace(step=step, positions_m=setup.start_m + step, live=np.ones(5, bool)))
        assert pub.publish() == []
    assert built == [] and not any(p.sent for p in node.pubs.values())     # nobody watched: nothing built
    node.pubs["/viz/phi_lambda"].subscribers = 1                          # a viewer of one topic comes
    pub.publish()
    assert len(built) == 1 and np.array_equal(built[0], setup.start_m + 2)    # the latest state
    sent = {t: len(p.sent) for t, p in node.pubs.items()}
    assert sent["/viz/markers"] == 1 and sent["/viz/field_0"] == sent["/viz/field_1"] == 1
    pub.publish()
    assert len(built) == 1                                                 # nothing new: nothing again


PROBE = r"""
import json, signal, sys
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from nav_msgs.msg import OccupancyGrid
from visualization_msgs.msg import MarkerArray
out = open(sys.argv[1], "w")
stop = []
signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node("viz_probe")
q = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
def grid(topic):
    def cb(m):
        out.write(json.dumps({"topic": topic, "frame": m.header.frame_id, "sec": m.header.stamp.sec,
                              "nanosec": m.header.stamp.nanosec, "res": m.info.resolution, "w": m.info.width,
                              "h": m.info.height, "origin": [m.info.origin.position.x, m.info.origin.position.y,
                              m.info.origin.orientation.w], "n": len(m.data), "min": min(m.data),
                              "max": max(m.data)}) + "\n"); out.flush()
    return cb
def marks(m):
    out.write(json.dumps({"topic": "/viz/markers", "markers": [
        {"ns": k.ns, "id": k.id, "type": k.type, "frame": k.header.frame_id, "sec": k.header.stamp.sec,
         "nanosec": k.header.stamp.nanosec, "points": [[p.x, p.y] for p in k.points],
         "pos": [k.pose.position.x, k.pose.position.y], "text": k.text} for k in m.markers]}) + "\n"); out.flush()
for t in ("/viz/phi_lambda", "/viz/field_0", "/viz/field_1"):
    node.create_subscription(OccupancyGrid, t, grid(t), q)
node.create_subscription(MarkerArray, "/viz/markers", marks, q)
print("ready", flush=True)
while not stop:
    rclpy.spin_once(node, timeout_sec=0.1)
node.destroy_node()
rclpy.shutdown()
out.close()
import os; os._exit(0)
"""


@pytest.mark.ros
def test_a_run_publishes_well_formed_grids_and_markers_at_the_robots(tmp_path):
    config = tmp_path / "viz.toml"
    config.write_text(SMALL.format(seed=1) + "[runtime]\nviz_rate_hz = 50.0\nviz_cell_m = 16.0\n")
    cfg = load_config(config, {"robots.num_robots": 4})
    robots, steps = 4, 12
    domain = ros_env.free_domain_id()
    seen = tmp_path / "viz.jsonl"
    probe = subprocess.Popen([sys.executable, "-c", PROBE, str(seen)], env=ros_env.ros_environment(domain),
                             stdout=subprocess.PIPE, text=True)
    shm_before = _shm()
    try:
        assert probe.stdout.readline().strip() == "ready"
        # paced, so the run outlasts the probe's discovery of world_sim (unpaced, 2 of 5 runs ended first)
        _launch(tmp_path / "run", config, "dcvt", steps, extra=("--max-rate-hz", "4"), robots=robots, domain=domain,
                timeout=300)
        time.sleep(1.0)
    finally:
        probe.send_signal(signal.SIGTERM)
        try:
            probe.wait(timeout=15)
        except subprocess.TimeoutExpired:
            probe.kill()
            probe.wait()
    _check_hygiene(tmp_path / "run", shm_before, robots=robots)
    rows = [json.loads(x) for x in (tmp_path / "run" / "episode_exact.jsonl").read_text().splitlines()]
    msgs = [json.loads(x) for x in seen.read_text().splitlines()]
    grids = [m for m in msgs if m["topic"] != "/viz/markers"]
    assert {g["topic"] for g in grids} == {"/viz/phi_lambda", "/viz/field_0", "/viz/field_1"}
    side = int(np.ceil(cfg.world.size_m / 16.0))
    for g in grids:
        assert (g["frame"], g["res"], g["w"], g["h"], g["n"]) == ("world", 16.0, side, side, side * side), g
        assert g["origin"] == [0.0, 0.0, 1.0] and 0 <= g["min"] and g["max"] == 100
    arrays = [m["markers"] for m in msgs if m["topic"] == "/viz/markers"]
    assert len(arrays) >= 2
    dt = cfg.dynamics.dt_s
    for ms in arrays:
        assert all(k["frame"] == "world" for k in ms)
        robots_marker = next(k for k in ms if k["ns"] == "robots")
        step = int(round((robots_marker["sec"] + robots_marker["nanosec"] * 1e-9) / dt))
        want = np.array(rows[step]["positions_m"]).reshape(-1, 2)
        assert np.array_equal(np.array(robots_marker["points"]), want), step
        assert [k["text"] for k in ms if k["ns"] == "ids"] == [str(i) for i in range(robots)]
    last = next(k for k in arrays[-1] if k["ns"] == "robots")
    assert int(round((last["sec"] + last["nanosec"] * 1e-9) / dt)) == steps     # the final state is shown


def test_rviz_config_and_foxglove_layout_show_the_viz_topics_in_frame_world():
    import yaml
    from world_sim.viz_publisher import FIELD_TOPIC, MARKER_TOPIC, PHI_TOPIC
    ours = {PHI_TOPIC, MARKER_TOPIC, FIELD_TOPIC.format(0)}
    rviz = yaml.safe_load((REPO / "config" / "swarm.rviz").read_text())["Visualization Manager"]
    assert rviz["Global Options"]["Fixed Frame"] == "world"
    topics = {d["Topic"]["Value"]: d for d in rviz["Displays"]}
    assert set(topics) == ours
    assert all(d["Topic"]["Durability Policy"] == "Transient Local" for d in topics.values())   # latched
    fox = json.loads((REPO / "config" / "foxglove_layout.json").read_text())
    panels = fox["configById"]
    assert set(panels["3D!world"]["topics"]) == ours and panels["3D!world"]["followTf"] == "world"
    plotted = {p["value"].split(".")[0] for k, v in panels.items() if k.startswith("Plot!") for p in v["paths"]}
    assert plotted == {"/coverage/costs", "/coverage/dual_weights"}
    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])
    assert set(leaves(fox["layout"])) == set(panels)
