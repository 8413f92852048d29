"""Exact Voronoi coverage geometry on a pixel grid: cost J, cell masses and centroids.

Every pixel centre belongs to its nearest robot (ties to the lower robot index).  Voronoi cells are
convex, so in each pixel row a robot's cell is one interval of columns: the intersection of the
half-planes against the other robots.  Mass and first/second moments over an interval come from
per-row prefix sums of phi, x*phi and x^2*phi, so one call costs O(rows x robots x neighbours)
instead of O(pixels x robots).

Exactness.  Candidate neighbours come from the Delaunay triangulation.  Fewer constraints can only
enlarge a cell, and the true cells partition each row, so a row whose interval lengths sum to the
row width is exact; any other row is recomputed against every robot, and, should rounding at a
near-tie still break the partition, labelled pixel by pixel.

Coordinates: positions are metres with the origin at the world's lower-left corner; pixel (r, c)
covers [c, c+1) x [r, r+1) times the resolution, its centre at ((c + 0.5) res, (r + 0.5) res).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import Delaunay, QhullError

_BIG = np.float64(2**40)


class PrefixMoments:
    """Per-row prefix sums of phi, x*phi and x^2*phi for a stack of K maps of shape (rows, cols).

    ``table`` has shape (3K, rows*(cols+1)): rows 0..K-1 hold S0 of each map, then S1, then S2;
    entry r*(cols+1) + c is the sum over columns < c of row r.  x is measured from the grid's
    centre column in pixels, to keep the second moments well scaled.  Prefix sums are linear in
    phi, so a weighted field's moments are the weighted moments.

    The sums run in torch (float64), about 4x numpy's speed here.  ``update`` refills the same
    buffers: fresh 100 MB allocations per step would cost more in page faults than the sums.
    """

    def __init__(self, maps: np.ndarray):
        maps = self._check(maps)
        k, rows, cols = maps.shape
        self.num_maps, self.rows, self.cols = k, rows, cols
        self.x_offset = cols / 2.0
        self._x = torch.arange(cols, dtype=torch.float64) - self.x_offset
        self._phi = torch.empty((k, rows, cols), dtype=torch.float64)
        self._work = torch.empty((k, rows, cols), dtype=torch.float64)
        self._table = torch.zeros((3, k, rows, cols + 1), dtype=torch.float64)
        self.table = self._table.numpy().reshape(3 * k, rows * (cols + 1))
        self.update(maps)

    @staticmethod
    def _check(maps):
        maps = np.asarray(maps)
        if maps.ndim == 2:
            maps = maps[None]
        if maps.ndim != 3:
            raise ValueError(f"maps must have shape (K, rows, cols), got {maps.shape}")
        return maps

    def update(self, maps: np.ndarray) -> "PrefixMoments":
        maps = self._check(maps)
        if maps.shape != (self.num_maps, self.rows, self.cols):
            raise ValueError(f"maps shape {maps.shape} differs from the table's "
                             f"{(self.num_maps, self.rows, self.cols)}")
        self._phi.copy_(torch.from_numpy(np.ascontiguousarray(maps)))
        for moment in range(3):
            if moment:
                self._phi.mul_(self._x)                 # phi, then x phi, then x^2 phi
            torch.cumsum(self._phi, dim=2, out=self._work)
            self._table[moment, :, :, 1:].copy_(self._work)
        return self

    def update_rows(self, rows: np.ndarray, row_maps: np.ndarray) -> "PrefixMoments":
        """Refill only the given rows; row_maps (K, len(rows), cols) are those rows' new values."""
        rows = np.asarray(rows, dtype=np.int64)
        if row_maps.shape != (self.num_maps, len(rows), self.cols):
            raise ValueError(f"row_maps shape {row_maps.shape} != {(self.num_maps, len(rows), self.cols)}")
        if len(rows) == 0:
            return self
        idx = torch.from_numpy(rows)
        phi = torch.from_numpy(np.ascontiguousarray(row_maps)).to(torch.float64)
        for moment in range(3):
            if moment:
                phi = phi * self._x
            self._table[moment, :, idx, 1:] = torch.cumsum(phi, dim=2)
        return self


@dataclass
class CellMoments:
    """Per-robot Voronoi cell moments for K maps, in pixel units.

    mass[k, i] = sum of phi over the cell; centroid_px[k, i] = (col, row) centre coordinates of the
    phi-weighted centroid (the robot's own position where the mass is zero); cost_px[k] = sum over
    pixels of phi * squared pixel distance to the nearest robot.
    """
    mass: np.ndarray          # (K, N)
    centroid_px: np.ndarray   # (K, N, 2)
    cost_px: np.ndarray       # (K,)
    cell_px: np.ndarray       # (N,) number of pixels in each cell


def _neighbour_lists(p: np.ndarray) -> np.ndarray:
    """Delaunay neighbours of each point, padded with the point itself; dense where Qhull fails."""
    n = len(p)
    dense = np.broadcast_to(np.arange(n), (n, n)).copy()
    if n <= 3:
        return dense
    try:
        tri = Delaunay(p)
    except (QhullError, ValueError):
        return dense
    indptr, indices = tri.vertex_neighbor_vertices
    degree = np.diff(indptr)
    width = max(int(degree.max()), 1)
    out = np.repeat(np.arange(n)[:, None], width, axis=1)
    cols = np.arange(len(indices)) - np.repeat(indptr[:-1], degree)
    out[np.repeat(np.arange(n), degree), cols] = indices
    return out


def _pack(mask: np.ndarray, const: np.ndarray, dy: np.ndarray, denom: np.ndarray):
    """Left-pack the masked entries of each row; padding is a constraint that never binds."""
    n = len(mask)
    count = mask.sum(axis=1)
    width = max(int(count.max()), 1)
    out_c = np.full((n, width), _BIG)
    out_dy = np.zeros((n, width))
    out_den = np.ones((n, width))
    rows, cols = np.nonzero(mask)
    slot = np.arange(len(rows)) - np.repeat(np.cumsum(count) - count, count)
    out_c[rows, slot], out_dy[rows, slot], out_den[rows, slot] = const[mask], dy[mask], denom[mask]
    return out_c, out_dy, out_den


def _min_bound(out: np.ndarray, rows: np.ndarray, const, dy, denom, strict: bool) -> None:
    """out = min(out, min_j u_j), u_j the largest integer with u <= t_j (u < t_j when strict)."""
    # Layout (K, R, N); the min runs as K slab-wise minimums (numpy's axis-0 reduce is slow here).
    t = (2.0 * dy.T)[:, None, :] * rows[None, :, None]
    np.subtract(const.T[:, None, :], t, out=t)
    np.divide(t, denom.T[:, None, :], out=t)   # one rounding: exact wherever the inputs are
    if strict:
        np.ceil(t, out=t)
        t -= 1.0
    else:
        np.floor(t, out=t)
    for slab in t:
        np.minimum(out, slab, out=out)


def intervals_against(p: np.ndarray, rows: np.ndarray, nbr: np.ndarray, cols: int, owners=None):
    """Column interval [lo, hi] of each robot's cell on each given row (pixel-centre units).

    p: (N, 2) positions in pixel-centre units (col, row); rows: (R,) row indices;
    nbr: (N, K) candidate neighbours of each owner (self entries are ignored); owners: the robots
    whose cells are wanted (default all).  Returns lo, hi of shape (R, len(owners)).
    """
    owners = np.arange(len(p)) if owners is None else np.asarray(owners)
    n = len(owners)
    i_idx = owners[:, None]
    x, y = p[owners, 0], p[owners, 1]
    xj, yj = p[nbr, 0], p[nbr, 1]
    a = xj - x[:, None]                      # (N, K)
    dy = yj - y[:, None]
    # d_i <= d_j  <=>  2 a u <= a (x_i + x_j) + dy (y_i + y_j - 2 r).  The same expression for
    # (j, i) is the exact negation, so the two robots' bounds always agree on the bisector.
    const = a * (x[:, None] + xj) + dy * (y[:, None] + yj)
    strict = nbr < i_idx                      # ties go to the lower index
    valid = nbr != i_idx
    denom = np.where(a == 0, 1.0, 2.0 * np.abs(a))
    rows_f = rows.astype(np.float64)
    hi = np.full((len(rows), n), _BIG)
    lo = np.full((len(rows), n), _BIG)        # holds -lo until the end
    # a > 0 bounds u from above; a < 0 bounds -u from above with the same num / |2a|.
    for side, out in ((a > 0, hi), (a < 0, lo)):
        for is_strict in (False, True):
            mask = valid & side & (strict == is_strict)
            if mask.any():
                _min_bound(out, rows_f, *_pack(mask, const, dy, denom), is_strict)
    level = valid & (a == 0)
    if level.any():
        # Same column: the constraint keeps or drops whole rows.
        ii, kk = np.nonzero(level)
        num = const[ii, kk][None] - (2.0 * dy[ii, kk])[None] * rows_f[:, None]     # (R, L)
        drop = np.where(strict[ii, kk][None], num <= 0, num < 0)
        dead = np.zeros((len(rows), n), bool)
        np.logical_or.at(dead.T, ii, drop.T)
        hi[dead] = -1.0
    lo = np.maximum(-lo, 0.0)
    hi = np.minimum(hi, cols - 1.0)
    return lo.astype(np.int64), hi.astype(np.int64)


def _label_rows(p: np.ndarray, rows: np.ndarray, cols: int):
    """Brute-force nearest-robot labelling of whole rows, returned as intervals (last resort)."""
    n = len(p)
    lo = np.zeros((len(rows), n), np.int64)
    hi = np.full((len(rows), n), -1, np.int64)
    u = np.arange(cols, dtype=np.float64)
    for k, r in enumerate(rows):
        d = (u[:, None] - p[None, :, 0]) ** 2 + (r - p[None, :, 1]) ** 2
        label = np.argmin(d, axis=1)
        starts = np.flatnonzero(np.r_[True, label[1:] != label[:-1]])
        ends = np.r_[starts[1:] - 1, cols - 1]
        owners = label[starts]
        if len(np.unique(owners)) != len(owners):
            raise AssertionError("a Voronoi cell row is not an interval")
        lo[k, owners], hi[k, owners] = starts, ends
    return lo, hi


def cell_intervals(positions_px: np.ndarray, rows: int, cols: int):
    """Exact per-row column intervals of every robot's cell, shape (rows, N) each; empty: lo > hi."""
    p = np.asarray(positions_px, dtype=np.float64)
    r = np.arange(rows)
    lo, hi = intervals_against(p, r, _neighbour_lists(p), cols)
    bad = np.flatnonzero(np.maximum(hi - lo + 1, 0).sum(axis=1) != cols)
    if len(bad):
        dense = np.broadcast_to(np.arange(len(p)), (len(p), len(p)))
        lo[bad], hi[bad] = intervals_against(p, r[bad], dense, cols)
        still = bad[np.maximum(hi[bad] - lo[bad] + 1, 0).sum(axis=1) != cols]
        if len(still):
            lo[still], hi[still] = _label_rows(p, r[still], cols)
    return lo, hi


def cell_moments(prefix: PrefixMoments, positions_px: np.ndarray, intervals=None) -> CellMoments:
    """Cell masses, centroids and the coverage cost of every map in ``prefix`` (pixel units)."""
    p = np.asarray(positions_px, dtype=np.float64)
    n, rows, cols, k = len(p), prefix.rows, prefix.cols, prefix.num_maps
    lo, hi = intervals if intervals is not None else cell_intervals(p, rows, cols)
    # Only the (robot, row) pairs whose interval is non-empty, robot-major.
    robot, row = np.nonzero((hi >= lo).T)
    start = row * (cols + 1) + lo[row, robot]
    end = row * (cols + 1) + hi[row, robot] + 1
    at_end = np.take(prefix.table, end, axis=1)
    s = at_end - np.take(prefix.table, start, axis=1)
    # A difference of prefix sums below their rounding error is an empty (zero-mass) interval;
    # left as noise it would send a robot to a meaningless centroid.
    noise = s[:k] <= 8.0 * np.finfo(np.float64).eps * np.abs(at_end[:k])
    s.reshape(3, k, -1)[:, noise] = 0.0
    s = s.T                                                     # (P, 3K): S0 | S1 | S2 per row
    y = (row - rows / 2.0)[:, None]                             # from the centre row: well scaled
    ys0 = y * s[:, :k]
    per_pair = np.concatenate([s, ys0, y * ys0], axis=1)        # (P, 5K)
    counts = np.bincount(robot, minlength=n)
    sums = np.zeros((n, 5 * k))
    has = counts > 0
    if has.any():
        sums[has] = np.add.reduceat(per_pair, (np.cumsum(counts) - counts)[has], axis=0)
    s0, s1, s2, ys0, yys0 = (sums[:, j * k:(j + 1) * k] for j in range(5))    # (N, K) each
    px = (p[:, 0] - prefix.x_offset)[:, None]
    py = (p[:, 1] - rows / 2.0)[:, None]
    # sum phi |q - p|^2 = (S2 - 2 px S1 + px^2 S0) + (sum y^2 S0 - 2 py sum y S0 + py^2 S0)
    cost = (s2 - 2.0 * px * s1 + px * px * s0 + yys0 - 2.0 * py * ys0 + py * py * s0).sum(axis=0)
    zero = ~(s0 > 0)
    safe = np.where(zero, 1.0, s0)
    cx = np.where(zero, p[:, 0:1], s1 / safe + prefix.x_offset)
    cy = np.where(zero, p[:, 1:2], ys0 / safe + rows / 2.0)
    centroid = np.stack([cx.T, cy.T], axis=-1)                  # (K, N, 2)
    cell_px = np.maximum(hi - lo + 1, 0).sum(axis=0)
    return CellMoments(mass=s0.T, centroid_px=centroid, cost_px=cost, cell_px=cell_px)


def to_pixel_units(positions_m: np.ndarray, resolution_m_per_px: float) -> np.ndarray:
    """Metres (origin at the world corner) to pixel-centre units (centres at integers)."""
    return np.asarray(positions_m, dtype=np.float64) / resolution_m_per_px - 0.5


def to_metres(positions_px: np.ndarray, resolution_m_per_px: float) -> np.ndarray:
    return (np.asarray(positions_px, dtype=np.float64) + 0.5) * resolution_m_per_px


class CoverageGeometry:
    """Coverage cost and Voronoi centroids of robot positions (metres) for a fixed stack of maps.

    Maps hold density per square metre; cost is sum over pixels of phi * |q - p|^2 * pixel area,
    i.e. the paper's J with f(x) = x^2 on pixel centres, in m^2 for unit-mass fields.
    """

    def __init__(self, maps: np.ndarray, resolution_m_per_px: float):
        self.res = float(resolution_m_per_px)
        self.prefix = PrefixMoments(maps)

    def evaluate(self, positions_m: np.ndarray, intervals=None):
        """Returns (costs (K,), masses (K, N), centroids_m (K, N, 2)) from one geometry pass."""
        p = to_pixel_units(positions_m, self.res)
        cm = cell_moments(self.prefix, p, intervals)
        area = self.res * self.res
        cost = cm.cost_px * area * area          # phi*area per pixel, distances^2 in m^2
        return cost, cm.mass * area, to_metres(cm.centroid_px, self.res)

    def costs(self, positions_m: np.ndarray) -> np.ndarray:
        return self.evaluate(positions_m)[0]
