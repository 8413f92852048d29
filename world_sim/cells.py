"""The Voronoi cells of the robots as polygons, for pictures and markers (the costs use geometry.py).

A cell is the square world clipped by every bisector half-plane |x - p_i|^2 <= |x - p_j|^2, i.e.
2 (p_j - p_i) . x <= |p_j|^2 - |p_i|^2: the exact continuous cell, whose pixels are the ones
``geometry.cell_intervals`` assigns to robot i (up to ties on the bisectors).  Meant for drawing, not
for the control loop: world_sim's /viz markers call it about once a second.  Each cell is clipped by
the nearest robots first, and a robot farther than twice the cell's reach cannot cut it, so a call
costs about N times a cell's neighbours, not N^2 clips.
"""
from __future__ import annotations

import numpy as np


def _clip(poly: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Sutherland-Hodgman: the part of a convex polygon (V, 2) with normal . x <= offset."""
    if len(poly) == 0:
        return poly
    side = poly @ normal - offset
    if (side <= 0).all():
        return poly                      # nothing to cut: the loop below would copy every vertex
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
    distance = np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(axis=-1))
    # Nearest robots first: they shrink the cell fastest.  A vertex within `reach` of p_i is on i's side
    # of the bisector with p_j when reach < |p_j - p_i| / 2, so once the next robot is farther than
    # twice the reach, no later one can cut the cell (the slack covers rounding).
    slack = 1e-6 * max(1.0, float(size_m))
    cells = []
    for i in range(len(p)):
        poly, reach = square, _reach(square, p[i])
        for j in np.argsort(distance[i], kind="stable"):
            if distance[i, j] > 2.0 * (reach + slack):
                break
            normal = 2.0 * (p[j] - p[i])
            if j != i and normal.any():
                clipped = _clip(poly, normal, sq[j] - sq[i])
                if clipped is not poly:
                    poly, reach = clipped, _reach(clipped, p[i])
        cells.append(poly)
    return cells


def _reach(poly: np.ndarray, centre: np.ndarray) -> float:
    """The largest distance from ``centre`` to a vertex of the convex polygon (its farthest point)."""
    return float(np.sqrt(((poly - centre) ** 2).sum(axis=1).max())) if len(poly) else 0.0
