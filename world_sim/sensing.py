"""Local sensing and the maps a robot accumulates from it.

A robot at pixel (c, r) senses the window of ``w`` x ``w`` pixels with origin (c - w/2, r - w/2),
every field at once, with zeros outside the world.  It keeps one importance map per field (what it
has seen so far) and a boundary map that marks the out-of-world pixels it has seen; the boundary
map is padded by half a local map on every side so that crops near the edge need no special case.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Observation:
    """One robot's sensor reading: every field on a window, origin in world pixels (may be < 0)."""
    origin_col_px: int
    origin_row_px: int
    values: np.ndarray        # (M, h, w) float32 density, zero outside the world
    inside_world: np.ndarray  # (h, w) bool


def position_to_pixel(position_m: np.ndarray, resolution_m_per_px: float, size_px: int) -> np.ndarray:
    """Pixel (col, row) that contains each position, clamped to the grid; shape (..., 2) int."""
    px = np.floor(np.asarray(position_m, dtype=np.float64) / resolution_m_per_px).astype(np.int64)
    return np.clip(px, 0, size_px - 1)


def window_slices(origin: int, size: int, limit: int):
    """(world slice, window slice) of a 1-D window [origin, origin + size) clipped to [0, limit)."""
    lo, hi = max(origin, 0), min(origin + size, limit)
    if hi <= lo:
        return slice(0, 0), slice(0, 0)
    return slice(lo, hi), slice(lo - origin, hi - origin)


def sense(fields: np.ndarray, pixel: np.ndarray, window_px: int) -> Observation:
    """Read every field on the robot-centred window; zeros outside the world."""
    m, rows, cols = fields.shape
    oc, orow = int(pixel[0]) - window_px // 2, int(pixel[1]) - window_px // 2
    values = np.zeros((m, window_px, window_px), np.float32)
    inside = np.zeros((window_px, window_px), bool)
    wr, lr = window_slices(orow, window_px, rows)
    wc, lc = window_slices(oc, window_px, cols)
    values[:, lr, lc] = fields[:, wr, wc]
    inside[lr, lc] = True
    return Observation(oc, orow, values, inside)


class ObservationMaps:
    """What one robot (or, for the centralized baselines, the whole team) has seen so far."""

    _MAX_LOG = 4096         # change boxes kept for changes_since
    _CACHE_BLOCK = 64       # pixels per side of weighted_window's cache blocks

    def __init__(self, num_fields: int, size_px: int, pad_px: int):
        self.size_px, self.pad_px = size_px, pad_px
        self.importance = np.zeros((num_fields, size_px, size_px), np.float32)
        self.seen = np.zeros((size_px, size_px), bool)
        # row_version[r] = version of the last integrate that changed row r, and a log of the
        # changed boxes of the latest integrates (for incremental users).
        self.version = 0
        self.row_version = np.zeros(size_px, np.int64)
        self._changes: list[tuple[int, int, int, int, int]] = []     # (version, row0, row1, col0, col1)
        self._changes_floor = 0          # the log holds every change after this version
        # weighted_window's cache: the weighted map for the last weights, valid block by block.
        self._cache_w = None
        self._cache_map = None
        self._cache_valid = None
        self.boundary = np.zeros((size_px + 2 * pad_px,) * 2, np.uint8)
        # Observations integrated so far: while it stays, nothing in these maps changed (a key for
        # caches of what is read from them, the boundary map included, which ``version`` ignores).
        self.integrations = 0

    def integrate(self, obs: Observation) -> None:
        m, h, w = obs.values.shape
        if m != self.importance.shape[0] or obs.inside_world.shape != (h, w):
            raise ValueError(f"observation values have shape {obs.values.shape} and inside_world "
                             f"{obs.inside_world.shape}; expected ({self.importance.shape[0]}, h, w) and (h, w)")
        if not np.isfinite(obs.values).all():
            raise ValueError("observation values contain NaN or Inf")
        self.integrations += 1
        wr, lr = window_slices(obs.origin_row_px, h, self.size_px)
        wc, lc = window_slices(obs.origin_col_px, w, self.size_px)
        new_values = obs.values[:, lr, lc]
        changed = (~self.seen[wr, wc]) | (self.importance[:, wr, wc] != new_values).any(axis=0)
        changed_rows = np.flatnonzero(changed.any(axis=1))
        if len(changed_rows):
            self.version += 1
            self.row_version[wr.start + changed_rows] = self.version
            changed_cols = np.flatnonzero(changed[changed_rows[0]:changed_rows[-1] + 1].any(axis=0))
            self._changes.append((self.version, wr.start + int(changed_rows[0]), wr.start + int(changed_rows[-1]) + 1,
                                  wc.start + int(changed_cols[0]), wc.start + int(changed_cols[-1]) + 1))
            if len(self._changes) > self._MAX_LOG:
                drop = len(self._changes) // 2
                self._changes_floor = self._changes[drop - 1][0]
                del self._changes[:drop]
        self.importance[:, wr, wc] = new_values
        self.seen[wr, wc] = True
        if len(changed_rows) and self._cache_valid is not None:
            self._update_cache(*self._changes[-1][1:])
        # Out-of-world pixels of the window, in padded coordinates (clipped to the padding).
        pr, plr = window_slices(obs.origin_row_px + self.pad_px, h, self.boundary.shape[0])
        pc, plc = window_slices(obs.origin_col_px + self.pad_px, w, self.boundary.shape[1])
        outside = ~obs.inside_world[plr, plc]
        self.boundary[pr, pc] |= outside.astype(np.uint8)

    def changes_since(self, version: int):
        """Boxes (row0, row1, col0, col1), half-open in world pixels, that cover every change after
        ``version``; None when the log no longer reaches back that far."""
        if version < self._changes_floor:
            return None
        return [box[1:] for box in self._changes if box[0] > version]

    def _weights(self, weights: np.ndarray) -> np.ndarray:
        w = np.asarray(weights, np.float32)
        if w.shape != (self.importance.shape[0],):
            raise ValueError(f"field weights must have shape ({self.importance.shape[0]},), got {w.shape}")
        return w

    def weighted(self, weights: np.ndarray, rows=slice(None), cols=slice(None), out=None) -> np.ndarray:
        """sum_m weights[m] * importance[m] on a sub-grid (float32: maps hold float32 anyway)."""
        w = self._weights(weights)
        out = np.multiply(self.importance[0, rows, cols], w[0], out=out)
        for m in range(1, len(w)):
            out += self.importance[m, rows, cols] * w[m]    # strided sub-grids: no reshape copy
        return out

    def weighted_window(self, weights: np.ndarray, origin_col_px: int, origin_row_px: int,
                        width_px: int, height_px: int, copy: bool = True) -> np.ndarray:
        """Weighted importance on any window (origin in world pixels), zeros outside the world.

        Served from a cache of the weighted map for the last weights, refilled block by block
        where the weights or the maps changed: a robot reads nearly the same window every step.
        The cached values are ``weighted``'s, bit for bit.  copy=False may return a read-only view
        (valid until the next integrate or weights change).
        """
        w = self._weights(weights)
        wr, lr = window_slices(origin_row_px, height_px, self.size_px)
        wc, lc = window_slices(origin_col_px, width_px, self.size_px)
        if wr.stop > wr.start and wc.stop > wc.start:
            self._refresh_cache(w, wr, wc)
            if not copy and wr.stop - wr.start == height_px and wc.stop - wc.start == width_px:
                view = self._cache_map[wr, wc]
                view.flags.writeable = False
                return view
        out = np.zeros((height_px, width_px), np.float32)
        if wr.stop > wr.start and wc.stop > wc.start:
            out[lr, lc] = self._cache_map[wr, wc]
        return out

    def _update_cache(self, r0: int, r1: int, c0: int, c1: int) -> None:
        """The maps changed on a box: refill it in the cached weighted map where that is valid."""
        b = self._CACHE_BLOCK
        blocks = self._cache_valid[r0 // b:(r1 - 1) // b + 1, c0 // b:(c1 - 1) // b + 1]
        if blocks.all():
            self.weighted(self._cache_w, slice(r0, r1), slice(c0, c1), out=self._cache_map[r0:r1, c0:c1])
        else:
            blocks[...] = False

    def _refresh_cache(self, w: np.ndarray, wr: slice, wc: slice) -> None:
        """Make the cached weighted map valid for weights w on the world window (wr, wc)."""
        b, s = self._CACHE_BLOCK, self.size_px
        if self._cache_map is None:
            self._cache_map = np.empty((s, s), np.float32)
            self._cache_valid = np.zeros((-(-s // b),) * 2, bool)
        if self._cache_w is None or not np.array_equal(self._cache_w, w):
            self._cache_w = w.copy()
            self._cache_valid[:] = False
        br, bc = slice(wr.start // b, (wr.stop - 1) // b + 1), slice(wc.start // b, (wc.stop - 1) // b + 1)
        for i, j in zip(*np.nonzero(~self._cache_valid[br, bc])):
            rows = slice((br.start + i) * b, min((br.start + i + 1) * b, s))
            cols = slice((bc.start + j) * b, min((bc.start + j + 1) * b, s))
            self.weighted(w, rows, cols, out=self._cache_map[rows, cols])
            self._cache_valid[br.start + i, bc.start + j] = True

    def boundary_window(self, origin_col_px: int, origin_row_px: int, size_px: int) -> np.ndarray:
        """The (size x size) uint8 boundary map on a window (origin in world pixels), zeros beyond the
        padding.  A read-only view where the padding covers the window (always, for crops up to twice
        the padding): a crop reads it every step and need not copy it."""
        br, blr = window_slices(origin_row_px + self.pad_px, size_px, self.boundary.shape[0])
        bc, blc = window_slices(origin_col_px + self.pad_px, size_px, self.boundary.shape[1])
        if br.stop - br.start == size_px and bc.stop - bc.start == size_px:
            view = self.boundary[br, bc]
            view.flags.writeable = False
            return view
        out = np.zeros((size_px, size_px), np.uint8)
        out[blr, blc] = self.boundary[br, bc]
        return out

    def crop(self, weights: np.ndarray, pixel: np.ndarray, size_px: int):
        """Robot-centred (size x size) crops of the weighted importance and of the boundary map."""
        oc, orow = int(pixel[0]) - size_px // 2, int(pixel[1]) - size_px // 2
        imp = self.weighted_window(weights, oc, orow, size_px, size_px)
        bnd = self.boundary_window(oc, orow, size_px).astype(np.float32)
        return imp, bnd
