"""scripts/sweep.py and scripts/executor.py: a tiny sweep on the local pool and on a real Dask cluster
(a `dask scheduler` and `dask worker` processes on 127.0.0.1, stopped by PID), resumption, the
model key, bad input; the measures; position noise in the in-process episode."""
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import psutil
import pytest

from world_sim.config import ConfigError, load_config

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "data" / "tiny.toml"
DASK = Path(sys.executable).parent / "dask"
STEPS = 20
PARALLEL_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def tiny_experiment(path: Path, controllers=("ccvt", "lpac")) -> Path:
    """2 settings x 2 seeds x the controllers, 20 steps, on tests/data/tiny.toml's world."""
    over = {f"{sec}.{k}": v for sec, table in tomllib.loads(TINY.read_text()).items() for k, v in table.items()}
    over |= {"episode.num_steps": STEPS, "dual.period_steps": 5}
    lines = ['name = "tiny"', "number = 99", 'title = "tiny sweep"', 'report = "table"', 'paper_ref = "test"',
             f"controllers = {json.dumps(list(controllers))}", "envs = 2", "first_seed = 0", "", "[config]"]
    lines += [f'"{k}" = {json.dumps(v)}' for k, v in over.items()]
    for n in (4, 6):
        lines += ["", "[[settings]]", f'name = "n{n}"', 'group = "robots"', f"value = {n}",
                  f'config = {{ "robots.num_robots" = {n} }}', "paper = { ccvt_avg_max = 1.0, lpac_avg_max = 0.5 }"]
    path.write_text("\n".join(lines) + "\n")
    return path


def random_model(path: Path, seed: int) -> Path:
    import torch
    from robot_node.lpac import LpacPolicy
    torch.manual_seed(seed)
    policy = LpacPolicy.new(load_config(TINY))
    policy.net.action_std.fill_(10.0)          # actions mostly saturate: the robots move
    policy.save(path)
    return path


def sweep(tmp: Path, *args, check=True):
    env = os.environ | PARALLEL_ENV | {"TMPDIR": str(tmp / "tmp")}       # shared model copies stay in tmp
    (tmp / "tmp").mkdir(exist_ok=True)
    out = subprocess.run([sys.executable, "scripts/sweep.py", *map(str, args)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    if check:
        assert out.returncode == 0, out.stderr[-3000:]
    return out


def last_kv(out) -> dict:
    """The sweep's last line as {key: value}."""
    text = out if isinstance(out, str) else out.stdout
    return dict(item.split("=", 1) for item in text.strip().splitlines()[-1].split())


def results(out_dir: Path) -> dict:
    """{relative path: {array name: array}} of every result, its run time left out."""
    got = {}
    for f in sorted((out_dir / "results").rglob("*.npz")):
        with np.load(f) as z:
            got[str(f.relative_to(out_dir))] = {k: z[k] for k in z.files if k != "seconds"}
    return got


def assert_same(a: dict, b: dict):
    assert a.keys() == b.keys() and a
    for name in a:
        for k in a[name]:
            assert np.array_equal(a[name][k], b[name][k]), (name, k)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny")
    return {"dir": d, "experiment": tiny_experiment(d / "tiny.toml"), "model": random_model(d / "model.pt", 0)}


@pytest.fixture(scope="module")
def local_run(tiny):
    out = tiny["dir"] / "local"
    kv = last_kv(sweep(tiny["dir"], tiny["experiment"], "--model", tiny["model"], "--workers", "1", "--out", out))
    assert kv["jobs"] == "8" and kv["ran"] == "8" and kv["resumed"] == "0"
    return out


# -- a real Dask cluster on 127.0.0.1 --------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cluster:
    """`dask scheduler` and `dask worker` processes; each one stopped by its PID."""

    def __init__(self, tmp: Path):
        self.tmp, self.procs, self.workers = tmp, [], {}
        self.env = os.environ | PARALLEL_ENV | {"TMPDIR": str(tmp)}
        port = free_port()
        self.address = f"tcp://127.0.0.1:{port}"
        self._start("scheduler", [str(DASK), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                  "--no-dashboard", "--no-show"])

    def _start(self, name, argv):
        log = open(self.tmp / f"{name}.log", "w")
        p = subprocess.Popen(argv, env=self.env, stdout=log, stderr=subprocess.STDOUT, cwd=self.tmp)
        log.close()
        self.procs.append(p)
        return p

    def add_worker(self, name: str) -> subprocess.Popen:
        # --no-nanny: the worker is this very process, so killing its PID kills the worker (no restart)
        p = self._start(name, [str(DASK), "worker", self.address, "--name", name, "--nthreads", "1", "--no-nanny",
                               "--host", "127.0.0.1", "--no-dashboard", "--local-directory", str(self.tmp)])
        self.workers[name] = p
        return p

    def wait_for(self, names, timeout_s=120.0):
        from distributed import Client
        with Client(self.address, timeout="60s") as client:
            deadline = time.monotonic() + timeout_s
            while {w["name"] for w in client.scheduler_info()["workers"].values()} < set(names):
                assert time.monotonic() < deadline, f"workers {names} did not register"
                time.sleep(0.2)

    def stop(self):
        tree = []
        for p in self.procs:
            try:
                tree += [p.pid] + [c.pid for c in psutil.Process(p.pid).children(recursive=True)]
            except psutil.NoSuchProcess:
                pass
        for p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)
        alive = [pid for pid in tree if psutil.pid_exists(pid) and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE]
        assert not alive, f"left running: {alive}"


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("dask"))
    try:
        c.add_worker("w0")
        c.add_worker("w1")
        c.wait_for({"w0", "w1"})
        yield c
    finally:
        c.stop()


def test_dask_cluster_gives_the_local_pool_results_bit_for_bit(tiny, local_run, cluster):
    out = tiny["dir"] / "dask"
    kv = last_kv(sweep(tiny["dir"], tiny["experiment"], "--model", tiny["model"], "--scheduler", cluster.address,
                       "--out", out))
    assert kv["ran"] == "8"
    assert_same(results(local_run), results(out))
    assert (out / "tiny" / "table.csv").read_text() == (local_run / "tiny" / "table.csv").read_text()
    assert (out / "tiny" / "ratio_curves.png").stat().st_size > 0


def test_killing_a_worker_mid_sweep_loses_no_job(tiny, local_run, cluster):
    from distributed import Client
    victim = cluster.add_worker("victim")
    cluster.wait_for({"w0", "w1", "victim"})
    out = tiny["dir"] / "killed"
    env = os.environ | PARALLEL_ENV | {"TMPDIR": str(cluster.tmp)}
    run = subprocess.Popen([sys.executable, "scripts/sweep.py", str(tiny["experiment"]), "--model", str(tiny["model"]),
                            "--scheduler", cluster.address, "--out", str(out)], cwd=ROOT, env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with Client(cluster.address, timeout="60s") as client:
            deadline = time.monotonic() + 120
            while True:       # kill it while it holds a job: that job must be run again elsewhere
                names = {a: w["name"] for a, w in client.scheduler_info()["workers"].items()}
                busy = [a for a, keys in client.processing().items() if keys and names.get(a) == "victim"]
                if busy:
                    break
                assert run.poll() is None and time.monotonic() < deadline, "the victim never got a job"
                time.sleep(0.01)
            written = len(list((out / "results").rglob("*.npz"))) if out.exists() else 0
            victim.kill()
            victim.wait(timeout=10)
        assert written < 8, "the sweep had finished before the kill"
        stdout, stderr = run.communicate(timeout=300)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 0, stderr[-3000:]
    assert last_kv(stdout)["ran"] == "8"
    assert_same(results(local_run), results(out))


def test_rerun_runs_nothing_and_a_new_model_reruns_only_the_lpac_jobs(tiny, local_run, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(local_run, out)
    model = shutil.copy(tiny["model"], tmp_path / "copy.pt")     # the key is the content, not the path
    before = {f: f.stat().st_mtime_ns for f in (out / "results").rglob("*.npz")}
    doc = tmp_path / "docs" / "experiments.md"
    doc.parent.mkdir()
    doc.write_text("# Experiments\n\nbefore\n<!-- sweep:tiny -->\nnot run yet\n<!-- /sweep:tiny -->\nafter\n")
    again = sweep(tmp_path, tiny["experiment"], "--model", model, "--workers", "1", "--out", out, "--docs", doc)
    assert "jobs to run" not in again.stdout
    assert last_kv(again)["ran"] == "0" and last_kv(again)["resumed"] == "8"
    assert {f: f.stat().st_mtime_ns for f in (out / "results").rglob("*.npz")} == before
    # --docs: the table and the plots between the experiment's markers, the rest of the file kept
    text = doc.read_text()
    table = (out / "tiny" / "table.md").read_text().splitlines()
    header = next(line for line in table if line.startswith("| "))
    assert text.startswith("# Experiments\n\nbefore\n<!-- sweep:tiny -->") and text.endswith("<!-- /sweep:tiny -->\nafter\n")
    assert header in text and "not run yet" not in text
    pngs = sorted(p.name for p in (out / "tiny").glob("*.png"))
    assert pngs and all(f"(img/experiments/tiny_{n})" in text and (doc.parent / "img" / "experiments" / f"tiny_{n}").is_file()
                        for n in pngs)

    random_model(Path(model), seed=1)                            # the same file, new weights
    kv = last_kv(sweep(tmp_path, tiny["experiment"], "--model", model, "--workers", "1", "--out", out))
    assert kv["ran"] == "4" and kv["resumed"] == "4"
    after = {f: f.stat().st_mtime_ns for f in (out / "results").rglob("*.npz")}
    assert {f: t for f, t in after.items() if f in before} == before          # nothing rewritten
    new = sorted(f.name for f in set(after) - set(before))
    assert len(new) == 4 and all(n.startswith("lpac_") for n in new)
    table = (out / "tiny" / "table.csv").read_text()
    assert table != (local_run / "tiny" / "table.csv").read_text()         # the report uses the new model's runs


def test_evaluate_and_dataset_generation_give_the_same_files_on_dask(cluster, tmp_path):
    ev = ["scripts/evaluate.py", "--config", str(TINY), "--envs", "2", "--robots", "4", "--fields", "2", "--steps",
          "6", "--controllers", "clairvoyant,ccvt"]
    gen = ["scripts/generate_dataset.py", "--config", str(TINY), "--envs", "2", "--robots", "4", "--fields", "1",
           "--gaussians", "2", "--steps", "8", "--sample-every", "4"]
    env = os.environ | PARALLEL_ENV
    for argv, outputs in ((ev, "results/*.npz"), (gen, "shard_*.npz")):
        runs = {}
        for where, extra in (("local", ["--workers", "1"]), ("dask", ["--scheduler", cluster.address])):
            d = tmp_path / f"{Path(argv[0]).stem}_{where}"
            r = subprocess.run([sys.executable, *argv, *extra, "--out", str(d)], cwd=ROOT, env=env,
                               capture_output=True, text=True, timeout=300)
            assert r.returncode == 0, r.stderr[-3000:]
            runs[where] = {f.relative_to(d): dict(np.load(f)) for f in sorted(d.glob(outputs))}
        assert runs["local"].keys() == runs["dask"].keys() and len(runs["local"]) >= 2
        for name, arrays in runs["local"].items():
            for k, v in arrays.items():
                assert k == "seconds" or np.array_equal(v, runs["dask"][name][k]), (name, k)


def test_bad_input_is_one_line_before_anything_is_written(tiny, tmp_path):
    out = tmp_path / "never"
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text("name = \n")
    bad_key = tiny_experiment(tmp_path / "badkey.toml")
    bad_key.write_text(bad_key.read_text().replace('"robots.num_robots" = 4', '"robots.num_robot" = 4'))
    bad_ctrl = tiny_experiment(tmp_path / "badctrl.toml", controllers=("ccvt", "cvt"))
    a_file = tmp_path / "file"
    a_file.write_text("x")
    cases = [
        (["nope"], "unknown experiment 'nope'"),
        ([tiny["experiment"], "--scheduler", "127.0.0.1:8786"], "--scheduler: expected tcp://HOST:PORT"),
        ([tiny["experiment"], "--model", tiny["model"], "--scheduler", f"tcp://127.0.0.1:{free_port()}",
          "--connect-timeout-s", "1"],
         "no Dask scheduler answered within 1 s"),
        ([tiny["experiment"], "--model", tmp_path / "missing.pt"], "missing.pt' does not exist"),
        ([tiny["experiment"]], "was built for another config"),           # the shipped model, the tiny world
        ([bad_toml], "not valid TOML"),
        ([bad_key], "setting 'n4': unknown config key 'robots.num_robot'"),
        ([bad_ctrl], "controllers ['ccvt', 'cvt'] must be a list of"),
        ([tiny["experiment"], "--model", tiny["model"], "--envs", "0"], "--envs must be >= 1"),
        ([tiny["experiment"], "--model", tiny["model"], "--workers", "zero"], "invalid int value"),
        ([tiny["experiment"], "--model", tiny["model"], "--docs", a_file], "--docs: "),        # no markers
        ([tiny["experiment"], "--model", tiny["model"], "--docs", tmp_path / "none.md"], "--docs: "),
    ]
    for argv, message in cases:
        r = sweep(tmp_path, *argv, "--out", out, check=False)
        assert r.returncode != 0 and message in r.stderr, (argv, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert not out.exists(), argv
    r = sweep(tmp_path, tiny["experiment"], "--model", tiny["model"], "--out", a_file, check=False)
    assert r.returncode != 0 and "is a file, not a folder" in r.stderr and a_file.read_text() == "x"


# -- the measures ----------------------------------------------------------------------------------
def test_measures_both_ratios_intervals_and_the_two_steps():
    from scripts.sweep_measures import final_max, mean_interval, paired_ratio, time_avg_max
    costs = np.array([[5.0, 5.0], [1.0, 2.0], [3.0, 1.0]])
    assert final_max(costs) == 3.0 and time_avg_max(costs) == 2.5          # state 0 left out of the average
    r = paired_ratio(np.array([1.0, 4.0]), np.array([1.0, 2.0]))
    assert r["ratio_of_averages"] == pytest.approx(5 / 3) and r["mean_of_ratios"] == pytest.approx(1.5)
    assert r["ratio_of_averages_lo"] <= r["ratio_of_averages"] <= r["ratio_of_averages_hi"]
    assert r["mean_of_ratios_lo"] == pytest.approx(1.0) and r["mean_of_ratios_hi"] == pytest.approx(2.0)
    assert r["a_better"] == 0 and r["b_better"] == 1
    x = np.random.default_rng(3).normal(1.0, 0.2, 40)
    assert mean_interval(x) == mean_interval(x)                              # fixed bootstrap seed
    m, lo, hi = mean_interval(x)
    assert lo < m < hi and hi - lo < 0.2


def test_every_experiment_file_loads_with_its_paper_figures():
    from scripts import sweep as sw
    exps = [sw.load_experiment(p) for p in sw.resolve_names(["all"])]
    assert [e.number for e in exps] == [1, 2, 3, 4, 5, 6, 7]
    assert {e.report for e in exps} == set(sw.REPORTS)
    table = exps[1]
    assert len(table.settings) == 15 and len({sw.config_digest(s.cfg) for s in table.settings}) == 14
    assert all({"ccvt_best", "lpac_best", "ccvt_avg_max", "lpac_avg_max"} <= set(s.row["paper"]) for s in table.settings)
    sizes = [s.cfg.world.size_m for s in exps[3].settings]
    robots = [s.cfg.robots.num_robots for s in exps[3].settings]
    assert np.allclose(np.array(sizes) / 1024, np.sqrt(np.array(robots) / 32), rtol=1e-3)   # the density of 32 on 1024 m
    # the 32-robot default is one set of jobs for experiments 1, 2, 3, 6 and 7
    default = sw.config_digest(load_config(None, {"dual.formulation": "fair"}))
    assert all(default in {sw.config_digest(s.cfg) for s in exps[i].settings} for i in (0, 1, 2, 5, 6))


def test_the_key_covers_what_an_episode_reads_and_survives_added_options():
    from scripts import result_key as rk
    from world_sim.config import flatten
    fair = {"dual.formulation": "fair"}
    base = load_config(None, fair)
    digest = rk.config_digest(base)
    # pinned: a new config key fails here until it is added to ADDED_KEYS_LEGACY_VALUE (or the
    # change of every key is meant), so finished sweep results are not orphaned by accident
    assert digest == "a4bd45ef51f3075ac96c8feb011177ff220ace5de8b093a456dde791467b74fb"
    assert rk.config_digest(load_config(None, fair | {"runtime.gnn_mode": "delayed", "runtime.rate_hz": 5.0,
                                                       "runtime.beacon_mode": "all"})) == digest
    assert set(rk.digest_items(base)) == {k for k in flatten(base)
                                          if not k.startswith("runtime.")} - set(rk.ADDED_KEYS_LEGACY_VALUE)
    for over in ({"cvt.empty_cell_rule": "geometric_centroid"}, {"cvt.expert_empty_cell_rule": "geometric_centroid"},
                 {"sensing.fine_map_px": 32}, {"robots.position_noise_std_m": 1.0}, {"episode.num_steps": 499}):
        assert rk.config_digest(load_config(None, fair | over)) != digest, over


def test_jobs_run_environment_by_environment_across_experiments():
    from scripts import sweep as sw
    jobs = sw.expand([sw.load_experiment(p) for p in sw.resolve_names(["all"])], "m" * 64)
    order = sw.run_order(jobs, list(jobs))
    ranks = [jobs[k]["env_index"] for k in order]
    assert ranks == sorted(ranks) and ranks[0] == 0
    first_round = [k for k in order if jobs[k]["env_index"] == 0]
    assert {k.seed for k in first_round} == {0, 72}          # seed 72: the case study's one environment
    assert len({k.config_sha256 for k in first_round}) == len({k.config_sha256 for k in jobs})   # every setting
    costs = [sw.job_cost(jobs[k]) for k in first_round]
    assert costs == sorted(costs, reverse=True)


def test_lpac_may_run_with_another_radius_only_when_named(tiny):
    from robot_node.lpac import CheckpointError, LpacPolicy
    cfg = load_config(TINY, {"comm.comm_radius_m": 60.0})
    with pytest.raises(CheckpointError, match="comm.comm_radius_m"):
        LpacPolicy.load(tiny["model"], cfg)
    assert LpacPolicy.load(tiny["model"], cfg, ("comm.comm_radius_m",)).cfg.comm.comm_radius_m == 60.0
    with pytest.raises(CheckpointError, match="cannot differ"):
        LpacPolicy.load(tiny["model"], load_config(TINY), ("model.gnn_hidden_dim",))


# -- position noise in the in-process episode -------------------------------------------------------
def test_position_noise_shifts_what_robots_see_not_the_world():
    from dual_coordinator.episode import Episode, EpisodeSetup
    from robot_node.registry import make_controller
    from world_sim.sensing import position_to_pixel
    from world_sim.world import comm_adjacency

    def episode(sigma, seed=2):
        cfg = load_config(TINY, {"robots.position_noise_std_m": sigma, "episode.num_steps": 8})
        return Episode(EpisodeSetup.make(cfg, seed=seed), make_controller("dcvt", cfg))

    exact, noisy = episode(0.0), episode(5.0)
    assert exact.noise.exact and exact.noise.estimate(exact.positions) is exact.positions     # nothing drawn
    np.testing.assert_array_equal(exact.records[0].costs, noisy.records[0].costs)           # scored at the truth
    cfg = noisy.cfg
    true_px = position_to_pixel(noisy.positions, cfg.world.resolution_m_per_px, cfg.world.size_px)
    believed_px = noisy.noise.pixels(noisy.believed)
    assert (true_px != believed_px).any()
    half = cfg.sensing.sensor_window_px // 2
    for i in range(len(true_px)):            # each robot's map holds its window where it believes it is
        seen = noisy.robot_maps[i].seen
        rows, cols = np.nonzero(seen)
        assert (cols.min(), rows.min()) == tuple(np.maximum(believed_px[i] - half, 0))
    view = noisy.view()
    np.testing.assert_array_equal(view.positions_m, noisy.believed)
    np.testing.assert_array_equal(view.adjacency, comm_adjacency(noisy.positions, cfg.comm.comm_radius_m))
    a, b = episode(5.0).run(), episode(5.0).run()                    # the noise is the seed's: reproducible
    assert all(np.array_equal(x.costs, y.costs) and np.array_equal(x.positions_m, y.positions_m) for x, y in zip(a, b))
    c = episode(5.0, seed=3).run()
    assert not np.array_equal(a[-1].positions_m, c[-1].positions_m)
    assert not np.array_equal(a[-1].costs, exact.run()[-1].costs)


def test_position_noise_is_refused_on_the_ros_stack():
    from world_sim.position_noise import refuse_on_ros
    from world_sim.sim_core import SimCore
    cfg = load_config(TINY, {"robots.position_noise_std_m": 1.0})
    with pytest.raises(ConfigError, match="in-process episode only"):
        refuse_on_ros(cfg)
    with pytest.raises(ConfigError, match="robots.position_noise_std_m"):
        SimCore(cfg, run_id=1, now=0.0)
    refuse_on_ros(load_config(TINY))


def _as_a_background_job():
    """What `nohup CMD &` from a script leaves a process: SIGINT and SIGHUP ignored."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)


def _worker_importing(pid: int) -> bool:
    """Whether a pool worker of ``pid`` has started Python (it catches SIGINT) and so imports the
    sweep's modules, which takes it a second or more."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            if ppid != pid or b"spawn_main" not in (stat.parent / "cmdline").read_bytes():
                continue
            caught = next(ln for ln in (stat.parent / "status").read_text().splitlines() if ln.startswith("SigCgt:"))
            if int(caught.split()[1], 16) & (1 << (signal.SIGINT - 1)):
                return True
        except (OSError, IndexError, ValueError, StopIteration):
            continue                             # a process that ended meanwhile
    return False


@pytest.mark.parametrize("how", ["ctrl_c_to_the_group", "ctrl_c_while_the_workers_import",
                                 "sigterm_to_a_background_sweep"])
def test_ctrl_c_stops_the_sweep_in_one_line_and_a_rerun_finishes_it(tiny, local_run, tmp_path, how):
    """SIGINT to the sweep (as Ctrl-C sends to its process group), also while its workers are still
    importing, or SIGTERM to the PID of a sweep started in the background (SIGINT ignored): no
    traceback, status 130 or 143, the jobs it had finished kept, its workers gone; the rerun runs
    only the rest and equals the whole run."""
    import signal
    out = tmp_path / "out"
    (tmp_path / "tmp").mkdir()
    env = os.environ | PARALLEL_ENV | {"TMPDIR": str(tmp_path / "tmp")}
    background = how == "sigterm_to_a_background_sweep"
    run = subprocess.Popen([sys.executable, "scripts/sweep.py", str(tiny["experiment"]), "--model", str(tiny["model"]),
                            "--workers", "2", "--out", str(out)], cwd=ROOT, env=env, start_new_session=True,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           preexec_fn=_as_a_background_job if background else None)
    try:
        deadline = time.monotonic() + 240
        if how == "ctrl_c_while_the_workers_import":
            def ready():
                return _worker_importing(run.pid)
        else:
            def ready():
                return (out / "results").exists() and list((out / "results").rglob("*.npz"))
        while not ready():
            assert run.poll() is None and time.monotonic() < deadline, run.communicate()[1][-3000:]
            time.sleep(0.01)
        if background:
            os.kill(run.pid, signal.SIGTERM)      # `kill PID`: the sweep alone, it stops its workers
        else:
            os.killpg(run.pid, signal.SIGINT)     # the whole group, as a terminal's Ctrl-C does
        stdout, stderr = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
            run.wait()
    kept = len(list((out / "results").rglob("*.npz")))
    if run.returncode == 0:
        pytest.skip("the sweep finished before the interrupt reached it")
    assert run.returncode == (143 if background else 130), stderr[-3000:]
    assert "Traceback" not in stderr, stderr[-3000:]
    assert f"interrupted ({'SIGTERM' if background else 'SIGINT'}):" in stderr, stderr[-3000:]
    assert "rerun the same command to resume" in stderr
    deadline = time.monotonic() + 20              # no worker of the group is left (they may take a moment)
    while _group_alive(run.pid):
        assert time.monotonic() < deadline, subprocess.run(["ps", "-o", "pid,stat,args", "-g", str(run.pid)],
                                                           capture_output=True, text=True).stdout
        time.sleep(0.1)
    kv = last_kv(sweep(tmp_path, tiny["experiment"], "--model", tiny["model"], "--workers", "1", "--out", out))
    assert int(kv["resumed"]) == kept and int(kv["ran"]) == 8 - kept
    assert_same(results(local_run), results(out))


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True
