"""A rerun into a results folder made with other settings stops instead of reusing those files.

evaluate.py, generate_dataset.py and empty_cells.py resume by file; each file carries the key of
what made it (scripts/result_key.py).  Without it a rerun with another --steps, --config or --model
counted the old files as done and reported them as the new setting's results.
"""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robot_node.lpac import LpacPolicy
from world_sim.config import load_config

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "data" / "tiny.toml"

COMMON = ["--config", str(TINY), "--envs", "2", "--workers", "1"]
SCRIPTS = {
    "evaluate": ["scripts/evaluate.py", *COMMON, "--robots", "4", "--fields", "2", "--controllers", "ccvt,lpac"],
    "generate_dataset": ["scripts/generate_dataset.py", *COMMON, "--robots", "4", "--fields", "1", "--gaussians",
                         "2", "--sample-every", "2"],
    "empty_cells": ["scripts/empty_cells.py", *COMMON, "--robots", "4", "--fields", "2", "--controllers",
                    "ccvt,lpac", "--lpac-envs", "1"],
}
MODEL_FLAG = {"evaluate": "--model", "generate_dataset": "--policy", "empty_cells": "--model"}


def run(argv):
    return subprocess.run([sys.executable, *argv], cwd=ROOT, capture_output=True, text=True, timeout=300)


def snapshot(out: Path) -> dict:
    return {f: f.read_bytes() for f in sorted(out.rglob("*.npz"))}


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_a_rerun_with_other_settings_stops_and_leaves_the_files(script, tmp_path):
    models = []
    for seed in (0, 1):
        import torch
        torch.manual_seed(seed)
        models.append(tmp_path / f"model{seed}.pt")
        LpacPolicy.new(load_config(TINY)).save(models[-1])
    out = tmp_path / "out"
    base = SCRIPTS[script] + ["--out", str(out), MODEL_FLAG[script], str(models[0])]
    first = run(base + ["--steps", "6"])
    assert first.returncode == 0, first.stderr[-3000:]
    files = snapshot(out)
    assert files
    same = run(base + ["--steps", "6"])                     # the same settings resume: nothing new
    assert same.returncode == 0, same.stderr[-3000:]
    assert snapshot(out) == files

    steps = run(base + ["--steps", "8"])
    assert steps.returncode != 0 and "was made with other settings" in steps.stderr and "--out" in steps.stderr
    assert "config_sha256" in steps.stderr and "Traceback" not in steps.stderr
    other_model = run(base[:-1] + [str(models[1]), "--steps", "6"])
    assert other_model.returncode != 0 and "_sha256" in other_model.stderr
    assert snapshot(out) == files                           # nothing was overwritten or added

    legacy = next(iter(files))                              # a file written before files carried keys
    with np.load(legacy) as z:
        arrays = {k: z[k] for k in z.files if k != "key"}
    np.savez(legacy, **arrays)
    old = run(base + ["--steps", "6"])
    assert old.returncode != 0 and "it has no key" in old.stderr and str(legacy) in old.stderr
