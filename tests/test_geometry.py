"""Exact Voronoi geometry against brute-force nearest-robot labelling of pixel centres."""
import numpy as np
import pytest

from world_sim.geometry import CoverageGeometry, PrefixMoments, cell_intervals, cell_moments


def brute_labels(p_px, rows, cols):
    """Nearest robot of every pixel centre, ties to the lower index (argmin takes the first)."""
    u, r = np.meshgrid(np.arange(cols, dtype=float), np.arange(rows, dtype=float))
    labels = np.empty((rows, cols), np.int64)
    for s in range(0, rows, 64):
        d = (u[s:s + 64, :, None] - p_px[:, 0]) ** 2 + (r[s:s + 64, :, None] - p_px[:, 1]) ** 2
        labels[s:s + 64] = np.argmin(d, axis=2)
    return labels


def interval_labels(lo, hi, rows, cols):
    labels = np.full((rows, cols), -1)
    for i in range(lo.shape[1]):
        for r in range(rows):
            if hi[r, i] >= lo[r, i]:
                assert (labels[r, lo[r, i]:hi[r, i] + 1] == -1).all(), "cells overlap"
                labels[r, lo[r, i]:hi[r, i] + 1] = i
    return labels


def brute_moments(maps, p_px, labels):
    n = len(p_px)
    rows, cols = labels.shape
    u, r = np.meshgrid(np.arange(cols, dtype=float), np.arange(rows, dtype=float))
    d2 = (u - p_px[labels, 0]) ** 2 + (r - p_px[labels, 1]) ** 2
    mass = np.stack([np.bincount(labels.ravel(), m.ravel(), n) for m in maps])
    mx = np.stack([np.bincount(labels.ravel(), (m * u).ravel(), n) for m in maps])
    my = np.stack([np.bincount(labels.ravel(), (m * r).ravel(), n) for m in maps])
    cost = np.array([(m * d2).sum() for m in maps])
    return mass, mx, my, cost


CASES = {
    "uniform": lambda rng, n, s: rng.uniform(-0.5, s - 0.5, (n, 2)),
    "on_pixel_centres": lambda rng, n, s: rng.integers(0, s, (n, 2)).astype(float),
    "half_pixel_grid": lambda rng, n, s: rng.integers(0, 2 * s, (n, 2)) / 2.0,
    "coincident_x": lambda rng, n, s: np.column_stack([np.full(n, rng.integers(0, s)), rng.uniform(0, s, n)]),
    "coincident_y": lambda rng, n, s: np.column_stack([rng.uniform(0, s, n), np.full(n, float(rng.integers(0, s)))]),
    "outside_support": lambda rng, n, s: rng.uniform(-3 * s, 4 * s, (n, 2)),
    "duplicates": lambda rng, n, s: np.repeat(rng.integers(0, s, (max(n // 2, 1), 2)).astype(float), 2, axis=0)[:n],
    "lattice": lambda rng, n, s: np.stack(np.meshgrid(np.arange(1, s, 4.0), np.arange(1, s, 4.0)), -1).reshape(-1, 2)[:n],
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("n", [1, 2, 7, 32, 128])
def test_intervals_match_brute_force(case, n):
    rng = np.random.default_rng(abs(hash((case, n))) % 2**32)
    for trial in range(6):
        size = int(rng.integers(16, 80))
        p = CASES[case](rng, n, size)
        lo, hi = cell_intervals(p, size, size + trial)       # also non-square grids
        np.testing.assert_array_equal(interval_labels(lo, hi, size, size + trial),
                                      brute_labels(p, size, size + trial))


@pytest.mark.parametrize("n", [1, 5, 32, 128])
def test_moments_and_cost_match_brute_force(n):
    rng = np.random.default_rng(n)
    rows, cols = 96, 112
    maps = rng.random((3, rows, cols)) * (rng.random((3, rows, cols)) < 0.3)
    p = rng.uniform(-5, 110, (n, 2))
    cm = cell_moments(PrefixMoments(maps), p)
    mass, mx, my, cost = brute_moments(maps, p, brute_labels(p, rows, cols))
    np.testing.assert_allclose(cm.mass, mass, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(cost, cm.cost_px, rtol=1e-9)
    has = mass > 0
    np.testing.assert_allclose(cm.centroid_px[..., 0][has], (mx / np.where(has, mass, 1))[has], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(cm.centroid_px[..., 1][has], (my / np.where(has, mass, 1))[has], rtol=1e-9, atol=1e-9)
    # Zero-mass cells keep the robot where it is.
    np.testing.assert_array_equal(cm.centroid_px[~has], np.broadcast_to(p, cm.centroid_px.shape)[~has])


def test_full_size_world_matches_brute_force():
    """1024^2 world, 32 robots, 4 fields: the issue's benchmark case, exact."""
    rng = np.random.default_rng(7)
    maps = rng.random((4, 1024, 1024))
    p = rng.uniform(0, 1023, (32, 2))
    cm = cell_moments(PrefixMoments(maps), p)
    labels = brute_labels(p, 1024, 1024)
    mass, mx, my, cost = brute_moments(maps, p, labels)
    np.testing.assert_allclose(cm.mass, mass, rtol=1e-10)
    np.testing.assert_allclose(cm.cost_px, cost, rtol=1e-9)
    np.testing.assert_array_equal(cm.cell_px, np.bincount(labels.ravel(), minlength=32))


def test_weighted_field_is_weighted_moments():
    """Prefix sums are linear: moments of sum_m w_m phi_m equal the w-weighted moments."""
    rng = np.random.default_rng(3)
    maps = rng.random((4, 64, 64))
    w = np.array([0.1, 0.5, 0.0, 0.4])
    p = rng.uniform(0, 64, (9, 2))
    per_field = cell_moments(PrefixMoments(maps), p)
    combined = cell_moments(PrefixMoments(np.tensordot(w, maps, axes=1)), p)
    np.testing.assert_allclose(combined.mass[0], w @ per_field.mass, rtol=1e-12)
    np.testing.assert_allclose(combined.cost_px[0], w @ per_field.cost_px, rtol=1e-12)


def test_metric_units_and_resolution():
    """At 2 m/px one pixel of mass 1 at distance 1 px from the robot costs 1 * (2 m)^2 * area."""
    maps = np.zeros((1, 8, 8))
    maps[0, 3, 4] = 1.0                      # density 1/m^2 on pixel (row 3, col 4)
    geo = CoverageGeometry(maps, resolution_m_per_px=2.0)
    robot = np.array([[(3 + 0.5) * 2.0, (3 + 0.5) * 2.0]])   # centre of pixel (row 3, col 3)
    cost, mass, centroid = geo.evaluate(robot)
    assert mass[0, 0] == pytest.approx(4.0)                  # density x 4 m^2
    assert cost[0] == pytest.approx(4.0 * 2.0 ** 2)          # mass x (2 m)^2
    np.testing.assert_allclose(centroid[0, 0], [(4 + 0.5) * 2.0, (3 + 0.5) * 2.0])


def test_prefix_update_reuses_buffers():
    rng = np.random.default_rng(0)
    a, b = rng.random((2, 16, 16)), rng.random((2, 16, 16))
    pm = PrefixMoments(a)
    table_id = id(pm.table)
    pm.update(b)
    assert id(pm.table) == table_id
    np.testing.assert_allclose(pm.table, PrefixMoments(b).table)
    with pytest.raises(ValueError, match="shape"):
        pm.update(rng.random((2, 8, 8)))


@pytest.mark.parametrize("shape, block", [((3, 97, 130), 16), ((2, 50, 64), 64), ((1, 40, 70), 7), ((4, 64, 64), None)])
def test_blocked_prefix_updates_equal_a_rebuild_and_the_flat_moments(shape, block):
    """Blocked tables: refilling only the changed blocks (or rows) gives the fresh table bit for
    bit, and the cell moments equal the one-block (plain prefix) table's to rounding."""
    rng = np.random.default_rng(shape[2])
    k, rows, cols = shape
    maps = (rng.random(shape) * (rng.random(shape) < 0.5)).astype(np.float32)
    changed, boxes = maps.copy(), []
    for _ in range(20):
        r, c = rng.integers(-5, rows - 3), rng.integers(-5, cols - 3)
        changed[:, max(r, 0):max(r + 8, 0), max(c, 0):max(c + 3, 0)] = rng.random((k, 1, 1))
        boxes.append((r, r + 8, c, c + 3))
    fresh = PrefixMoments(changed, block)
    by_blocks = PrefixMoments(maps, block)
    ids = by_blocks.block_ids(boxes)
    by_blocks.update_blocks(ids, changed[:, *by_blocks.block_pixels(ids)])
    by_rows = PrefixMoments(maps, block)
    rows_changed = np.flatnonzero((changed != maps).any(axis=(0, 2)))
    by_rows.update_rows(rows_changed, changed[:, rows_changed])
    for pm in (by_blocks, by_rows):
        np.testing.assert_array_equal(pm.table, fresh.table)
        np.testing.assert_array_equal(pm.offsets, fresh.offsets)
    flat = PrefixMoments(changed)
    for _ in range(3):
        p = rng.uniform(-3, cols + 3, (9, 2))
        a, b = cell_moments(fresh, p), cell_moments(flat, p)
        np.testing.assert_allclose(a.mass, b.mass, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a.centroid_px, b.centroid_px, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a.cost_px, b.cost_px, rtol=1e-12)
