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
"""
from __future__ import annotations

import numpy as np

from world_sim.config import Config
from world_sim.geometry import PrefixMoments, cell_moments, intervals_against, to_metres, to_pixel_units
from world_sim.sensing import ObservationMaps, position_to_pixel
from world_sim.world import SwarmView, goal_velocity, weighted_centroids

SFCC_BETA = 10.0
CONTROLLERS = ("clairvoyant", "ccvt", "dcvt", "sfcc")


def clairvoyant_goals(view: SwarmView) -> np.ndarray:
    """Centroids of the global Voronoi cells on the true phi_lambda."""
    return weighted_centroids(view.true_masses, view.true_centroids_m, view.field_weights, view.positions_m)


def _prefix(workspace: dict | None, key: str, maps: np.ndarray) -> PrefixMoments:
    """Prefix sums of ``maps``, refilling the workspace's buffers when their shape fits."""
    old = workspace.get(key) if workspace is not None else None
    stack = maps[None] if maps.ndim == 2 else maps
    if old is not None and stack.shape == (old.num_maps, old.rows, old.cols):
        return old.update(stack)
    new = PrefixMoments(maps)
    if workspace is not None:
        workspace[key] = new
    return new


def _team_prefix(workspace: dict | None, key: str, maps: ObservationMaps, weights: np.ndarray | None):
    """Prefix sums of the team's maps (weighted, or per field when weights is None).

    With a workspace, only rows that changed since the last call are recomputed (a full refill
    when the weights change): robots see a thin new strip of the world per step.
    """
    def values(rows=slice(None)):
        if weights is None:
            return maps.importance[:, rows]
        return maps.weighted(weights, rows)[None]

    cache = workspace.get(key) if workspace is not None else None
    if cache is None or cache["maps"] is not maps or (weights is not None and not np.array_equal(cache["w"], weights)):
        cache = {"prefix": _prefix(workspace, key + "_table", values()), "maps": maps,
                 "w": None if weights is None else np.array(weights, copy=True)}
    else:
        rows = np.flatnonzero(maps.row_version > cache["version"])
        cache["prefix"].update_rows(rows, values(rows))
    cache["version"] = maps.version
    if workspace is not None:
        workspace[key] = cache
    return cache["prefix"]


def centralized_goals(view: SwarmView, cfg: Config, workspace: dict | None = None) -> np.ndarray:
    """Centroids of the global Voronoi cells on the team's observed phi_lambda."""
    res = cfg.world.resolution_m_per_px
    prefix = _team_prefix(workspace, "team_weighted", view.team_maps, view.field_weights)
    cm = cell_moments(prefix, to_pixel_units(view.positions_m, res), view.intervals)
    return to_metres(cm.centroid_px[0], res)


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
    return weighted_centroids(cm.mass, to_metres(cm.centroid_px, res), w, view.positions_m)


def decentralized_goal(maps: ObservationMaps, position_m: np.ndarray, neighbour_positions_m: np.ndarray,
                       field_weights: np.ndarray, cfg: Config, workspace: dict | None = None) -> np.ndarray:
    """One robot's goal from its own map and its in-range neighbours' positions only.

    Its cell is the Voronoi cell of itself among {itself} U neighbours, cut to its local window
    (local_map_px square, robot-centred); the goal is that cell's centroid on its observed phi_lambda.
    Only the cell's bounding box of the window is read.
    """
    res, size = cfg.world.resolution_m_per_px, cfg.sensing.local_map_px
    pixel = position_to_pixel(position_m, res, cfg.world.size_px)
    origin = pixel - size // 2
    pts = np.vstack([np.reshape(position_m, (1, 2)), np.reshape(neighbour_positions_m, (-1, 2))])
    local = to_pixel_units(pts, res) - origin
    nbr = np.arange(1, len(pts))[None, :] if len(pts) > 1 else np.zeros((1, 1), np.int64)
    lo, hi = intervals_against(local, np.arange(size), nbr, size, owners=np.array([0]))
    rows = np.flatnonzero(hi[:, 0] >= lo[:, 0])
    if len(rows) == 0:
        return np.array(position_m, dtype=np.float64)
    r0, r1 = rows[0], rows[-1] + 1
    c0, c1 = lo[rows, 0].min(), hi[rows, 0].max() + 1
    box = maps.weighted_window(field_weights, origin[0] + c0, origin[1] + r0, c1 - c0, r1 - r0)
    cm = cell_moments(_prefix(workspace, "local", box), local[:1] - (c0, r0), (lo[r0:r1] - c0, hi[r0:r1] - c0))
    return to_metres(cm.centroid_px[0, 0] + origin + (c0, r0), res)


def decentralized_goals(view: SwarmView, cfg: Config, workspace: dict | None = None) -> np.ndarray:
    p = view.positions_m
    return np.stack([decentralized_goal(view.robot_maps[i], p[i], p[view.adjacency[i]], view.field_weights, cfg,
                                        workspace) for i in range(len(p))])


def cvt_velocities(name: str, view: SwarmView, cfg: Config, workspace: dict | None = None) -> np.ndarray:
    """Velocity commands (N, 2) of the named CVT-family controller."""
    if name == "clairvoyant":
        goals = clairvoyant_goals(view)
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
