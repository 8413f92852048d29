"""Spatially partitioned beacons: a robot hears only the robots that can be in range.

The world is cut into square cells of side ``cell_m >= r_c + margin`` (the GNN subscriptions'
margin, ``config.subscription_margin_m``).  Each step world_sim's tick lists the cell of every live
robot (from the positions it publishes); robot j publishes its beacon on the topic of its cell, and
robot i subscribes to the 3 x 3 block of cells around its own and waits for the beacons of exactly the
live robots the tick places in that block.  Exact: a peer within r_c + margin of robot i lies within one cell side of
it, hence in the block, so i hears every neighbour (and every GNN subscription target) and nothing
else it needs.  Messages per robot per step then follow the local density (about 9 cell areas), not N.

``runtime.beacon_mode = "all"`` keeps the one all-to-all beacon topic (the tick lists no cells).
"""
from __future__ import annotations

import math

import numpy as np

from .config import Config, subscription_margin_m

TOPIC = "/swarm/beacon/cell_{col}_{row}"


class BeaconGrid:
    def __init__(self, size_m: float, cell_m: float):
        if not (cell_m > 0 and size_m > 0):
            raise ValueError(f"beacon cells need size_m > 0 and cell_m > 0, got {size_m}, {cell_m}")
        self.cell_m = float(cell_m)
        self.cols = max(1, math.ceil(size_m / cell_m))
        self.num_cells = self.cols * self.cols

    @classmethod
    def from_config(cls, cfg: Config) -> "BeaconGrid":
        return cls(cfg.world.size_m, cfg.comm.comm_radius_m + subscription_margin_m(cfg))

    def cells_of(self, positions_m: np.ndarray) -> np.ndarray:
        """Cell index (row * cols + col) of each position; positions on or past the far edge (or
        outside the world, e.g. a driver's noisy pose) go to the nearest cell."""
        p = np.asarray(positions_m, np.float64).reshape(-1, 2)
        colrow = np.clip(np.floor(p / self.cell_m), 0, self.cols - 1).astype(np.int64)
        return colrow[:, 1] * self.cols + colrow[:, 0]

    def block(self, cell: int) -> frozenset[int]:
        """The 3 x 3 block of cells around ``cell`` (fewer at the world's edges)."""
        row, col = divmod(int(cell), self.cols)
        return frozenset(r * self.cols + c for r in range(max(0, row - 1), min(self.cols, row + 2))
                         for c in range(max(0, col - 1), min(self.cols, col + 2)))

    def topic(self, cell: int) -> str:
        row, col = divmod(int(cell), self.cols)
        return TOPIC.format(col=col, row=row)


def expected_peers(own: int, live: tuple, cells: tuple, grid: BeaconGrid) -> list[int]:
    """The live robots (ascending, not ``own``) whose beacon robot ``own`` waits for: those the tick
    places in the block around its own cell."""
    where = dict(zip(live, cells))
    block = grid.block(where[own])
    return [j for j in live if j != own and where[j] in block]
