"""The Voronoi cells of the robots as polygons, for pictures and markers (the costs use geometry.py).

A cell is the square world clipped by every bisector half-plane |x - p_i|^2 <= |x - p_j|^2, i.e.
2 (p_j - p_i) . x <= |p_j|^2 - |p_i|^2: the exact continuous cell, whose pixels are the ones
``geometry.cell_intervals`` assigns to robot i (up to ties on the bisectors).  O(N^2) per call:
meant for drawing, not for the control loop.
"""
from __future__ import annotations

import numpy as np


def _clip(poly: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Sutherland-Hodgman: the part of a convex polygon (V, 2) with normal . x <= offset."""
    if len(poly) == 0:
        return poly
    side = poly @ normal - offset
    out = []
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        sa, sb = side[k], side[(k + 1) % len(poly)]
        if sa <= 0:
            out.append(a)
        if (sa < 0 < sb) or (sb < 0 < sa):
            out.append(a + (b - a) * (sa / (sa - sb)))
    return np.array(out, np.float64).reshape(-1, 2)


def voronoi_polygons(positions_m: np.ndarray, size_m: float) -> list[np.ndarray]:
    """Robot i's Voronoi cell inside [0, size_m]^2 as a convex polygon (V_i, 2), counter-clockwise.
    Robots on the same point share one cell (each gets all of it)."""
    p = np.asarray(positions_m, np.float64).reshape(-1, 2)
    square = np.array([[0.0, 0.0], [size_m, 0.0], [size_m, size_m], [0.0, size_m]])
    sq = (p ** 2).sum(axis=1)
    cells = []
    for i in range(len(p)):
        poly = square
        for j in range(len(p)):
            normal = 2.0 * (p[j] - p[i])
            if j != i and normal.any():
                poly = _clip(poly, normal, sq[j] - sq[i])
        cells.append(poly)
    return cells
