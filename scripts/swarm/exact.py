"""Whether a lockstep stack run equals the in-process ``Episode`` bit for bit.

A run folder's episode_exact.jsonl (positions, costs and lambda at full float64, every step) against
``Episode`` on the run's own config.toml (same seed, fields, starts).  The in-process controller is
the one whose arithmetic is the nodes': D-CVT as it is, LPAC computed robot by robot
(``lpac_staged``, or ``lpac_delayed_staged`` for a run with ``runtime.gnn_mode = "delayed"``), since
the batched network rounds differently.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def in_process_controller(controller: str, gnn_mode: str) -> str:
    """The registry name that computes what a stack run's robots compute."""
    if controller == "dcvt":
        return "dcvt"
    if controller == "lpac":
        return "lpac_staged" if gnn_mode == "exact" else "lpac_delayed_staged"
    raise ValueError(f"no in-process twin for stack controller {controller!r}")


def episode_difference(run_dir: str | Path, controller: str, model: str | Path | None = None) -> str | None:
    """None when the run equals the in-process Episode bit for bit; else where it first differs."""
    from dual_coordinator.episode import Episode, EpisodeSetup
    from robot_node.registry import make_controller
    from world_sim.config import load_config
    run_dir = Path(run_dir)
    cfg = load_config(run_dir / "config.toml")
    name = in_process_controller(controller, cfg.runtime.gnn_mode)
    ref = Episode(EpisodeSetup.make(cfg), make_controller(name, cfg, model)).run()
    rows = [json.loads(x) for x in (run_dir / "episode_exact.jsonl").read_text().splitlines()]
    if len(rows) != len(ref):
        return f"{len(rows)} recorded steps, the in-process episode has {len(ref)}"
    for r, e in zip(rows, ref):
        for key, ours in (("positions_m", e.positions_m.ravel()), ("costs", e.costs), ("lambda", e.lam)):
            if r[key] != ours.tolist():
                gap = float(np.abs(np.asarray(r[key], float) - ours).max())
                return f"step {r['step']}: {key} differ from {name}'s by up to {gap:.3g}"
    return None
