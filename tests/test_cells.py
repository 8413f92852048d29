"""world_sim/cells.py: the Voronoi polygons tile the world and hold exactly the pixels that
geometry.cell_intervals gives each robot (pixel centres off the bisectors)."""
import numpy as np

from world_sim.cells import voronoi_polygons
from world_sim.geometry import cell_intervals, to_pixel_units


def _inside(poly: np.ndarray, pts: np.ndarray, tol: float) -> np.ndarray:
    """Points inside a counter-clockwise convex polygon, with a tolerance band (metres)."""
    ok = np.ones(len(pts), bool)
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        edge, rel = b - a, pts - a
        cross = edge[0] * rel[:, 1] - edge[1] * rel[:, 0]
        ok &= cross >= -tol * np.hypot(*edge)
    return ok


def _area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_polygons_tile_the_world_and_match_the_pixel_cells():
    rng = np.random.default_rng(5)
    size_m, res = 64.0, 1.0
    for n in (1, 2, 7, 30):
        p = rng.uniform(0, size_m, (n, 2))
        polys = voronoi_polygons(p, size_m)
        assert len(polys) == n and all(_area(q) > 0 for q in polys)            # counter-clockwise, non-empty
        assert abs(sum(_area(q) for q in polys) - size_m ** 2) < 1e-6
        for i, q in enumerate(polys):
            assert _inside(q, p[i:i + 1], 1e-9)[0]                              # a robot lies in its own cell
        rows = cols = int(size_m / res)
        lo, hi = cell_intervals(to_pixel_units(p, res), rows, cols)
        r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
        owner = np.full((rows, cols), -1)
        for i in range(n):
            owner[(c >= lo[:, i][:, None]) & (c <= hi[:, i][:, None])] = i
        centres = np.stack([(c.ravel() + 0.5) * res, (r.ravel() + 0.5) * res], axis=1)
        d = ((centres[:, None, :] - p[None]) ** 2).sum(-1)
        clear = np.sort(d, axis=1)[:, 1] - d.min(axis=1) > 1e-6 if n > 1 else np.ones(len(d), bool)
        for i, q in enumerate(polys):
            mine = owner.ravel() == i
            assert (_inside(q, centres[mine & clear], 1e-9)).all()
            assert not _inside(q, centres[~mine & clear], -1e-9).any()


def test_coincident_robots_share_their_cell():
    polys = voronoi_polygons(np.array([[10.0, 10.0], [10.0, 10.0], [50.0, 50.0]]), 64.0)
    assert np.allclose(polys[0], polys[1]) and abs(_area(polys[0]) + _area(polys[2]) - 64.0 ** 2) < 1e-6


def _all_pairs_polygons(p: np.ndarray, size_m: float) -> list[np.ndarray]:
    """The plain O(N^2) construction, every bisector clipped in index order (what cells.py did)."""
    from world_sim.cells import _clip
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


def _vertices(poly: np.ndarray) -> np.ndarray:
    """A polygon's distinct vertices, rounded to 1 um and sorted: its shape whatever the clip order."""
    return np.unique(np.round(poly, 6), axis=0)


def test_nearest_first_clipping_gives_the_all_pairs_polygons():
    rng = np.random.default_rng(11)
    for n, size_m in ((2, 64.0), (9, 100.0), (64, 1448.0), (128, 2048.0)):
        p = rng.uniform(0, size_m, (n, 2))
        p[: n // 4, 0] = 0.0                                       # robots on the border
        p[n // 4: n // 2] = np.round(p[n // 4: n // 2] / 64) * 64   # on a lattice: ties on bisectors
        if n > 3:
            p[3] = p[2]                                            # two robots on one point
        fast, plain = voronoi_polygons(p, size_m), _all_pairs_polygons(p, size_m)
        assert len(fast) == len(plain) == n
        for i, (a, b) in enumerate(zip(fast, plain)):
            assert abs(_area(a) - _area(b)) <= 1e-9 * size_m ** 2, (n, i)
            assert np.array_equal(_vertices(a), _vertices(b)), (n, i, a, b)
