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
_NOISE = 8.0 * np.finfo(np.float64).eps


class PrefixMoments:
    """Per-row prefix sums of phi, x*phi and x^2*phi for a stack of K maps of shape (rows, cols).

    Each row is cut into blocks of ``block`` columns (W; one block of the whole row by default).
    ``table`` (shape (rows*nb*(W+1), 3K)) holds the sums within a block: entry
    [(r*nb + b)*(W+1) + j, m*K + k] is the sum of x^m phi_k over columns bW .. bW+j-1 of row r;
    ``offsets`` (shape (rows*(nb+1), 3K)) holds, at r*(nb+1) + b, the sum over all columns before
    block b: the running sum of the block totals.  The sum over columns < c is offsets + table at
    c's block and place in it; with one block the offsets are zero and the table is the plain row
    prefix sum.  x is measured from the grid's centre column in pixels, to keep the second moments
    well scaled.  Prefix sums are linear in phi, so a weighted field's moments are the weighted
    moments.  The 3K moments of an entry are adjacent in memory: a cell pass gathers a few table
    rows per (robot, row) pair, not 6K scattered numbers.

    ``update_rows`` refills whole rows, ``update_blocks`` only the blocks that changed: with
    blocks, the thin strip of new world that a step reveals costs a few blocks per row, not whole
    rows.  Every entry is computed the same way however it is reached, so a full ``update`` and any
    sequence of partial refills to the same maps give the same table, bit for bit.

    The sums run in torch (float64) through fixed scratch buffers: fresh 100 MB allocations per
    step would cost more in page faults than the sums.
    """

    _CHUNK_PX = 65536       # values per map and pass (bounded scratch)

    def __init__(self, maps: np.ndarray, block: int | None = None):
        maps = self._check(maps)
        k, rows, cols = maps.shape
        self.num_maps, self.rows, self.cols = k, rows, cols
        self.block = w = cols if block is None else max(1, min(int(block), cols))
        self.num_blocks = nb = -(-cols // w)
        self.x_offset = cols / 2.0
        self._x = torch.arange(nb * w, dtype=torch.float64) - self.x_offset     # padding columns hold phi = 0
        chunk = min(max(self._CHUNK_PX // w, nb), rows * nb)           # blocks per pass, >= one row
        self._scratch = (torch.empty((k, chunk, w), dtype=torch.float64),
                         torch.empty((3, k, chunk, w), dtype=torch.float64))
        self._table = torch.zeros((rows * nb, w + 1, 3, k), dtype=torch.float64)
        self._offsets = torch.zeros((rows, nb + 1, 3 * k), dtype=torch.float64)
        self.table = self._table.numpy().reshape(rows * nb * (w + 1), 3 * k)
        self.offsets = self._offsets.numpy().reshape(rows * (nb + 1), 3 * k)
        self.update(maps)

    @staticmethod
    def _check(maps):
        maps = np.asarray(maps)
        if maps.ndim == 2:
            maps = maps[None]
        if maps.ndim != 3:
            raise ValueError(f"maps must have shape (K, rows, cols), got {maps.shape}")
        return maps

    def _blocks(self, maps: np.ndarray) -> torch.Tensor:
        """(K, R, cols) -> (K, R*nb, W) blocks, zero-padded on the right."""
        t = torch.from_numpy(np.ascontiguousarray(maps))
        pad = self.num_blocks * self.block - self.cols
        if pad:
            t = torch.nn.functional.pad(t, (0, pad))
        return t.reshape(self.num_maps, -1, self.block)

    def update(self, maps: np.ndarray) -> "PrefixMoments":
        maps = self._check(maps)
        if maps.shape != (self.num_maps, self.rows, self.cols):
            raise ValueError(f"maps shape {maps.shape} differs from the table's "
                             f"{(self.num_maps, self.rows, self.cols)}")
        step = self._scratch[0].shape[1] // self.num_blocks        # whole rows per pass
        for r in range(0, self.rows, step):
            n = min(step, self.rows - r) * self.num_blocks
            self._fill(range(r * self.num_blocks, r * self.num_blocks + n), self._blocks(maps[:, r:r + step]))
        self._fill_offsets(np.arange(self.rows))
        return self

    def update_rows(self, rows: np.ndarray, row_maps: np.ndarray) -> "PrefixMoments":
        """Refill the given rows; row_maps (K, len(rows), cols) are those rows' new values."""
        rows = np.asarray(rows, dtype=np.int64)
        if row_maps.shape != (self.num_maps, len(rows), self.cols):
            raise ValueError(f"row_maps shape {row_maps.shape} != {(self.num_maps, len(rows), self.cols)}")
        if len(rows) == 0:
            return self
        nb = self.num_blocks
        ids = (rows[:, None] * nb + np.arange(nb)).ravel()
        values = self._blocks(row_maps)
        step = self._scratch[0].shape[1]
        for s in range(0, len(ids), step):
            self._fill(ids[s:s + step], values[:, s:s + step])
        self._fill_offsets(rows)
        return self

    def block_ids(self, boxes) -> np.ndarray:
        """Sorted ids (row * num_blocks + block) of the blocks that meet any of the half-open boxes
        (row0, row1, col0, col1)."""
        hit = np.zeros((self.rows, self.num_blocks), bool)
        for r0, r1, c0, c1 in boxes:
            r0, r1, c0, c1 = max(r0, 0), min(r1, self.rows), max(c0, 0), min(c1, self.cols)
            if r1 > r0 and c1 > c0:
                hit[r0:r1, c0 // self.block:(c1 - 1) // self.block + 1] = True
        return np.flatnonzero(hit)

    def block_pixels(self, ids: np.ndarray):
        """Row (P, 1) and column (P, W) indices of the pixels of blocks ``ids``, to index a map with
        (columns past the map's edge repeat its last column; ``update_blocks`` zeroes them)."""
        ids = np.asarray(ids, dtype=np.int64)
        cols = (ids % self.num_blocks * self.block)[:, None] + np.arange(self.block)
        return (ids // self.num_blocks)[:, None], np.minimum(cols, self.cols - 1)

    def update_blocks(self, ids: np.ndarray, values: np.ndarray) -> "PrefixMoments":
        """Refill the blocks ``ids`` (sorted, unique; see ``block_ids``) from their new values
        (K, len(ids), W), e.g. ``maps[:, *block_pixels(ids)]``; the other blocks must be unchanged."""
        ids = np.asarray(ids, dtype=np.int64)
        if values.shape != (self.num_maps, len(ids), self.block):
            raise ValueError(f"values shape {values.shape} != {(self.num_maps, len(ids), self.block)}")
        if len(ids) == 0:
            return self
        values = torch.from_numpy(np.ascontiguousarray(values))
        pad = self.num_blocks * self.block - self.cols
        if pad:
            values = values.clone()
            values[:, ids % self.num_blocks == self.num_blocks - 1, self.block - pad:] = 0
        step = self._scratch[0].shape[1]
        for s in range(0, len(ids), step):
            self._fill(ids[s:s + step], values[:, s:s + step])
        self._fill_offsets(np.unique(ids // self.num_blocks))
        return self

    def _fill(self, ids, values: torch.Tensor) -> None:
        """Within-block sums of (row, block) pairs ``ids`` (an array, or a range of consecutive
        ids) from their values (K, len(ids), W)."""
        nb, w, n = self.num_blocks, self.block, len(ids)
        v, out = self._scratch[0][:, :n], self._scratch[1][:, :, :n]
        v.copy_(values)
        x = self._x if nb == 1 else self._x.view(nb, w)[torch.from_numpy(np.asarray(ids) % nb)]   # (W,) / (n, W)
        for moment in range(3):
            if moment:
                v.mul_(x)                               # phi, then x phi, then x^2 phi
            torch.cumsum(v, dim=2, out=out[moment])
        if isinstance(ids, range):
            self._table[ids.start:ids.stop, 1:].copy_(out.permute(2, 3, 0, 1))
        else:
            self._table.numpy()[ids, 1:] = out.numpy().transpose(2, 3, 0, 1)

    def _fill_offsets(self, rows: np.ndarray) -> None:
        """Running sums of the block totals of the given rows (sequential, so bit-reproducible)."""
        nb, w = self.num_blocks, self.block
        if nb == 1:
            return                                      # one block: the offsets stay zero
        rows = np.asarray(rows, dtype=np.int64)
        totals = self._table.numpy().reshape(self.rows, nb, w + 1, -1)[rows, :, w]    # (R, nb, 3K)
        self._offsets.numpy()[rows, 1:] = np.cumsum(totals, axis=1)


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


def _min_ratio(out: np.ndarray, rows: np.ndarray, const, dy, denom) -> None:
    """out = min(out, min_j t_j) with t_j = (const_j - 2 dy_j r) / denom_j, layout (R, N).

    One rounding per t_j: exact wherever the inputs are.  Slab by slab, in cache.
    """
    t = np.empty_like(out)
    dy2 = 2.0 * dy
    for j in range(const.shape[1]):
        np.multiply(dy2[:, j], rows[:, None], out=t)
        np.subtract(const[:, j], t, out=t)
        np.divide(t, denom[:, j], out=t)
        np.minimum(out, t, out=out)


def _bound(rows: np.ndarray, mask, const, dy, denom, strict) -> np.ndarray:
    """min_j u_j over the masked constraints of each robot, u_j the largest integer with u <= t_j
    (u < t_j for strict ones).  floor and ceil - 1 are monotone, so they apply to min_j t_j."""
    out = np.full((len(rows), len(mask)), _BIG)
    for is_strict in (False, True):
        m = mask & (strict == is_strict)
        if m.any():
            t = np.full_like(out, _BIG)
            _min_ratio(t, rows, *_pack(m, const, dy, denom))
            if is_strict:
                np.ceil(t, out=t)
                t -= 1.0
            else:
                np.floor(t, out=t)
            np.minimum(out, t, out=out)
    return out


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
    # a > 0 bounds u from above; a < 0 bounds -u from above with the same num / |2a|.
    hi = _bound(rows_f, valid & (a > 0), const, dy, denom, strict)
    lo = _bound(rows_f, valid & (a < 0), const, dy, denom, strict)      # holds -lo until the end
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


def local_intervals(local: np.ndarray, count: np.ndarray, size: int):
    """Row intervals of each robot's cell among itself and its neighbours, inside its own window.

    local: (N, 1 + K, 2) pixel-centre coordinates in each robot's window (col, row), the robot
    first, then its neighbours; entries past 1 + count[i] are padding.  Returns lo, hi of shape
    (N, size) (int64; empty rows have lo > hi).  Every window row of every robot in one pass: the
    same per-element arithmetic as ``intervals_against`` with the robot as owner 0, so ties go to
    the robot itself (no constraint is strict) and one robot alone gets the same integers.
    """
    n, k1, _ = local.shape
    x, y = local[:, :1, 0], local[:, :1, 1]
    xj, yj = local[:, 1:, 0], local[:, 1:, 1]
    valid = np.arange(k1 - 1)[None, :] < count[:, None]
    a = xj - x                                  # (N, K)
    dy = yj - y
    const = a * (x + xj) + dy * (y + yj)
    denom = np.where(a == 0, 1.0, 2.0 * np.abs(a))
    rows_f = np.arange(size, dtype=np.float64)
    hi = np.full((n, size), _BIG)
    lo = np.full((n, size), _BIG)               # holds -lo until the end
    for side, out in ((a > 0, hi), (a < 0, lo)):
        mask = valid & side
        if mask.any():
            _min_ratio(out.T, rows_f, *_pack(mask, const, dy, denom))      # (R, N) views
            np.floor(out, out=out)
    level = valid & (a == 0)
    if level.any():
        ii, kk = np.nonzero(level)
        num = const[ii, kk][:, None] - (2.0 * dy[ii, kk])[:, None] * rows_f[None, :]   # (L, R)
        dead = np.zeros((n, size), bool)
        np.logical_or.at(dead, ii, num < 0)
        hi[dead] = -1.0
    lo = np.maximum(-lo, 0.0)
    hi = np.minimum(hi, size - 1.0)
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


def area_centroids_px(intervals, positions_px: np.ndarray) -> np.ndarray:
    """Area centroid (col, row pixel-centre units) of each robot's cell: the mean of its pixel
    centres; a robot whose cell has no pixel keeps its position.  Closed form per row interval."""
    lo, hi = intervals                                           # (rows, N)
    count = np.maximum(hi - lo + 1, 0).astype(np.float64)
    area = count.sum(axis=0)
    sum_col = (count * (lo + hi) * 0.5).sum(axis=0)
    sum_row = (count * np.arange(lo.shape[0], dtype=np.float64)[:, None]).sum(axis=0)
    out = np.array(positions_px, dtype=np.float64, copy=True)
    has = area > 0
    out[has, 0] = sum_col[has] / area[has]
    out[has, 1] = sum_row[has] / area[has]
    return out


def _interval_sums(prefix: PrefixMoments, row: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Sums (P, 3K) over columns lo..hi of each given row, and the S0 prefix sums at hi + 1 (P, K)."""
    nb, w, k = prefix.num_blocks, prefix.block, prefix.num_maps
    b_lo, b_hi = lo // w, hi // w
    base = row * nb
    at_lo = np.take(prefix.table, (base + b_lo) * (w + 1) + (lo - b_lo * w), axis=0)
    at_hi = np.take(prefix.table, (base + b_hi) * (w + 1) + (hi - b_hi * w + 1), axis=0)
    if nb == 1:                                 # no offsets: the plain row prefix sums
        return at_hi - at_lo, at_hi[:, :k]
    off_lo = np.take(prefix.offsets, row * (nb + 1) + b_lo, axis=0)
    off_hi = np.take(prefix.offsets, row * (nb + 1) + b_hi, axis=0)
    s = (off_hi - off_lo) + (at_hi - at_lo)
    return s, off_hi[:, :k] + at_hi[:, :k]


def cell_moments(prefix: PrefixMoments, positions_px: np.ndarray, intervals=None) -> CellMoments:
    """Cell masses, centroids and the coverage cost of every map in ``prefix`` (pixel units)."""
    p = np.asarray(positions_px, dtype=np.float64)
    n, rows, cols, k = len(p), prefix.rows, prefix.cols, prefix.num_maps
    lo, hi = intervals if intervals is not None else cell_intervals(p, rows, cols)
    # Only the (robot, row) pairs whose interval is non-empty, robot-major.
    robot, row = np.nonzero((hi >= lo).T)
    s, at_end = _interval_sums(prefix, row, lo[row, robot], hi[row, robot])
    # A difference of prefix sums below their rounding error is an empty (zero-mass) interval;
    # left as noise it would send a robot to a meaningless centroid.
    noise = s[:, :k] <= _NOISE * np.abs(at_end)
    if noise.any():
        s.reshape(-1, 3, k).transpose(1, 0, 2)[:, noise] = 0.0     # all three moments of those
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
