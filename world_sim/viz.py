"""What RViz and Foxglove draw of a run, as plain data (no rclpy): grids of the fields and markers.

world_sim's node (``world_sim/node.py``) turns these into ``nav_msgs/OccupancyGrid`` and
``visualization_msgs/MarkerArray`` on the /viz topics, every frame in ``world`` (metres, origin at
the world corner, x = column, y = row), so RViz with the fixed frame ``world`` shows them with no TF.

- ``FieldGrids``: each importance field block-averaged to ``cell_m`` and φ_λ = Σ λ_m φ_m; values
  0..100 (OccupancyGrid's range), each grid scaled by its own maximum.  The fields are static, so
  only φ_λ is recomputed, and only when λ changes.
- ``markers``: robots (a sphere each, dead ones grey), their ids, the communication links
  (``world.comm_adjacency``), the Voronoi cell outlines (``cells.voronoi_polygons``) and each robot's
  sensing window (``sensing.sense``'s window).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cells import voronoi_polygons
from .config import Config
from .sensing import position_to_pixel
from .world import comm_adjacency

FRAME = "world"
GRID_MAX = 100                       # OccupancyGrid: 0..100 (probability); -1 would mean unknown


@dataclass(frozen=True)
class Grid:
    name: str                        # "phi_lambda" or "field_<m>"
    width: int                       # cells along x
    height: int                      # cells along y
    cell_m: float
    data: bytes                      # int8, row-major from the origin corner (row = y)


def block_mean(field: np.ndarray, block_px: int) -> np.ndarray:
    """(rows, cols) -> (ceil(rows / b), ceil(cols / b)): the mean of each block's pixels inside the world."""
    rows, cols = field.shape
    h, w = -(-rows // block_px), -(-cols // block_px)
    padded = np.zeros((h * block_px, w * block_px), np.float64)
    count = np.zeros_like(padded)
    padded[:rows, :cols] = field
    count[:rows, :cols] = 1.0
    sums = padded.reshape(h, block_px, w, block_px).sum(axis=(1, 3))
    return sums / count.reshape(h, block_px, w, block_px).sum(axis=(1, 3))


def to_occupancy(values: np.ndarray) -> bytes:
    """Scale to 0..GRID_MAX by the maximum (all zero stays zero), int8 bytes."""
    top = float(values.max()) if values.size else 0.0
    scaled = np.zeros(values.shape) if top <= 0 or not np.isfinite(top) else values / top * GRID_MAX
    return np.clip(np.rint(scaled), 0, GRID_MAX).astype(np.int8).tobytes()


class FieldGrids:
    """The fields' grids (built once) and φ_λ's (rebuilt when λ changes)."""

    def __init__(self, fields: np.ndarray, resolution_m_per_px: float, cell_m: float):
        block = max(1, int(round(cell_m / resolution_m_per_px)))
        self.cell_m = block * resolution_m_per_px
        self.means = np.stack([block_mean(f, block) for f in np.asarray(fields, np.float64)])
        m, self.height, self.width = self.means.shape
        self.fields = [Grid(f"field_{k}", self.width, self.height, self.cell_m, to_occupancy(self.means[k]))
                       for k in range(m)]
        self._lam = None
        self._phi = None

    def phi_lambda(self, field_weights: np.ndarray) -> Grid:
        w = np.asarray(field_weights, np.float64)
        if self._lam is None or not np.array_equal(w, self._lam):
            self._lam = w.copy()
            self._phi = Grid("phi_lambda", self.width, self.height, self.cell_m,
                             to_occupancy(np.tensordot(w, self.means, axes=1)))
        return self._phi


@dataclass(frozen=True)
class MarkerSpec:
    ns: str                          # marker namespace: robots, ids, links, voronoi, windows
    id: int
    kind: str                        # sphere_list, line_list, text
    points_m: np.ndarray             # (K, 2): spheres' centres, or segment end points in pairs
    scale_m: float                   # sphere diameter, line width or text height
    rgba: tuple
    text: str = ""
    colors: tuple = ()               # per point (sphere_list), else empty


LIVE, DEAD = (0.1, 0.45, 0.95, 1.0), (0.55, 0.55, 0.55, 0.8)


def _polygon_segments(polys: list[np.ndarray]) -> np.ndarray:
    segs = [np.stack([q, np.roll(q, -1, axis=0)], axis=1) for q in polys if len(q) >= 2]
    return np.concatenate(segs).reshape(-1, 2) if segs else np.zeros((0, 2))


def window_squares(cfg: Config, positions_m: np.ndarray) -> np.ndarray:
    """Each robot's sensing window (the pixels ``sensing.sense`` reads) as 4 segments, in pairs."""
    res, size_px, win = cfg.world.resolution_m_per_px, cfg.world.size_px, cfg.sensing.sensor_window_px
    out = []
    for p in np.asarray(positions_m, np.float64).reshape(-1, 2):
        col, row = position_to_pixel(p, res, size_px)
        x0, y0 = (int(col) - win // 2) * res, (int(row) - win // 2) * res
        x1, y1 = x0 + win * res, y0 + win * res
        c = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        out.append(np.stack([c, np.roll(c, -1, axis=0)], axis=1).reshape(-1, 2))
    return np.concatenate(out) if out else np.zeros((0, 2))


def markers(cfg: Config, positions_m: np.ndarray, live: np.ndarray) -> list[MarkerSpec]:
    """The marker set of one state: fixed namespaces and ids, so each publish replaces the last."""
    p = np.asarray(positions_m, np.float64).reshape(-1, 2)
    live = np.asarray(live, bool)
    size_m = cfg.world.size_m
    line_m = size_m / 400
    adj = comm_adjacency(p[live], cfg.comm.comm_radius_m)
    idx = np.flatnonzero(live)
    i, j = np.nonzero(np.triu(adj, 1))
    links = np.stack([p[idx[i]], p[idx[j]]], axis=1).reshape(-1, 2)
    out = [MarkerSpec("robots", 0, "sphere_list", p, size_m / 80, LIVE,
                      colors=tuple(LIVE if a else DEAD for a in live)),
           MarkerSpec("links", 0, "line_list", links, line_m, (0.2, 0.8, 0.3, 0.8)),
           MarkerSpec("voronoi", 0, "line_list", _polygon_segments(voronoi_polygons(p[live], size_m)), line_m,
                      (0.05, 0.05, 0.05, 0.9)),
           MarkerSpec("windows", 0, "line_list", window_squares(cfg, p[live]), line_m, (0.95, 0.55, 0.1, 0.7))]
    out += [MarkerSpec("ids", k, "text", p[k:k + 1] + [0.0, size_m / 60], size_m / 50, (0.0, 0.0, 0.0, 1.0),
                       text=str(k)) for k in range(len(p))]
    return out


class VizState:
    """world_sim's view for the /viz topics: the latest state it published and the dual's weights.

    ``on_weights`` takes /coverage/dual_weights (validated, rejections counted in world_sim's log);
    ``due()`` says whether a publish would show something new since the last one."""

    def __init__(self, cfg: Config, fields: np.ndarray, rules, rejections):
        self.cfg, self.rules, self.rejections = cfg, rules, rejections
        self.grids = FieldGrids(fields, cfg.world.resolution_m_per_px, cfg.runtime.viz_cell_m)
        self.updates: dict[int, tuple[int, np.ndarray]] = {}
        self.step = -1
        self.positions_m = self.live = None
        self._shown = None

    def on_weights(self, msg) -> list:
        from .bus_validation import Rejection, check_dual_weights
        from .effects import LogLine
        got = check_dual_weights(msg, self.rules)
        if isinstance(got, Rejection):
            line = self.rejections.note("dual_weights", got)
            return [] if line is None else [LogLine("error", line)]
        self.updates[got.update_index] = (got.valid_from_step, got.lambdas)
        return []

    def on_state(self, step: int, positions_m: np.ndarray, live: np.ndarray) -> None:
        self.step, self.positions_m, self.live = step, np.array(positions_m, np.float64), np.array(live, bool)

    def field_weights(self):
        """The weights that hold at the latest state (None before the dual's first update)."""
        from .weights_timing import weights_for_step
        return weights_for_step(self.updates, max(self.step, 0), self.cfg.dual.period_steps, lockstep=False)

    def due(self) -> bool:
        w = self.field_weights()
        key = (self.step, None if w is None else tuple(w))
        if self.step < 0 or key == self._shown:
            return False
        self._shown = key
        return True
