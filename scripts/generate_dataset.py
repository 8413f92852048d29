"""Imitation dataset for LPAC: single-field environments driven by an expert or a learned policy.

Every sampled state stores, for each robot, what that robot perceives (the 4-channel input, 6 with
sensing.fine_map_px > 0), the communication graph, the clairvoyant CVT action (the label) and its goal.  With
--policy CKPT the robots are driven by that LPAC checkpoint instead (DAgger: its states, the expert's
labels), mixed with the expert by --expert-prob; a 4-channel CKPT under a fine_map_px config drives
as itself (widened with zero weights on the new channels, robot_node/lpac.widen_to).  With
--fields M > 1 the states come from fair-coverage episodes with the primal-dual loop running,
labelled by the clairvoyant CVT on phi_lambda (still single-field coverage, of the field the robots
actually see).  One shard per environment, written
atomically as it arrives: a rerun resumes.  Environments run on scripts/executor.py (local
processes, or a Dask cluster with --scheduler tcp://HOST:PORT).

    python scripts/generate_dataset.py --out data/lpac/bc --envs 48
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # one BLAS thread per worker process

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_node.imitation import ExpertLabelledDriver, LabelledStep  # noqa: E402
from scripts.executor import (ExecutorError, check_scheduler, local_copy, make_executor, run_writing,  # noqa: E402
                              share_file)
from robot_node.model_files import sha256_file  # noqa: E402
from scripts.result_key import config_digest, make_key, to_run  # noqa: E402
from world_sim.atomic_file import write_npz_atomic  # noqa: E402
from world_sim.config import ConfigError, config_from_dict, read_toml  # noqa: E402
from dual_coordinator.episode import Episode, EpisodeSetup  # noqa: E402


@dataclass
class Args:
    out: str = "data/lpac/bc"
    config: str | None = None
    envs: int = 48
    first_env: int = 0
    robots: int = 32
    gaussians: int = 32            # per field; single field: M = 4 x 8 Gaussians in one
    fields: int = 1                # > 1: fair coverage of phi_lambda with the dual running
    steps: int = 500
    sample_every: int = 10         # 50 states per env; about 60% near-converged
    late_from_step: int = 0        # > 0: from this step on, sample every --late-sample-every instead
    late_sample_every: int = 0     # denser late sampling, where the dual has moved lambda (DAgger)
    workers: int = 2
    seed: int = 1000               # env e uses seed + e (held out: evaluate uses seeds < 1000)
    policy: str | None = None      # LPAC checkpoint for DAgger rollouts
    expert_prob: float = 0.0       # with --policy: chance per step that the expert drives
    scheduler: str | None = None   # tcp://HOST:PORT: run on that Dask cluster (default: local processes)


def parse_args() -> Args:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for name, default in vars(Args()).items():
        kind = type(default) if default is not None else str
        p.add_argument("--" + name.replace("_", "-"), type=kind, default=default)
    args = Args(**vars(p.parse_args()))
    if args.sample_every < 1:
        raise SystemExit(f"--sample-every must be >= 1, got {args.sample_every}")
    if args.late_from_step > 0 and args.late_sample_every < 1:
        raise SystemExit(f"--late-sample-every must be >= 1 with --late-from-step, got {args.late_sample_every}")
    if not 0.0 <= args.expert_prob <= 1.0:
        raise SystemExit(f"--expert-prob must be in [0, 1], got {args.expert_prob}")
    if args.policy and not Path(args.policy).is_file():
        raise SystemExit(f"--policy: LPAC checkpoint '{args.policy}' does not exist")
    try:
        if args.scheduler:
            check_scheduler(args.scheduler)
        if args.config:
            read_toml(args.config)
    except (ConfigError, ExecutorError) as exc:
        raise SystemExit(str(exc)) from None
    return args


def record_steps(args: Args) -> set[int]:
    """The steps whose states are kept: every --sample-every, then every --late-sample-every."""
    late = args.late_from_step if args.late_from_step > 0 else args.steps
    steps = set(range(0, min(late, args.steps), args.sample_every))
    if late < args.steps:
        steps |= set(range(late, args.steps, args.late_sample_every))
    return steps


def make_env_config(args: Args, tables: dict | None = None):
    """The episode config: the --config file's tables (read by the caller) and these flags."""
    tables = tables if tables is not None else ({} if args.config is None else read_toml(args.config))
    return config_from_dict(tables).replace(**{
        "fields.num_fields": args.fields, "fields.gaussians_per_field": args.gaussians,
        "robots.num_robots": args.robots, "episode.num_steps": args.steps})


def shard_path(args: Args, env: int) -> Path:
    return Path(args.out) / f"shard_{env:05d}.npz"


def generate_env(job) -> dict:
    """One environment's samples on a worker; the config and the policy travel with the job."""
    args, env, tables, policy_file = job
    import torch
    torch.set_num_threads(1)
    cfg = make_env_config(args, tables)
    policy = None
    if policy_file is not None:
        from robot_node.lpac import LpacPolicy
        policy = LpacPolicy.load(local_copy(policy_file), cfg, widen=True)
    keep, samples = record_steps(args), []

    def record(s: LabelledStep):
        if s.step in keep:
            samples.append((s.step, s.inputs.astype(np.float16), s.view.adjacency.astype(np.uint8),
                            s.expert_velocity.astype(np.float32), s.view.positions_m.astype(np.float32),
                            s.expert_goals_m.astype(np.float32)))

    driver = ExpertLabelledDriver(policy, args.expert_prob, np.random.default_rng(args.seed + env), record,
                                  wants_inputs=keep.__contains__)
    Episode(EpisodeSetup.make(cfg, seed=args.seed + env), driver).run(args.steps)
    steps, inputs, adj, actions, pos, goals = zip(*samples)
    return dict(step=np.array(steps), inputs=np.stack(inputs), adjacency=np.stack(adj),
                actions=np.stack(actions), positions=np.stack(pos), goals=np.stack(goals), env_seed=args.seed + env)


def shard_key(args: Args, tables: dict, env: int, policy_sha256: str) -> str:
    """What makes a shard: the episode's config and seed, the sampled steps, and who drives."""
    return make_key(config_sha256=config_digest(make_env_config(args, tables)), seed=args.seed + env,
                    steps_kept=sorted(record_steps(args)), policy_sha256=policy_sha256,
                    expert_prob=args.expert_prob if policy_sha256 else 1.0)


def write_shard(path: Path, key: str, shard: dict) -> None:
    """One environment's shard with the key of what made it (scripts/result_key.py); always whole."""
    write_npz_atomic(path, key=np.array(key), **shard)


def main():
    args = parse_args()
    tables = {} if args.config is None else read_toml(args.config)
    envs = range(args.first_env, args.first_env + args.envs)
    policy_sha = sha256_file(args.policy) if args.policy else ""
    try:
        keys = {e: (shard_path(args, e), shard_key(args, tables, e, policy_sha)) for e in envs}
    except ConfigError as exc:
        raise SystemExit(str(exc)) from None
    todo = to_run(keys, "--out")          # resume: the shards there must have been made by these settings
    try:
        executor = make_executor(args.workers, args.scheduler)
    except ExecutorError as exc:
        raise SystemExit(str(exc)) from None
    Path(args.out).mkdir(parents=True, exist_ok=True)
    from scripts.generate_dataset import generate_env as job_fn     # by module name, not __main__ (Dask)
    with executor as ex:
        policy = share_file(ex, args.policy) if args.policy and todo else None
        jobs = [(args, e, tables, policy) for e in todo]
        run_writing(ex, job_fn, jobs, lambda job, shard: write_shard(*keys[job[1]], shard), "envs")
    written, skipped = len(todo), len(envs) - len(todo)
    shards = len(list(Path(args.out).glob("shard_*.npz")))
    print(f"envs_written={written} envs_skipped={skipped} shards={shards} out={args.out}")


if __name__ == "__main__":
    main()
