"""The main job (`make run`): one fair-coverage episode on the ROS 2 stack, primal-dual coordinator on.

It starts world_sim, dual_coordinator and one robot_node process per robot (scripts/launch_swarm.py,
lockstep, DDS on loopback in a free domain), drives the robots with the shipped LPAC model
(robot_node/models/lpac_cpu.pt) or with the decentralized CVT when no model is present, and leaves
runs/main/ (episode.csv, episode.png, config.toml, logs/, per-robot traces, launch_summary.json).
Default: 8 robots, 100 steps (4 dual updates at T = 25) on the paper's 1024 m world.
Extra arguments go to launch_swarm.py and win over these defaults, e.g.
`make run RUN_ARGS="--robots 16 --steps 200"`.  The in-process runner stays in scripts/run_episode.py.
"""
from __future__ import annotations

import os

# Before anything imports torch: the launcher forks the nodes, and a forked child must not inherit
# a parent's intra-op thread pool (it would hang in its first parallel torch op).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import sys

from robot_node.registry import DEFAULT_MODEL  # noqa: E402
from scripts.launch_swarm import main as launch_main  # noqa: E402

# --overwrite: the main job reruns into runs/main, replacing the run before
DEFAULTS = ["--robots", "8", "--steps", "100", "--formulation", "fair", "--out", "runs/main", "--overwrite"]


def main() -> int:
    controller = "lpac" if DEFAULT_MODEL.exists() else "dcvt"
    return launch_main(DEFAULTS + ["--controller", controller] + sys.argv[1:])


if __name__ == "__main__":
    raise SystemExit(main())
