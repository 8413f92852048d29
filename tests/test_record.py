"""Recording a run (``launch_swarm.py --record``) and reading it back (scripts/replay.py).

Two 4-robot lockstep runs of the small test world, each in a domain of its own, with --record:
dcvt for 20 steps with an intruder on the bus (tests/bag_intruder.py: a 1 MiB observation, a foreign
run's costs, a String on /coverage/dual_weights, a foreign topic), and LPAC with random weights for 6
steps, so GNN packets flow.  Checked: the bag holds exactly what the run published, per topic (ticks,
clock, costs = the CSV's rows, dual updates, poses and observations per robot per step, commands,
beacons, statuses, the GNN packets each robot's trace says it sent); the intruder's oversize message
is dropped and counted, its other input listed, the run unchanged; the replay rebuilds episode.csv,
episode.json, episode_exact.jsonl and config.toml byte for byte and drops the same input as the
recorder did; the MCAP reference library (``mcap`` + ``mcap-ros2-support``), which shares no code with
rosbags, decodes every message from the embedded definitions; a missing, truncated, corrupt or
foreign bag is one clear line from replay.py.  Every process stops and no shared memory is left.
"""
import filecmp
import json
import shutil
import signal
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest

from scripts import ros_env
from tests.stack_helpers import REPO, _check_hygiene, _launch, _leaked_shm, _shm
from world_sim import bag as bagmod
from world_sim.config import load_config

pytestmark = pytest.mark.ros

ROBOTS = 4
EPISODE_FILES = ("episode.csv", "episode.json", "episode_exact.jsonl", "config.toml")


def _recorded_run(out, config, controller, steps, extra=(), intruder=False):
    """A --record run; returns (launch summary, bag summary).  ``intruder``: tests/bag_intruder.py on
    the domain before the launch and until it ends (it must have matched the run's costs readers)."""
    before = _shm()
    domain = ros_env.free_domain_id()
    proc = None
    try:
        if intruder:
            proc = subprocess.Popen([sys.executable, "tests/bag_intruder.py"], env=ros_env.ros_environment(domain),
                                    cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            assert proc.stdout.readline().strip() == "intruder: ready", proc.stderr.read()
        _launch(out, config, controller, steps, extra=["--record", *extra], robots=ROBOTS, domain=domain)
    finally:
        if proc is not None:
            proc.send_signal(signal.SIGTERM)
            try:
                said, err = proc.communicate(timeout=30)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
            assert proc.returncode == 0, err
            assert "intruder: matched" in said, f"the intruder never matched the run's costs readers: {said}{err}"
        domain.release()
    summary = _check_hygiene(out, before, robots=ROBOTS, processes=ROBOTS + 3)    # + world_sim, dual, bag
    assert _leaked_shm(before) == set()
    return summary, json.loads((out / "bag_summary.json").read_text())


@pytest.fixture(scope="module")
def dcvt_run(tmp_path_factory, small_config):
    out = tmp_path_factory.mktemp("record") / "dcvt"
    # 5 steps/s (lockstep, still exact): discovery of the intruder, already there, has the run's time
    summary, bag = _recorded_run(out, small_config, "dcvt", 20, extra=["--max-rate-hz", "5"], intruder=True)
    return out, summary, bag


@pytest.fixture(scope="module")
def lpac_run(tmp_path_factory, small_config, random_model):
    out = tmp_path_factory.mktemp("record") / "lpac"
    summary, bag = _recorded_run(out, small_config, "lpac", 6, extra=["--model", str(random_model)])
    return out, summary, bag


def _bag_counts(path) -> dict:
    """Messages per topic, read from the bag itself (every message, not the metadata's counts)."""
    from rosbags.highlevel import AnyReader
    with AnyReader([path]) as r:
        got = Counter(c.topic for c, _, _ in r.messages())
        declared = {c.topic: c.msgcount for c in r.connections}
    assert dict(got) == {t: n for t, n in declared.items() if n}, "metadata counts differ from the messages"
    return dict(got)


def _expected_counts(out, steps: int) -> dict:
    """What the run published, per topic, from its own files: the config, the CSV, the dual's updates."""
    cfg = load_config(out / "config.toml")
    rows = len((out / "episode.csv").read_text().splitlines()) - 1
    assert rows == steps + 1
    states = steps + 1                                  # steps 0..S: clock, tick, poses, observations, costs
    exp = {"/clock": states, "/world/tick": states, "/coverage/costs": rows, "/world/info": 1,
           "/coverage/dual_weights": steps // cfg.dual.period_steps + 1, "/swarm/status": ROBOTS,
           "/swarm/beacon": ROBOTS * steps}             # one beacon per robot per acted step 0..S-1
    for i in range(ROBOTS):
        exp |= {f"/robot_{i}/pose": states, f"/robot_{i}/observation": states, f"/robot_{i}/cmd_vel": steps}
    assert json.loads((out / "dual_summary.json").read_text())["last_update"]["index"] == steps // cfg.dual.period_steps
    return exp


def _gnn_sent(out, steps: int) -> dict:
    """Packets each robot published, from its trace: L x K per step in which it had a neighbour (a robot
    without one sends none), and the packets its neighbours used must add up to the same."""
    cfg = load_config(out / "config.toml")
    rounds = cfg.model.gnn_layers * cfg.model.gnn_hops
    sent, used, sent_to = Counter(), 0, 0
    for i in range(ROBOTS):
        recs = [json.loads(x) for x in (out / f"robot_{i}.trace.jsonl").read_text().splitlines()]
        recs = [r for r in recs if not r.get("final")]
        assert sorted(r["step"] for r in recs) == list(range(steps))
        for r in recs:
            assert r["dropped"].get("injected_loss", 0) == 0
            sent[f"/robot_{i}/gnn"] += rounds if r["neighbours"] else 0
            sent_to += rounds * len(r["neighbours"])
            used += r["used_packets"]
    assert used == sent_to                              # every packet sent was used by each neighbour
    return dict(sent)


def _viz(counts: dict, out) -> dict:
    """The /viz topics' counts, taken out of ``counts``: world_sim publishes them from a 1 Hz timer when the
    state changed, so only bounds are known: each field's grid once (if the timer fired)."""
    cfg = load_config(out / "config.toml")
    viz = {t: counts.pop(t) for t in list(counts) if t.startswith("/viz/")}
    fields = {f"/viz/field_{k}" for k in range(cfg.fields.num_fields)}
    assert set(viz) <= fields | {"/viz/phi_lambda", "/viz/markers"}
    assert all(viz[t] == 1 for t in fields & set(viz))
    return viz


def test_the_bag_holds_every_message_the_run_published(dcvt_run):
    out, summary, bag = dcvt_run
    steps = 20
    counts = _bag_counts(out / "bag")
    viz = _viz(counts, out)
    assert viz.get("/viz/markers", 0) >= 1 and viz.get("/viz/field_0") == 1     # 4 s of run: the timer ran
    exp = _expected_counts(out, steps)
    exp["/coverage/costs"] += 1                         # the intruder's foreign costs: on the bus, so in the bag
    cells = {t: n for t, n in counts.items() if t.startswith("/swarm/beacon/cell_")}   # beacon_mode cells
    assert sum(cells.values()) == exp.pop("/swarm/beacon") and cells
    assert {t: n for t, n in counts.items() if not t.endswith("/gnn") and t not in cells} == exp
    assert not any(t.endswith("/gnn") for t in counts)  # dcvt: the GNN topics exist, carry nothing
    assert set(bag["topics"]) - set(cells) == set(bagmod.run_topics(load_config(out / "config.toml")))
    # the cell topics appear with the robots' first tick, often after the recorder is ready (latched:
    # nothing lost); no other topic comes late
    assert bag["closed"] and bag["ready"] and bag["missing_topics"] == [] and set(bag["late_topics"]) <= set(cells)
    assert bag["type_hash_mismatch"] == {} and bag["unknown_types"] == {} and bag["subscribe_failed"] == {}
    # the untrusted bus: the oversize message dropped and counted, the rest listed, nothing lost
    assert bag["dropped"] == {"/robot_0/observation:too_large": 1}
    assert bag["foreign_types"] == {"/coverage/dual_weights std_msgs/msg/String": ["/bag_intruder"]}
    assert "/intruder/chatter" in bag["foreign_topics"] and "/intruder/chatter" not in counts
    assert summary["bag"]["dropped"] == bag["dropped"] and summary["bag"]["messages"] == sum(counts.values()) + sum(viz.values())
    assert summary["bag"]["file_bytes"] == (out / "bag" / "bag.mcap").stat().st_size
    # the bag keeps the order of arrival: ticks and each robot's poses come step by step
    from rosbags.highlevel import AnyReader
    dt = load_config(out / "config.toml").dynamics.dt_s
    with AnyReader([out / "bag"]) as r:
        conns = [c for c in r.connections if c.topic in ("/world/tick", "/robot_2/pose")]
        seen = {"/world/tick": [], "/robot_2/pose": []}
        for c, _, raw in r.messages(connections=conns):
            m = r.deserialize(raw, c.msgtype)
            stamp = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
            seen[c.topic].append(m.step if c.topic == "/world/tick" else round(stamp / dt))
    assert seen["/world/tick"] == list(range(steps + 1)) and seen["/robot_2/pose"] == list(range(steps + 1))


def test_the_bag_holds_every_gnn_packet_the_robots_sent(lpac_run):
    out, summary, bag = lpac_run
    steps = 6
    counts = _bag_counts(out / "bag")
    _viz(counts, out)
    exp = _expected_counts(out, steps) | _gnn_sent(out, steps)
    assert sum(n for t, n in exp.items() if t.endswith("/gnn")) > 0, "no GNN packet flowed"
    cells = {t: n for t, n in counts.items() if t.startswith("/swarm/beacon/cell_")}   # beacon_mode cells
    assert sum(cells.values()) == exp.pop("/swarm/beacon")
    assert {t: n for t, n in counts.items() if t not in cells} == {t: n for t, n in exp.items() if n}
    assert bag["dropped"] == {} and bag["missing_topics"] == [] and bag["type_hash_mismatch"] == {}
    assert summary["bag"]["closed"]


@pytest.mark.parametrize("run", ["dcvt_run", "lpac_run"])
def test_replay_rebuilds_the_episode_files_byte_for_byte(run, request, tmp_path):
    out = request.getfixturevalue(run)[0]
    dest = tmp_path / "replay"
    r = subprocess.run([sys.executable, "scripts/replay.py", str(out / "bag"), "--out", str(dest), "--no-progress"],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    for name in EPISODE_FILES:
        assert filecmp.cmp(out / name, dest / name, shallow=False), name
    assert (dest / "episode.png").is_file()
    rep = json.loads((dest / "replay_summary.json").read_text())
    rec = json.loads((out / "recorder_summary.json").read_text())
    assert rep["done"] and rep["rows_written"] == rec["rows_written"] and rep["undecodable"] == {}
    assert rep["bad_input"] == rec["bad_input"]          # the same input dropped, by the same core
    if run == "dcvt_run":
        assert rep["bad_input"] == {"costs:foreign_run": 1}
    assert r.stdout.strip().splitlines()[-1].startswith(f"rows={rec['rows_written']} ")


@pytest.mark.parametrize("run", ["dcvt_run", "lpac_run"])
def test_the_mcap_reference_reader_decodes_every_message(run, request):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out = request.getfixturevalue(run)[0]
    cfg_text = (out / "config.toml").read_text()
    run_id = load_config(out / "config.toml").runtime.run_id
    got, steps = Counter(), []
    with open(out / "bag" / "bag.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        schemas = {s.name: s.encoding for s in reader.get_summary().schemas.values()}
        assert set(schemas.values()) == {"ros2msg"} and "coverage_interfaces/msg/GnnPacket" in schemas
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            got[channel.topic] += 1
            assert channel.message_encoding == "cdr"
            if channel.topic == "/world/info":
                assert decoded.run_id == run_id
            if channel.topic == "/world/tick":
                steps.append(decoded.step)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert dict(got) == _bag_counts(out / "bag")        # the /viz grids and markers decoded too
    assert steps == sorted(steps) and steps[0] == 0
    assert bagmod.CONFIG_KEY in meta["rosbag2"]["serialized_metadata"]         # the config inside the MCAP too
    import yaml
    custom = yaml.safe_load((out / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["custom_data"]
    assert custom[bagmod.CONFIG_KEY] == cfg_text and custom[bagmod.RUN_ID_KEY] == str(run_id)


def _replay(*args, timeout=120):
    return subprocess.run([sys.executable, "scripts/replay.py", *map(str, args), "--no-progress"], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def _one_error_line(r, *words):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("replay: error: ") and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_replay_refuses_missing_truncated_corrupt_and_foreign_bags(dcvt_run, tmp_path):
    src = dcvt_run[0] / "bag"
    dest = tmp_path / "out"

    _one_error_line(_replay(tmp_path / "nope", "--out", dest), "does not exist")
    (tmp_path / "empty").mkdir()
    _one_error_line(_replay(tmp_path / "empty", "--out", dest), "no metadata.yaml")

    truncated = tmp_path / "truncated"
    shutil.copytree(src, truncated)
    mcap = truncated / "bag.mcap"
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    _one_error_line(_replay(truncated, "--out", dest), "not a readable rosbag2")

    garbage = tmp_path / "garbage"
    shutil.copytree(src, garbage)
    (garbage / "bag.mcap").write_bytes(bytes(range(256)) * ((src / "bag.mcap").stat().st_size // 256))
    _one_error_line(_replay(garbage, "--out", dest), "not a readable rosbag2")

    bad_meta = tmp_path / "bad_meta"
    shutil.copytree(src, bad_meta)
    (bad_meta / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    _one_error_line(_replay(bad_meta, "--out", dest), "metadata")

    foreign = tmp_path / "foreign"                      # a rosbag2 of something else: no config of ours
    from rosbags.rosbag2 import StoragePlugin, Writer
    with Writer(foreign, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        w.add_connection("/chatter", "std_msgs/msg/String", typestore=bagmod.typestore())
    _one_error_line(_replay(foreign, "--out", dest), "not a recording of this stack")
    no_rows = tmp_path / "no_rows"                      # ours, with the config, but not one message
    cfg_text = (src.parent / "config.toml").read_text()
    run_id = str(load_config(src.parent / "config.toml").runtime.run_id)
    bagmod.BagWriter(no_rows, bagmod.typestore(), {bagmod.CONFIG_KEY: cfg_text, bagmod.RUN_ID_KEY: run_id}).close()
    _one_error_line(_replay(no_rows, "--out", dest), "no complete episode row")
    assert not dest.exists()                            # nothing written by any of them

    dest.mkdir()
    (dest / "keep.txt").write_text("mine")
    _one_error_line(_replay(src, "--out", dest), "--overwrite")
    assert sorted(p.name for p in dest.iterdir()) == ["keep.txt"]
    r = _replay(src, "--out", dest, "--overwrite")
    assert r.returncode == 0, r.stderr
    assert (dest / "keep.txt").read_text() == "mine" and filecmp.cmp(src.parent / "episode.csv", dest / "episode.csv",
                                                                     shallow=False)
    _one_error_line(_replay(src, "--out", src / "inside"), "inside the bag")
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []    # no temporary folder left


def test_replay_redraws_and_animates_the_run_from_the_bag_alone(dcvt_run, tmp_path):
    from world_sim import render
    out = dcvt_run[0]
    dest = tmp_path / "drawn"
    r = subprocess.run([sys.executable, "scripts/replay.py", str(out / "bag"), "--out", str(dest), "--animate",
                        "--no-progress"], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    last = r.stdout.strip().splitlines()[-1]
    assert f"world={dest / 'world.png'}" in last and "animation=" in last
    assert (dest / "world.png").stat().st_size > 10_000
    assert any((dest / f"episode.{ext}").is_file() for ext in ("mp4", "gif"))
    a, b = render.load_run(dest), render.load_run(out)       # what was drawn is the run's own record
    assert np.array_equal(a.positions_m, b.positions_m) and a.last_step == b.last_step
