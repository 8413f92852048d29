"""The world picture and the animation (world_sim/render.py, scripts/render.py), for both sources.

- drawn data, from the artists the draw functions return: robot markers and trajectories are the
  records' positions, the cell patches are ``cells.voronoi_polygons`` of the live robots, the comm
  edges are ``world.comm_adjacency``'s pairs, the heat maps are phi_lambda (lambda of the drawn step)
  and each field; a robot's replayed maps are the in-process episode's own maps of that robot, and
  its CNN input is ``perception_input`` on them;
- products: world.png and the animation of an in-process run (scripts/run_episode.py --animate)
  and of a ROS run folder (4-robot dcvt lockstep launch with --animate), of the expected size, not
  blank; the GIF fallback, forced while ffmpeg is present, and chosen when ffmpeg is missing;
- the start picture drawn from config.toml alone is the run's recorded state 0;
- bad input (missing or corrupt run folder, out-of-range options): one line, exit code 2, nothing written.
"""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.stack_helpers import REPO, _check_hygiene, _launch, _shm
from world_sim import render
from world_sim.cells import voronoi_polygons
from world_sim.config import load_config
from world_sim.world import comm_adjacency

TINY = REPO / "tests" / "data" / "tiny.toml"
HAVE_FFMPEG = shutil.which("ffmpeg") is not None


def _episode(steps=12, controller="dcvt"):
    from dual_coordinator.episode import Episode, EpisodeSetup
    from robot_node.registry import make_controller
    cfg = load_config(TINY, {"episode.num_steps": steps})
    setup = EpisodeSetup.make(cfg)
    episode = Episode(setup, make_controller(controller, cfg))
    episode.run()
    return cfg, setup, episode


def _edges(pos, r_c):
    a, b = np.nonzero(np.triu(comm_adjacency(pos, r_c)))
    return np.stack([a, b], axis=1)


def _check_map(art, scene, step, trails=True):
    """A map's artists hold exactly the records' data at ``step``."""
    run, cfg = scene.run, scene.cfg
    pos, live = run.positions_m[step], run.live[step]
    x, y = art.robots.get_data()
    np.testing.assert_array_equal(np.column_stack([x, y]), pos[live])
    idx = np.flatnonzero(live)
    polys = voronoi_polygons(pos[idx], cfg.world.size_m)
    paths = art.cells.get_paths()
    assert len(paths) == len(polys) == len(idx) and art.cell_robots.tolist() == idx.tolist()
    for path, poly in zip(paths, polys):
        np.testing.assert_array_equal(path.vertices[:len(poly)], poly)
    pairs = idx[_edges(pos[idx], cfg.comm.comm_radius_m)]
    assert art.edge_pairs.tolist() == pairs.tolist()
    segments = art.edges.get_segments()
    assert len(segments) == len(pairs)
    for seg, (i, j) in zip(segments, pairs):
        np.testing.assert_array_equal(seg, pos[[i, j]])
    np.testing.assert_array_equal(art.heat.get_array(), np.tensordot(run.lam[step], scene.fields, axes=1))
    assert len(art.trails) == (run.num_robots if trails else 0)
    for i, line in enumerate(art.trails):
        tx, ty = line.get_data()
        np.testing.assert_array_equal(np.column_stack([tx, ty]), run.positions_m[:step + 1, i])


def _png(path):
    import matplotlib.image
    img = matplotlib.image.imread(path)
    rgb = img[..., :3]
    assert rgb.std() > 0.05, f"{path} is blank"
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 200, f"{path} has almost no colours"
    return img.shape[:2]


def _gif(path):
    """(width, height), frame count; and the first and last frames differ and are not blank."""
    from PIL import Image
    with Image.open(path) as im:
        size, n = im.size, im.n_frames
        im.seek(0)
        first = np.asarray(im.convert("RGB"), np.float64)
        im.seek(n - 1)
        last = np.asarray(im.convert("RGB"), np.float64)
    assert first.std() > 10 and last.std() > 10, f"{path} is blank"
    assert np.abs(first - last).mean() > 0.1, f"{path}: the robots do not move"
    return size, n


def _mp4(path):
    """(width, height), frame count (ffprobe decodes every frame)."""
    r = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0", "-show_entries",
                        "stream=width,height,nb_read_frames,codec_name", "-of", "json", str(path)],
                       capture_output=True, text=True, timeout=120, check=True)
    s = json.loads(r.stdout)["streams"][0]
    assert s["codec_name"] == "h264"
    return (s["width"], s["height"]), int(s["nb_read_frames"])


def _animation_size(dpi=90):
    return (round(11.0 * dpi), round(5.0 * dpi))


# ---- the drawn data ---------------------------------------------------------------------------------

def test_world_figure_draws_the_records(tmp_path):
    from robot_node.perception import perception_input
    cfg, setup, episode = _episode()
    run = render.RunRecords.from_steps(cfg, episode.records, "tiny")
    scene = render.Scene(run, setup.world.fields, setup.thresholds)
    last = run.last_step
    assert last == 12 and np.abs(run.positions_m[-1] - run.positions_m[0]).max() > 1.0   # they move
    assert not np.array_equal(run.lam[2], run.lam[3])        # lambda changed: phi_lambda differs per step
    robot = 1
    art = render.world_figure(scene, [0, last], robot, perception_input)
    try:
        assert len(art.maps) == 2 and not art.maps[0].trails
        _check_map(art.maps[0], scene, 0, trails=False)
        _check_map(art.maps[1], scene, last)
        assert len(_edges(run.positions_m[last], cfg.comm.comm_radius_m)) > 0       # a graph to check
        for m, f in enumerate(art.fields):
            np.testing.assert_array_equal(f.heat.get_array(), setup.world.fields[m])
            np.testing.assert_array_equal(np.column_stack(f.robots.get_data()), run.positions_m[last])
        # robot 1's view: the replayed maps are the episode's own maps of robot 1, bit for bit
        view = art.view.view
        own = episode.robot_maps[robot]
        for name in ("importance", "seen", "boundary"):
            np.testing.assert_array_equal(getattr(view.maps, name), getattr(own, name))
        assert 0 < own.seen.mean() < 1
        pos = run.positions_m[last]
        neighbours = comm_adjacency(pos, cfg.comm.comm_radius_m)[robot]
        np.testing.assert_array_equal(view.cnn, perception_input(own, pos[robot], pos[neighbours], run.lam[last], cfg))
        np.testing.assert_array_equal(art.view.cnn[0].get_array(), view.cnn[0])
        np.testing.assert_array_equal(art.view.observed.get_array().mask, ~own.seen)
        fig_px = np.round(art.fig.get_size_inches() * 100).astype(int)
    finally:
        import matplotlib.pyplot as plt
        plt.close(art.fig)
    path = render.save_world(tmp_path / "world.png", scene, [0, last], robot, perception_input, dpi=100)
    assert _png(path) == (fig_px[1], fig_px[0])
    assert not list(tmp_path.glob(".*tmp*"))


def test_dead_robots_have_no_cell_and_no_edge():
    cfg, setup, episode = _episode()
    alive = render.Scene(render.RunRecords.from_steps(cfg, episode.records), setup.world.fields)
    run = alive.run
    live = run.live.copy()
    live[2:, 3] = False                                   # robot 3 dead from step 2
    scene = render.Scene(render.RunRecords(cfg, run.costs, run.lam, run.positions_m, live), setup.world.fields)
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots()
    try:
        art = render.draw_map(ax, scene, 12)
        _check_map(art, scene, 12)
        assert 3 not in art.cell_robots and 3 not in art.edge_pairs
        np.testing.assert_array_equal(np.column_stack(art.dead.get_data()), run.positions_m[12, [3]])
    finally:
        plt.close(fig)
    # a dead robot gets no observations: its maps stop at the last step it was live
    dead_maps = render.replay_maps(scene, 3, 12).seen
    np.testing.assert_array_equal(dead_maps, render.replay_maps(alive, 3, 1).seen)
    assert not np.array_equal(dead_maps, render.replay_maps(alive, 3, 12).seen)


def test_animation_frames_follow_the_records_and_the_gif_fallback(tmp_path, monkeypatch):
    import matplotlib
    cfg, setup, episode = _episode()
    run = render.RunRecords.from_steps(cfg, episode.records)
    scene = render.Scene(run, setup.world.fields)
    # the frames' data: the map and the cost curves up to each step, axes fixed to the whole run
    fig = render.animation_figure(scene, run.last_step)
    try:
        for step in (0, 5, run.last_step):
            render.update_map(fig.map, scene, step)
            render.update_costs(fig.costs, scene, step)
            _check_map(fig.map, scene, step)
            for m, line in enumerate(fig.costs.lines):
                np.testing.assert_array_equal(line.get_data()[1], run.costs[:step + 1, m])
            np.testing.assert_array_equal(fig.costs.max_line.get_data()[1], run.costs[:step + 1].max(axis=1))
            assert fig.costs.ax.get_xlim() == (0, run.last_step)
    finally:
        import matplotlib.pyplot as plt
        plt.close(fig.fig)
    # the GIF, forced while ffmpeg may be present
    path = render.animate(tmp_path, scene, "gif", every=2)
    assert path == tmp_path / "episode.gif" and render.frame_steps(12, 2) == [0, 2, 4, 6, 8, 10, 12]
    assert _gif(path) == (_animation_size(), 7)
    # auto: gif when ffmpeg is not there; mp4 refused then
    monkeypatch.setitem(matplotlib.rcParams, "animation.ffmpeg_path", str(tmp_path / "no_ffmpeg"))
    assert render.choose_format("auto") == "gif"
    with pytest.raises(render.RenderError, match="ffmpeg"):
        render.choose_format("mp4")
    monkeypatch.undo()
    assert render.choose_format("auto") == ("mp4" if HAVE_FFMPEG else "gif")
    assert render.frame_steps(500) == list(range(0, 501, 2)) and render.frame_steps(7, 3) == [0, 3, 6, 7]


@pytest.mark.skipif(not HAVE_FFMPEG, reason="ffmpeg not on PATH (the GIF fallback is tested above)")
def test_mp4_when_ffmpeg_is_present(tmp_path):
    cfg, setup, episode = _episode(steps=6)
    scene = render.Scene(render.RunRecords.from_steps(cfg, episode.records), setup.world.fields)
    path = render.animate(tmp_path, scene, "auto")
    assert path == tmp_path / "episode.mp4"
    assert _mp4(path) == (_animation_size(), 7)


# ---- the products -----------------------------------------------------------------------------------

def _script(*args, ok=True, env=None):
    r = subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=600, env=env)
    if ok:
        assert r.returncode == 0, r.stderr[-3000:]
    return r


def test_run_episode_writes_world_and_animation_and_render_redraws_it(tmp_path):
    out = tmp_path / "ep"
    r = _script("scripts/run_episode.py", "--config", str(TINY), "--controller", "dcvt", "--steps", "12",
                "--out", str(out), "--animate")
    kv = dict(item.split("=", 1) for item in r.stdout.split())
    assert Path(kv["world"]) == out / "world.png"
    assert _png(out / "world.png")[1] == 1200                            # 12 in at 100 dpi
    anim = out / ("episode.mp4" if HAVE_FFMPEG else "episode.gif")
    assert Path(kv["animation"]) == anim
    assert (_mp4(anim) if HAVE_FFMPEG else _gif(anim)) == (_animation_size(), 13)
    # the folder's records are the in-process episode's, at full precision
    _, _, episode = _episode()
    run = render.load_run(out)
    np.testing.assert_array_equal(run.positions_m, np.stack([r.positions_m for r in episode.records]))
    np.testing.assert_array_equal(run.costs, np.stack([r.costs for r in episode.records]))
    np.testing.assert_array_equal(run.lam, np.stack([r.lam for r in episode.records]))
    assert run.live.all() and run.title.startswith("dcvt, fair coverage")
    # redrawn by scripts/render.py: start and step 4, GIF of steps 0..4
    (out / "world.png").unlink()
    r = _script("scripts/render.py", str(out), "--step", "4", "--animate", "--format", "gif", "--no-progress")
    assert r.stdout.split() == ["steps=4", f"world={out / 'world.png'}", f"animation={out / 'episode.gif'}",
                                "frames=5"]
    assert _gif(out / "episode.gif") == (_animation_size(), 5)
    _png(out / "world.png")


@pytest.mark.ros
@pytest.mark.slow
def test_ros_run_folder_world_and_animation(tmp_path, small_config):
    from dual_coordinator.episode import Episode, EpisodeSetup
    from robot_node.perception import perception_input
    from robot_node.registry import make_controller
    from scripts.render import start_scene
    robots, steps = 4, 20
    out = tmp_path / "ros"
    shm_before = _shm()
    r = _launch(out, small_config, "dcvt", steps, extra=["--animate"], robots=robots)
    summary = _check_hygiene(out, shm_before, robots=robots)
    assert summary["start_picture"]["returncode"] == 0, (out / "logs" / "render.log").read_text()
    anim = out / ("episode.mp4" if HAVE_FFMPEG else "episode.gif")
    assert summary["world"] == str(out / "world.png") and summary["animation"] == str(anim)
    assert f"animation={anim}" in r.stdout
    assert (_mp4(anim) if HAVE_FFMPEG else _gif(anim)) == (_animation_size(), steps + 1)
    assert _png(out / "world.png")[1] == 1200

    run = render.load_run(out)
    assert run.last_step == steps and run.num_robots == robots and run.live.all()
    assert run.title.startswith("ROS stack: dcvt, fair coverage, N=4")
    scene = render.Scene.from_config(run)
    art = render.world_figure(scene, [0, steps], 2, perception_input)
    try:
        _check_map(art.maps[0], scene, 0, trails=False)
        _check_map(art.maps[1], scene, steps)
        view = art.view.view
    finally:
        import matplotlib.pyplot as plt
        plt.close(art.fig)
    # the lockstep run is the in-process episode (tests/test_stack_lockstep.py): so robot 2's replayed
    # maps from the folder are the maps robot 2 held
    cfg = load_config(out / "config.toml")
    episode = Episode(EpisodeSetup.make(cfg), make_controller("dcvt", cfg))
    episode.run()
    np.testing.assert_array_equal(run.positions_m, np.stack([r.positions_m for r in episode.records]))
    for name in ("importance", "seen", "boundary"):
        np.testing.assert_array_equal(getattr(view.maps, name), getattr(episode.robot_maps[2], name))
    # the start picture, drawn from config.toml before the nodes ran, is the recorded state 0
    start = start_scene(cfg).run
    np.testing.assert_array_equal(start.positions_m[0], run.positions_m[0])
    np.testing.assert_array_equal(start.lam[0], run.lam[0])
    np.testing.assert_array_equal(start.costs[0], run.costs[0])
    np.testing.assert_array_equal(start_scene(cfg).fields, scene.fields)

    # scripts/render.py redraws the folder: the GIF forced, --start draws one map
    r = _script("scripts/render.py", str(out), "--animate", "--format", "gif", "--every", "5", "--no-progress")
    assert "frames=5" in r.stdout.split()
    assert _gif(out / "episode.gif") == (_animation_size(), 5)
    wide = _png(out / "world.png")
    _script("scripts/render.py", str(out), "--start")
    assert _png(out / "world.png") == wide        # one map, centred: same figure size


# ---- bad input --------------------------------------------------------------------------------------

def _folder(tmp_path, rows=3):
    """A small valid run folder (tiny world, written the way run_episode.py writes it)."""
    from world_sim.config import dump_toml
    cfg, setup, episode = _episode(steps=rows - 1)
    d = tmp_path / "run"
    d.mkdir()
    (d / "config.toml").write_text(dump_toml(cfg))
    (d / "episode_exact.jsonl").write_text("".join(render.exact_row(r.step, r.costs, r.lam, r.positions_m) + "\n"
                                                   for r in episode.records))
    return d


def _bad(capsys, argv, match):
    from scripts.render import main
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("render: error:") and match in err[0], err


def test_bad_run_folders_and_options_are_one_line_exit_2(tmp_path, capsys):
    d = _folder(tmp_path)
    rows = (d / "episode_exact.jsonl").read_text().splitlines()
    _bad(capsys, [str(tmp_path / "missing")], "does not exist")
    (tmp_path / "file").write_text("x")
    _bad(capsys, [str(tmp_path / "file")], "is a file")
    _bad(capsys, [str(d), "--step", "3"], "--step 3 is not in the records (0..2)")
    _bad(capsys, [str(d), "--robot", "4"], "--robot 4 is not in the run (0..3)")
    _bad(capsys, [str(d), "--fps", "0"], "--fps")
    _bad(capsys, [str(d), "--fps", "nan"], "--fps")
    _bad(capsys, [str(d), "--every", "0", "--animate"], "--every")
    _bad(capsys, [str(d), "--start", "--animate"], "--start")
    def row0(**changes):
        return json.dumps(json.loads(rows[0]) | changes) + "\n"
    cases = {
        "a row in the middle is not JSON": (rows[0] + "\n{oops\n" + rows[2] + "\n", ":2: not a JSON row"),
        "a row of another step": (rows[0] + "\n" + rows[2] + "\n", "step 2 where step 1 was due"),
        "too few positions": (row0(positions_m=[1.0] * 7), "positions_m must be 8 finite numbers"),
        "a NaN cost": (row0(costs=[float("nan"), 1.0]), "costs must be 2 finite numbers"),
        "text for lambda": (row0(**{"lambda": ["a", "b"]}), "lambda must be numbers"),
        "not an object": ("[1, 2]\n", "JSON object"),
        "a missing key": (json.dumps({k: v for k, v in json.loads(rows[0]).items() if k != "costs"}) + "\n",
                          "row lacks costs"),
        "empty": ("", "holds no row"),
        "a robot out of range": (row0(live=[0, 9]), "live must be robot indices in 0..3"),
        "another run's row": (row0(run_id=5), None),
    }
    for name, (text, match) in cases.items():
        (d / "episode_exact.jsonl").write_text(text)
        if match is None:                  # an in-process folder has no run id: any row's is accepted
            assert render.load_run(d).last_step == 0, name
            continue
        _bad(capsys, [str(d)], match)
    cfg_text = (d / "config.toml").read_text()
    (d / "config.toml").write_text(cfg_text.replace("run_id = 0", "run_id = 7"))
    (d / "episode_exact.jsonl").write_text(row0(run_id=5))
    _bad(capsys, [str(d)], "run id 5 is not this run's (7, config.toml)")
    (d / "config.toml").write_text(cfg_text)
    (d / "episode_exact.jsonl").unlink()
    _bad(capsys, [str(d)], "episode_exact.jsonl does not exist")
    (d / "config.toml").write_bytes(b"\x00\xff binary")
    _bad(capsys, [str(d), "--start"], "config.toml")
    (d / "config.toml").unlink()
    _bad(capsys, [str(d)], "config.toml does not exist")
    assert not (d / "world.png").exists()                   # refused before anything is written


def test_a_row_cut_short_is_left_out_and_mp4_without_ffmpeg_is_refused(tmp_path, capsys):
    d = _folder(tmp_path, rows=4)
    text = (d / "episode_exact.jsonl").read_text()
    (d / "episode_exact.jsonl").write_text(text[:-30])      # the writer killed mid-row
    assert render.load_run(d).last_step == 2
    # a missing ffmpeg is no traceback either (subprocess: PATH without it)
    r = _script("scripts/render.py", str(d), "--animate", "--format", "mp4", ok=False,
                env={"PATH": str(tmp_path), "PYTHONPATH": str(REPO)})
    assert r.returncode == 2 and r.stderr.strip().startswith("render: error: mp4 needs ffmpeg"), r.stderr
    assert "Traceback" not in r.stderr and not (d / "world.png").exists()
    r = _script("scripts/run_episode.py", "--config", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o"),
                ok=False)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"run_episode: error: config file '{tmp_path / 'none.toml'}' does not exist"]
    assert not (tmp_path / "o").exists()


def test_animate_is_a_launcher_only_flag(tmp_path):
    from scripts.swarm.launch_description import LAUNCHER_ONLY, launch_arguments, spec_argv
    from scripts.swarm.spec import RUN_FILES, LaunchSpec
    spec = LaunchSpec(4, 5, "dcvt", "fair", str(tmp_path), animate=True)
    assert "--animate" in spec.argv() and LaunchSpec.from_argv(spec.argv()).animate
    assert "animate" in LAUNCHER_ONLY and "animate" not in [a[0] for a in launch_arguments()]
    with pytest.raises(RuntimeError, match="unknown launch argument 'animate'"):
        spec_argv({"animate": "true"})
    assert {"world.png", "episode.mp4", "episode.gif"} <= set(RUN_FILES)      # --overwrite removes them
