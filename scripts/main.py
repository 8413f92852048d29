"""The main job (`make run`): one in-process fair-coverage episode with the primal-dual coordinator.

It drives the robots with the shipped LPAC model (robot_node/models/lpac_cpu.pt), or with the
decentralized CVT when no model is present, and leaves runs/main/episode.csv and episode.png.
Extra arguments go to scripts/run_episode.py (for example `make run RUN_ARGS="--seed 4"`).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from robot_node.registry import DEFAULT_MODEL  # noqa: E402
from scripts.run_episode import build_parser, run  # noqa: E402


def main():
    controller = "lpac" if DEFAULT_MODEL.exists() else "dcvt"
    args = build_parser().parse_args(["--controller", controller, "--formulation", "fair", "--out", "runs/main"]
                                     + sys.argv[1:])
    result = run(args)
    print(" ".join(f"{k}={v}" for k, v in result.items()))


if __name__ == "__main__":
    main()
