"""Partitioned beacons (world_sim/beacon_cells.py) are exact: over random swarms, also with robots on
cell borders and robots that crossed cells since the last step, the robots each one waits for include
every peer within r_c (``world.comm_adjacency``) and every peer within r_c + margin (the GNN
subscription targets), and it waits for nobody outside its 3 x 3 block."""
import numpy as np
import pytest

from robot_node.gnn_exchange import neighbour_set, subscription_targets
from world_sim.beacon_cells import BeaconGrid, expected_peers
from world_sim.config import load_config, subscription_margin_m
from world_sim.world import comm_adjacency


def _swarm(rng, n, size_m, grid, on_borders):
    p = rng.uniform(0, size_m, (n, 2))
    if on_borders:                  # a third of the robots exactly on a cell line (x, y or both)
        k = n // 3
        lines = rng.integers(0, grid.cols + 1, (k, 2)) * grid.cell_m
        axis = rng.integers(0, 3, k)
        p[:k, 0] = np.where(axis != 1, np.minimum(lines[:, 0], size_m), p[:k, 0])
        p[:k, 1] = np.where(axis != 0, np.minimum(lines[:, 1], size_m), p[:k, 1])
    return p


@pytest.mark.parametrize("size_m,n,on_borders", [(1024.0, 32, False), (1024.0, 32, True), (2048.0, 128, True),
                                                 (512.0, 64, True), (300.0, 5, False)])
def test_every_peer_in_range_is_waited_for(size_m, n, on_borders):
    cfg = load_config(None, {"world.size_m": size_m, "robots.num_robots": n})
    grid = BeaconGrid.from_config(cfg)
    r_c = cfg.comm.comm_radius_m
    margin = subscription_margin_m(cfg)
    assert grid.cell_m == r_c + margin
    rng = np.random.default_rng(int(size_m) + n)
    for trial in range(25):
        p = _swarm(rng, n, size_m, grid, on_borders)
        live = tuple(sorted(rng.choice(n, size=max(1, n - 2), replace=False).tolist()))
        cells = tuple(grid.cells_of(p[list(live)]).tolist())
        adj = comm_adjacency(p, r_c)
        for i in live:
            exp = expected_peers(i, live, cells, grid)
            heard = {j: p[j] for j in exp}
            want = [j for j in live if j != i and adj[i, j]]
            assert neighbour_set(i, p[i], heard, r_c) == want
            assert subscription_targets(i, p[i], heard, r_c, margin) == \
                subscription_targets(i, p[i], {j: p[j] for j in live}, r_c, margin)
            block = grid.block(cells[live.index(i)])
            assert all(cells[live.index(j)] in block for j in exp)


def test_robots_that_cross_cells_between_steps_stay_exact():
    cfg = load_config(None, {"robots.num_robots": 40})
    grid = BeaconGrid.from_config(cfg)
    rng = np.random.default_rng(7)
    p = rng.uniform(0, cfg.world.size_m, (40, 2))
    v = cfg.dynamics.max_speed_m_per_s * cfg.dynamics.dt_s
    crossed = 0
    for step in range(400):
        before = grid.cells_of(p)
        p = np.clip(p + rng.choice([-v, v], size=p.shape) * 40, 0, cfg.world.size_m)   # big moves: many crossings
        live = tuple(range(40))
        cells = tuple(grid.cells_of(p).tolist())
        crossed += int((np.array(cells) != before).sum())
        adj = comm_adjacency(p, cfg.comm.comm_radius_m)
        for i in live:
            heard = {j: p[j] for j in expected_peers(i, live, cells, grid)}
            want = np.flatnonzero(adj[i] & (np.arange(40) != i)).tolist()
            assert neighbour_set(i, p[i], heard, cfg.comm.comm_radius_m) == want
    assert crossed > 100


def test_grid_cells_and_blocks():
    g = BeaconGrid(1024.0, 257.0)
    assert g.cols == 4 and g.num_cells == 16
    assert g.cells_of(np.array([[0.0, 0.0], [1024.0, 1024.0], [257.0, 0.0], [-5.0, 2000.0]])).tolist() == [0, 15, 1, 12]
    assert g.block(0) == {0, 1, 4, 5} and len(g.block(5)) == 9 and g.block(15) == {10, 11, 14, 15}
    assert g.topic(6) == "/swarm/beacon/cell_2_1"
    assert BeaconGrid(100.0, 257.0).num_cells == 1           # a world smaller than a cell: one topic
    with pytest.raises(ValueError):
        BeaconGrid(100.0, 0.0)


def test_the_recorder_names_foreign_publishers_on_cell_topics():
    from world_sim.recorder import expected_publishers, foreign_publishers
    found = foreign_publishers({"/swarm/beacon/cell_1_2": ["/robot_0/robot_node", "/robot_1/robot_node", "/intruder"],
                                "/swarm/beacon/cell_0_0": ["/robot_1/robot_node", "/robot_1/robot_node"]},
                               expected_publishers(2))
    assert found == [{"node": "/robot_1/robot_node", "topic": "/swarm/beacon/cell_0_0", "publishers": 2, "expected": 1},
                     {"node": "/intruder", "topic": "/swarm/beacon/cell_1_2", "publishers": 1, "expected": 0}]
