"""CVT-family controllers (pure numpy).  Each reads only the information the paper grants it.

All move a robot towards a goal at the saturated speed (reach it in one step where possible, else
v_max towards it).  Under a new lambda the per-field observation maps are combined linearly; the
robots do not re-explore.

- clairvoyant CVT: global Voronoi partition on the true phi_lambda (the imitation expert);
- centralized CVT: global Voronoi partition on the union of all robots' observations;
- decentralized CVT: each robot's own map inside its local window, and the Voronoi partition of
  itself and its in-range neighbours;
- SFCC (Malencia et al.): Lloyd's step on sum_m w_m phi_m, w = softmax(beta J_m / mean_m J_m), the
  LogSumExp relaxation's gradient direction of max_m J_m, with J_m from the centralized observations.
  Dividing by the mean makes beta unit-free; beta = 10 (choice: the paper gives no value).

A robot whose cell has no mass on the map its controller reads stays, or goes to the cell's area
centroid: ``cvt.expert_empty_cell_rule`` for the clairvoyant, ``cvt.empty_cell_rule`` for the
baselines (world_sim/config.py gives the measurement behind each default).
"""
from __future__ import annotations

import functools

import numpy as np

from world_sim.config import Config
from world_sim.geometry import (PrefixMoments, area_centroids_px, cell_moments, local_intervals, to_metres,
                                to_pixel_units)
from world_sim.sensing import ObservationMaps, position_to_pixel
from world_sim.world import SwarmView, goal_velocity, weighted_centroids

SFCC_BETA = 10.0
CONTROLLERS = ("clairvoyant", "ccvt", "dcvt", "sfcc")


def empty_cell_goals(view: SwarmView, cfg: Config, rule: str) -> np.ndarray | None:
    """Where a robot whose global cell has no mass goes under ``rule``: None = it stays."""
    if rule == "stay":
        return None
    res = cfg.world.resolution_m_per_px
    return to_metres(area_centroids_px(view.intervals, to_pixel_units(view.positions_m, res)), res)


def clairvoyant_goals(view: SwarmView, cfg: Config) -> np.ndarray:
    """Centroids of the global Voronoi cells on the true phi_lambda."""
    return weighted_centroids(view.true_masses, view.true_centroids_m, view.field_weights, view.positions_m,
                              empty_cell_goals(view, cfg, cfg.cvt.expert_empty_cell_rule))


_TEAM_BLOCK = 64        # columns per prefix block of the team tables: a step reveals a thin strip


def _prefix(workspace: dict | None, key: str, maps: np.ndarray, block: int | None = None) -> PrefixMoments:
    """Prefix sums of ``maps``, refilling the workspace's buffers when their shape fits."""
    old = workspace.get(key) if workspace is not None else None
    stack = maps[None] if maps.ndim == 2 else maps
    if old is not None and stack.shape == (old.num_maps, old.rows, old.cols) and old.block == (block or old.cols):
        return old.update(stack)
    new = PrefixMoments(maps, block)
    if workspace is not None:
        workspace[key] = new
    return new


def _team_prefix(workspace: dict | None, key: str, maps: ObservationMaps, weights: np.ndarray | None):
    """Prefix sums of the team's maps (weighted, or per field when weights is None).

    With a workspace, only the blocks that changed since the last call are recomputed (a full
    refill when the weights change): robots see a thin new strip of the world per step.
    """
    def values(*index):
        if weights is None:
            return maps.importance[(slice(None),) + index] if index else maps.importance
        return maps.weighted(weights, *index)[None]

    cache = workspace.get(key) if workspace is not None else None
    if cache is None or cache["maps"] is not maps or (weights is not None and not np.array_equal(cache["w"], weights)):
        cache = {"prefix": _prefix(workspace, key + "_table", values(), _TEAM_BLOCK), "maps": maps,
                 "w": None if weights is None else np.array(weights, copy=True)}
    else:
        prefix = cache["prefix"]
        boxes = maps.changes_since(cache["version"])
        if boxes is None:                   # the change log does not reach back: whole changed rows
            rows = np.flatnonzero(maps.row_version > cache["version"])
            prefix.update_rows(rows, values(rows))
        else:
            ids = prefix.block_ids(boxes)
            prefix.update_blocks(ids, values(*prefix.block_pixels(ids)))
    cache["version"] = maps.version
    if workspace is not None:
        workspace[key] = cache
    return cache["prefix"]


def centralized_goals(view: SwarmView, cfg: Config, workspace: dict | None = None) -> np.ndarray:
    """Centroids of the global Voronoi cells on the team's observed phi_lambda."""
    res = cfg.world.resolution_m_per_px
    prefix = _team_prefix(workspace, "team_weighted", view.team_maps, view.field_weights)
    cm = cell_moments(prefix, to_pixel_units(view.positions_m, res), view.intervals)
    goals = to_metres(cm.centroid_px[0], res)
    empty = empty_cell_goals(view, cfg, cfg.cvt.empty_cell_rule)
    if empty is not None:
        zero = ~(cm.mass[0] > 0)
        goals[zero] = empty[zero]
    return goals


def sfcc_weights(costs: np.ndarray, beta: float = SFCC_BETA) -> np.ndarray:
    """softmax(beta J / mean J): the LogSumExp relaxation's weights on the fields."""
    c = np.asarray(costs, dtype=np.float64)
    mean = c.mean()
    z = beta * (c / mean if mean > 0 else np.zeros_like(c))
    e = np.exp(z - z.max())
    return e / e.sum()


def sfcc_goals(view: SwarmView, cfg: Config, beta: float = SFCC_BETA, workspace: dict | None = None) -> np.ndarray:
    """Lloyd's step on the softmax-weighted observed fields (centralized information)."""
    res = cfg.world.resolution_m_per_px
    prefix = _team_prefix(workspace, "team_fields", view.team_maps, None)
    cm = cell_moments(prefix, to_pixel_units(view.positions_m, res), view.intervals)
    w = sfcc_weights(cm.cost_px, beta)
    return weighted_centroids(cm.mass, to_metres(cm.centroid_px, res), w, view.positions_m,
                              empty_cell_goals(view, cfg, cfg.cvt.empty_cell_rule))


def decentralized_goal(maps: ObservationMaps, position_m: np.ndarray, neighbour_positions_m: np.ndarray,
                       field_weights: np.ndarray, cfg: Config, workspace: dict | None = None) -> np.ndarray:
    """One robot's goal from its own map and its in-range neighbours' positions only.

    Its cell is the Voronoi cell of itself among {itself} U neighbours (ties to itself), cut to its
    local window (local_map_px square, robot-centred); the goal is that cell's centroid on its
    observed phi_lambda; where the cell has no mass, its own position or the cell's area centroid
    (``cvt.empty_cell_rule``).  Only the cell's bounding
    box of the window is read.  The in-process runner computes all robots at once with
    ``decentralized_goals``: the same arithmetic per robot, so the same bits as this call.
    ``workspace`` is accepted for the callers' sake and not needed: nothing persists between calls
    (the weighted map's cache lives in ``maps``).
    """
    return _decentralized_batch([maps], np.reshape(position_m, (1, 2)), [neighbour_positions_m], field_weights,
                                cfg)[0][0]


def _decentralized_batch(robot_maps, positions_m: np.ndarray, neighbour_positions_m, field_weights: np.ndarray,
                         cfg: Config):
    """Goals (N, 2) of N robots, robot i with maps robot_maps[i] and neighbours neighbour_positions_m[i],
    and which of their window cells have no mass (N,)."""
    res, size = cfg.world.resolution_m_per_px, cfg.sensing.local_map_px
    p = np.asarray(positions_m, dtype=np.float64)
    nbrs = [np.reshape(q, (-1, 2)) for q in neighbour_positions_m]
    count = np.array([len(q) for q in nbrs], np.int64)
    pts = np.repeat(p[:, None, :], 1 + max(int(count.max()), 1), axis=1)     # padding: never read
    for i, q in enumerate(nbrs):
        pts[i, 1:1 + len(q)] = q
    origin = position_to_pixel(p, res, cfg.world.size_px) - size // 2           # (N, 2) window corners
    lo, hi = local_intervals(to_pixel_units(pts, res) - origin[:, None, :], count, size)
    goals, empty = p.copy(), np.zeros(len(p), bool)
    area_if_empty = cfg.cvt.empty_cell_rule == "geometric_centroid"
    for i in range(len(p)):
        centroid, empty[i] = _window_centroid(robot_maps[i], field_weights, origin[i], lo[i], hi[i], size,
                                              area_if_empty)
        if centroid is not None:
            goals[i] = to_metres(centroid, res)
    return goals, empty


@functools.lru_cache(maxsize=8)
def _run_tables(size: int):
    """Row masks of column runs: ge[j, c] = c >= j and lt[j, c] = c < j, for 0 <= j <= size."""
    c, j = np.arange(size), np.arange(size + 1)[:, None]
    ge, lt = c >= j, c < j
    ge.flags.writeable = lt.flags.writeable = False
    return ge, lt


def _window_centroid(maps: ObservationMaps, field_weights: np.ndarray, origin: np.ndarray, lo: np.ndarray,
                     hi: np.ndarray, size: int, area_if_empty: bool = False):
    """phi_lambda-weighted centroid (world pixel-centre units) of the cell with column interval
    [lo[r], hi[r]] on row r of the size x size window at ``origin``; where the cell has no mass,
    its area centroid with ``area_if_empty``, else None.  Second: whether the cell has no mass.

    Masked sums over the cell's bounding box (float64 accumulation of the float32 map): cheaper at
    this size than prefix sums, and exact zeros stay zero.
    """
    rows = np.flatnonzero(hi >= lo)
    if len(rows) == 0:
        return None, True
    r0, r1 = int(rows[0]), int(rows[-1]) + 1
    lo, hi = lo[r0:r1], hi[r0:r1]
    c0, c1 = int(lo[rows - r0].min()), int(hi[rows - r0].max()) + 1
    box = maps.weighted_window(field_weights, int(origin[0]) + c0, int(origin[1]) + r0, c1 - c0, r1 - r0,
                               copy=False)
    height, width = box.shape
    # The cell's pixels: rows of run masks (indices clipped to the tables: the same masks).
    ge, lt = _run_tables(size)                                 # width <= size
    inside = np.take(ge, lo - c0, axis=0, mode="clip")[:, :width]
    inside &= np.take(lt, hi - c0 + 1, axis=0, mode="clip")[:, :width]
    phi = (box * inside).astype(np.float64)                    # the map's values in the cell, else 0
    row_mass = phi.sum(axis=1)
    col_mass = phi.sum(axis=0)
    mass = row_mass.sum()
    if not mass > 0:
        if not area_if_empty:
            return None, True
        # Window columns, rows from r0: one cell's intervals as a (rows, 1) pair.
        centre = area_centroids_px((lo[:, None], hi[:, None]), np.zeros((1, 2)))[0]
        return centre + np.array([int(origin[0]), int(origin[1]) + r0]), True
    # First moments about the box centre (well scaled), then back to world pixel-centre units.
    cols = np.arange(width)
    cx = (col_mass * (cols - width / 2.0)).sum() / mass + width / 2.0
    cy = (row_mass * (np.arange(height) - height / 2.0)).sum() / mass + height / 2.0
    return np.array([cx + (int(origin[0]) + c0), cy + (int(origin[1]) + r0)]), False


def _decentralized_view(view: SwarmView, cfg: Config):
    """Every robot's D-CVT goal from its own maps and in-range neighbours, and whether its window cell is empty."""
    p = view.positions_m
    return _decentralized_batch(view.robot_maps, p, [p[view.adjacency[i]] for i in range(len(p))],
                                view.field_weights, cfg)


def decentralized_goals(view: SwarmView, cfg: Config, workspace: dict | None = None) -> np.ndarray:
    return _decentralized_view(view, cfg)[0]


def empty_cells(name: str, view: SwarmView, cfg: Config, workspace: dict | None = None) -> np.ndarray:
    """Which robots' cells have no mass on the map the named controller reads (N,) bool."""
    if name == "dcvt":
        return _decentralized_view(view, cfg)[1]
    if name == "clairvoyant":
        mass = view.field_weights @ view.true_masses
    elif name in ("ccvt", "sfcc"):
        # sfcc's weights are all positive: a cell is empty when no observed field has mass in it
        key, weights = ("team_weighted", view.field_weights) if name == "ccvt" else ("team_fields", None)
        prefix = _team_prefix(workspace, key, view.team_maps, weights)
        mass = cell_moments(prefix, to_pixel_units(view.positions_m, cfg.world.resolution_m_per_px),
                            view.intervals).mass.sum(axis=0)
    else:
        raise ValueError(f"unknown controller {name!r} (known: {', '.join(CONTROLLERS)})")
    return ~(mass > 0)


def cvt_velocities(name: str, view: SwarmView, cfg: Config, workspace: dict | None = None) -> np.ndarray:
    """Velocity commands (N, 2) of the named CVT-family controller."""
    if name == "clairvoyant":
        goals = clairvoyant_goals(view, cfg)
    elif name == "ccvt":
        goals = centralized_goals(view, cfg, workspace)
    elif name == "dcvt":
        goals = decentralized_goals(view, cfg, workspace)
    elif name == "sfcc":
        goals = sfcc_goals(view, cfg, workspace=workspace)
    else:
        raise ValueError(f"unknown controller {name!r} (known: {', '.join(CONTROLLERS)})")
    return goal_velocity(view.positions_m, goals, cfg)


class CvtController:
    """Callable controller for the in-process episode; ``needs`` names the maps it reads."""
    NEEDS = {"clairvoyant": set(), "ccvt": {"team_maps"}, "sfcc": {"team_maps"}, "dcvt": {"robot_maps"}}

    def __init__(self, name: str):
        if name not in self.NEEDS:
            raise ValueError(f"unknown controller {name!r} (known: {', '.join(CONTROLLERS)})")
        self.name, self.needs = name, self.NEEDS[name]
        self.workspace: dict = {}

    def __call__(self, view: SwarmView, cfg: Config) -> np.ndarray:
        return cvt_velocities(self.name, view, cfg, self.workspace)
