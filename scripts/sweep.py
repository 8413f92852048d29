"""Every experiment of the paper as one resumable sweep of in-process episodes, local or on Dask.

An experiment is a file of scripts/experiments/ (settings, controllers, seeds and the paper's own
figures).  The sweep expands the experiments it is given into episode jobs, one per (setting,
seed, controller); a job's result is keyed by the setting's whole config (its SHA-256), the seed,
the controller and, for LPAC, the model file's SHA-256, so a new model re-runs only the LPAC jobs
and two experiments that share a setting share its episodes.  Results are written to
OUT/results/ as they finish; a rerun runs only what is missing.  Then each experiment gets
OUT/<name>/table.md and table.csv (the paper's figures beside ours) and a plot drawn like the
paper's (PNG, with its data as CSV).

    python scripts/sweep.py fair_coverage                        # experiment 1, local processes
    python scripts/sweep.py all --out runs/sweep                 # all seven
    python scripts/sweep.py 2 --envs 2 --steps 20 --out runs/sweep_smoke --workers 1   # smoke size
    python scripts/sweep.py all --scheduler tcp://10.0.0.5:8786  # on a Dask cluster

EXPERIMENT is a name (fair_coverage), a number (1-7), a path to an experiment TOML, or "all".
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # one BLAS thread per worker process

import argparse
import json
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_node.lpac import GENERALIZATION_KEYS  # noqa: E402
from robot_node.model_files import DEFAULT_VARIANT  # noqa: E402
from robot_node.registry import CONTROLLER_NAMES, DEFAULT_MODEL  # noqa: E402
from scripts.executor import (ExecutorError, check_scheduler, local_copy, make_executor, run_writing,
                              share_file)  # noqa: E402
from scripts.result_key import config_digest  # noqa: E402
from world_sim.atomic_file import folder_problem, write_npz_atomic  # noqa: E402
from world_sim.config import Config, ConfigError, config_from_flat, dump_toml, flatten, load_config  # noqa: E402

# -- configuration --------------------------------------------------------------------------------
EXPERIMENTS_DIR = Path(__file__).resolve().parent / "experiments"
REPORTS = ("curves", "table", "grid", "scaling", "constrained", "case_study", "noise")
TOP_KEYS = {"name", "number", "title", "report", "paper_ref", "controllers", "envs", "first_seed",
            "lpac_may_differ_in", "config", "settings", "paper"}
REQUIRED = ("name", "number", "title", "report", "paper_ref", "controllers", "envs", "first_seed", "settings")
# Relative cost of one step of each controller at 32 robots on 1024 m (bench_episode): only the
# order of the jobs uses it, slowest first, so that no worker idles at the end on a long job.
STEP_COST = {"lpac": 4.0, "lpac_delayed": 4.0, "lpac_staged": 6.0, "lpac_delayed_staged": 6.0,   # staged: 99, 108
             "dcvt": 2.0, "sfcc": 1.3, "ccvt": 1.0, "clairvoyant": 0.3}          # ms/step at 32 robots, lpac 70


class SweepError(ValueError):
    """A bad option or experiment file: reported in one line before anything is written."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):              # one line, not usage + error
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser():
    ap = _Parser(prog="sweep.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("experiments", nargs="+", metavar="EXPERIMENT")
    ap.add_argument("--out", default="runs/sweep", help="results/ (shared by all experiments) and one folder per experiment")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local processes (without --scheduler)")
    ap.add_argument("--scheduler", default=None, help="tcp://HOST:PORT of a Dask scheduler (default: local processes)")
    ap.add_argument("--model", default=None, help=f"LPAC model: a shipped variant or a checkpoint file (default: "
                    f"{DEFAULT_VARIANT}, {DEFAULT_MODEL.name})")
    ap.add_argument("--envs", type=int, default=None, help="environments per setting instead of the file's (smoke runs)")
    ap.add_argument("--steps", type=int, default=None, help="episode steps instead of 500 (smoke runs)")
    ap.add_argument("--connect-timeout-s", type=float, default=20.0, help="how long to wait for --scheduler to answer")
    ap.add_argument("--report-only", action="store_true", help="write the tables and plots from the results there")
    ap.add_argument("--list", action="store_true", help="print each experiment's jobs (to run / done) and stop")
    ap.add_argument("--docs", default=None, help="also put every table and plot between the experiment's "
                    "<!-- sweep:NAME --> markers of this markdown file (docs/experiments.md)")
    return ap


# -- experiments as data ---------------------------------------------------------------------------
@dataclass
class Setting:
    name: str
    cfg: Config
    row: dict                           # the file's entry: labels, values, the paper's figures


@dataclass
class Experiment:
    name: str
    number: int
    title: str
    report: str
    paper_ref: str
    controllers: list
    envs: int
    first_seed: int
    may_differ: tuple
    settings: list
    paper: dict
    path: Path

    @property
    def seeds(self) -> list[int]:
        return list(range(self.first_seed, self.first_seed + self.envs))


def experiment_files() -> list[Path]:
    return sorted(EXPERIMENTS_DIR.glob("e*_*.toml"))


def resolve_names(names: list[str]) -> list[Path]:
    files = experiment_files()
    by_name, by_number = {}, {}
    for f in files:
        data = tomllib.loads(f.read_text())
        by_name[data["name"]] = f
        by_number[str(data["number"])] = f
    out = []
    for name in names:
        if name == "all":
            out += files
        elif name in by_name:
            out.append(by_name[name])
        elif name in by_number:
            out.append(by_number[name])
        elif name.endswith(".toml"):
            if not Path(name).is_file():
                raise SweepError(f"experiment file '{name}' does not exist")
            out.append(Path(name))
        else:
            raise SweepError(f"unknown experiment {name!r} (known: {', '.join(by_name)}, 1-{len(files)}, a .toml "
                             f"file or all)")
    return list(dict.fromkeys(p.resolve() for p in out))


def load_experiment(path: Path, envs: int | None = None, steps: int | None = None) -> Experiment:
    """Read and check an experiment file; every setting's config is built (and checked) here."""
    where = f"experiment file '{path}'"
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepError(f"{where}: unreadable ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{where}: not valid TOML: {exc}") from None
    unknown = sorted(set(data) - TOP_KEYS)
    missing = [k for k in REQUIRED if k not in data]
    if unknown or missing:
        raise SweepError(f"{where}: " + "; ".join(([f"unknown keys {unknown}"] if unknown else [])
                                                  + ([f"missing keys {missing}"] if missing else [])))
    if data["report"] not in REPORTS:
        raise SweepError(f"{where}: report {data['report']!r} is not one of {list(REPORTS)}")
    controllers = data["controllers"]
    if not isinstance(controllers, list) or not controllers or any(c not in CONTROLLER_NAMES for c in controllers):
        raise SweepError(f"{where}: controllers {controllers!r} must be a list of {list(CONTROLLER_NAMES)}")
    for key in ("envs", "first_seed"):
        if not isinstance(data[key], int) or isinstance(data[key], bool) or data[key] < (1 if key == "envs" else 0):
            raise SweepError(f"{where}: {key} must be an integer >= {1 if key == 'envs' else 0}, got {data[key]!r}")
    may_differ = tuple(data.get("lpac_may_differ_in", ()))
    if not set(may_differ) <= set(GENERALIZATION_KEYS):
        raise SweepError(f"{where}: lpac_may_differ_in {list(may_differ)} must be among {list(GENERALIZATION_KEYS)}")
    base = dict(data.get("config", {}))
    if steps is not None:
        base["episode.num_steps"] = steps
    settings, seen = [], {}
    if not isinstance(data["settings"], list) or not data["settings"]:
        raise SweepError(f"{where}: settings must be a non-empty list of tables ([[settings]])")
    for i, row in enumerate(data["settings"]):
        name = row.get("name") if isinstance(row, dict) else None
        if not isinstance(name, str) or not name:
            raise SweepError(f"{where}: settings[{i}] has no name")
        over = dict(base) | dict(row.get("config", {}))
        if steps is not None:
            over["episode.num_steps"] = steps
        try:
            cfg = load_config(None, over)
        except ConfigError as exc:
            raise SweepError(f"{where}: setting {name!r}: {exc}") from None
        if name in seen and config_digest(seen[name]) != config_digest(cfg):
            raise SweepError(f"{where}: setting {name!r} appears twice with different configs")
        seen[name] = cfg
        settings.append(Setting(name, cfg, row))
    n = data["envs"] if envs is None else envs
    return Experiment(data["name"], data["number"], data["title"], data["report"], data["paper_ref"], controllers,
                      n, data["first_seed"], may_differ, settings, data.get("paper", {}), path)


# -- jobs and their keys ---------------------------------------------------------------------------
@dataclass(frozen=True)
class JobKey:
    config_sha256: str
    seed: int
    controller: str
    model_sha256: str = ""              # LPAC jobs only

    def path(self, out: Path) -> Path:
        tail = f"_model{self.model_sha256[:16]}" if self.model_sha256 else ""
        return out / "results" / self.config_sha256[:16] / f"{self.controller}_seed{self.seed:05d}{tail}.npz"


def is_lpac(controller: str) -> bool:
    return controller.startswith("lpac")


def job_keys(exp: Experiment, setting: Setting, model_sha: str) -> dict[tuple, JobKey]:
    """{(seed, controller): key} of one setting of an experiment."""
    digest = config_digest(setting.cfg)
    return {(s, c): JobKey(digest, s, c, model_sha if is_lpac(c) else "") for s in exp.seeds for c in exp.controllers}


def expand(experiments: list[Experiment], model_sha: str) -> dict[JobKey, dict]:
    """Every job of the experiments, once (settings shared between experiments are one set of jobs)."""
    jobs = {}
    for exp in experiments:
        for setting in exp.settings:
            for (seed, controller), key in job_keys(exp, setting, model_sha).items():
                job = jobs.setdefault(key, {"config": flatten(setting.cfg), "seed": seed, "controller": controller,
                                            "may_differ": set(), "cfg": setting.cfg, "env_index": seed - exp.first_seed})
                job["may_differ"] |= set(exp.may_differ)
                job["env_index"] = min(job["env_index"], seed - exp.first_seed)   # its earliest place in any experiment
    return jobs


def run_order(jobs: dict, keys) -> list:
    """Environment by environment (each experiment's first environment, then its second, ...), so an
    interrupted sweep has every setting at about the same number of environments, and a one-environment
    experiment runs in the first round; within a round the longest job first, to keep the pool busy."""
    return sorted(keys, key=lambda k: (jobs[k]["env_index"], -job_cost(jobs[k]), k.path(Path("."))))


def job_cost(job: dict) -> float:
    cfg = job["cfg"]
    return (STEP_COST.get(job["controller"], 1.0) * cfg.episode.num_steps * cfg.robots.num_robots / 32
            * (cfg.world.size_px / 1024) ** 2)


def run_job(job: dict) -> dict:
    """One episode on a worker: everything it needs travels with the job (no shared files)."""
    import torch
    torch.set_num_threads(1)
    from dual_coordinator.episode import Episode, EpisodeSetup
    from robot_node.registry import make_controller
    cfg = config_from_flat(job["config"])
    setup = EpisodeSetup.make(cfg, seed=job["seed"])
    model = local_copy(job["model"]) if job["model"] is not None else None
    controller = make_controller(job["controller"], cfg, model, tuple(job["may_differ"]))
    t = time.perf_counter()
    records = Episode(setup, controller).run()
    return dict(costs=np.stack([r.costs for r in records]), lam=np.stack([r.lam for r in records]),
                thresholds=np.array([]) if setup.thresholds is None else setup.thresholds,
                seconds=time.perf_counter() - t, steps=len(records) - 1)


def write_result(path: Path, key: JobKey, result: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = json.dumps({"config_sha256": key.config_sha256, "seed": key.seed, "controller": key.controller,
                       "model_sha256": key.model_sha256})
    write_npz_atomic(path, key=np.array(meta), **result)      # a file in results/ is always a whole episode


def load_results(exp: Experiment, out: Path, model_sha: str) -> dict:
    """{setting name: {controller: {seed: {"costs", "lam", "thresholds", "seconds"}}}}, what is on disk."""
    res = {}
    for setting in exp.settings:
        per = res.setdefault(setting.name, {c: {} for c in exp.controllers})
        for (seed, c), key in job_keys(exp, setting, model_sha).items():
            path = key.path(out)
            if path.is_file():
                with np.load(path) as z:
                    per[c][seed] = {k: z[k] for k in ("costs", "lam", "thresholds", "seconds")}
    return res


# -- checks before anything is written ------------------------------------------------------------
def check_out(out: Path) -> None:
    if (why := folder_problem(out)) is not None:
        raise SweepError(f"--out: {why}")


def check_model(model: Path, experiments: list[Experiment]) -> None:
    """The checkpoint loads for every LPAC setting (the keys it may differ in are the experiment's)."""
    from robot_node.lpac import CheckpointError, LpacPolicy, _model_keys
    done = set()
    for exp in experiments:
        if not any(is_lpac(c) for c in exp.controllers):
            continue
        for s in exp.settings:
            sig = (tuple(sorted((k, v) for k, v in _model_keys(s.cfg).items() if k not in exp.may_differ)),
                   exp.may_differ)
            if sig in done:
                continue
            try:
                LpacPolicy.load(model, s.cfg, exp.may_differ)
            except CheckpointError as exc:
                raise SweepError(f"--model: experiment {exp.name}, setting {s.name}: {exc}") from None
            done.add(sig)


def parse(argv=None):
    args = build_parser().parse_args(argv)
    if args.workers < 1:
        raise SweepError(f"--workers must be >= 1, got {args.workers}")
    for flag in ("envs", "steps"):
        if getattr(args, flag) is not None and getattr(args, flag) < 1:
            raise SweepError(f"--{flag} must be >= 1, got {getattr(args, flag)}")
    if args.scheduler:
        check_scheduler(args.scheduler)
    experiments = [load_experiment(p, args.envs, args.steps) for p in resolve_names(args.experiments)]
    names = [e.name for e in experiments]
    if len(set(names)) != len(names):
        raise SweepError(f"two experiment files have the same name: {names}")
    out = Path(args.out)
    check_out(out)
    if args.docs:
        from scripts.sweep_report import check_docs
        try:
            check_docs(Path(args.docs), [e.name for e in experiments])
        except OSError as exc:
            raise SweepError(f"--docs: {exc}") from None
        except ValueError as exc:
            raise SweepError(f"--docs: {exc}") from None
    model = None
    if any(is_lpac(c) for e in experiments for c in e.controllers):
        from robot_node.model_files import ModelFileError, resolve_model
        try:
            model = resolve_model(args.model)
        except ModelFileError as exc:
            raise SweepError(f"--model: {exc}") from None
        check_model(model, experiments)
    return args, experiments, out, model


# -- the run --------------------------------------------------------------------------------------
def main(argv=None):
    from scripts.sweep_report import write_report
    try:
        args, experiments, out, model = parse(argv)
    except (SweepError, ExecutorError, ConfigError) as exc:
        raise SystemExit(f"sweep.py: {exc}") from None
    uses_lpac = any(is_lpac(c) for e in experiments for c in e.controllers)
    from robot_node.model_files import sha256_file
    model_sha = sha256_file(model) if uses_lpac else ""
    jobs = expand(experiments, model_sha)
    todo = run_order(jobs, [k for k in jobs if not k.path(out).is_file()])
    per_exp = {e.name: {k for s in e.settings for k in job_keys(e, s, model_sha).values()} for e in experiments}
    if args.list:
        for e in experiments:
            print(f"experiment={e.name} settings={len({s.name for s in e.settings})} envs={e.envs} "
                  f"jobs={len(per_exp[e.name])} to_run={len(per_exp[e.name] & set(todo))}")
        print(f"unique_jobs={len(jobs)} to_run={len(todo)} (experiments share the settings they have in common)")
        return
    resumed = len(jobs) - len(todo)                 # on disk before this run
    if args.report_only:
        todo = []
    t0 = time.time()
    ran = 0
    if todo or (args.scheduler and not args.report_only):
        try:            # a scheduler that does not answer is an error even when nothing is left to run
            executor = make_executor(args.workers, args.scheduler, args.connect_timeout_s)
        except ExecutorError as exc:
            raise SystemExit(f"sweep.py: {exc}") from None
        out.mkdir(parents=True, exist_ok=True)
        from scripts.sweep import run_job as job_fn     # by module name: workers cannot import __main__
        with executor as ex:
            print(f"{len(todo)} jobs to run, {len(jobs) - len(todo)} done; {ex.describe()}", flush=True)
            shared = share_file(ex, model) if any(is_lpac(k.controller) for k in todo) else None
            work = [{"config": jobs[k]["config"], "seed": k.seed, "controller": k.controller,
                     "may_differ": sorted(jobs[k]["may_differ"]), "model": shared if is_lpac(k.controller) else None}
                    for k in todo]
            keys = {id(w): k for w, k in zip(work, todo)}      # the keys stay here: workers get plain data

            def write(job, result):
                key = keys[id(job)]
                write_result(key.path(out), key, result)

            ran = run_writing(ex, job_fn, work, write, "episodes", unit="job")
    wall = time.time() - t0
    out.mkdir(parents=True, exist_ok=True)
    for cfg_sha, cfg in {k.config_sha256: jobs[k]["cfg"] for k in jobs}.items():   # what each digest is
        folder = out / "results" / cfg_sha[:16]
        if folder.is_dir() and not (folder / "config.toml").exists():
            (folder / "config.toml").write_text(f"# config {cfg_sha}\n" + dump_toml(cfg))
    for e in experiments:
        res = load_results(e, out, model_sha)
        folder = out / e.name
        folder.mkdir(parents=True, exist_ok=True)
        write_report(e, res, folder, command=" ".join(["scripts/sweep.py", *(sys.argv[1:] if argv is None else argv)]))
        done = sum(k.path(out).is_file() for k in per_exp[e.name])
        secs = sum(float(r["seconds"]) for per in res.values() for c in per.values() for r in c.values())
        print(f"experiment={e.name} jobs={len(per_exp[e.name])} done={done} episode_core_s={secs:.0f} "
              f"report={folder / 'table.md'}")
    if args.docs:
        from scripts.sweep_report import publish_docs
        publish_docs(experiments, out, Path(args.docs), time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
    rate = f"{60 * ran / wall:.2f}" if ran and wall > 0 else "0"
    print(f"experiments={','.join(e.name for e in experiments)} jobs={len(jobs)} ran={ran} "
          f"resumed={resumed} wall_s={wall:.0f} jobs_per_min={rate}")


if __name__ == "__main__":
    main()
