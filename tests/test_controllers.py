"""Controllers read only what the paper grants them; the in-process runner is deterministic."""
import numpy as np
import pytest

from robot_node.controllers import (CvtController, SwarmView, centralized_goals, clairvoyant_goals,
                                    decentralized_goal, sfcc_weights)
from world_sim.config import Config
from dual_coordinator.episode import Episode, EpisodeSetup
from world_sim.geometry import CoverageGeometry
from world_sim.sensing import ObservationMaps, position_to_pixel, sense
from world_sim.world import World, comm_adjacency


def small_cfg(**over):
    base = {"world.size_m": 256.0, "robots.num_robots": 8, "fields.num_fields": 3,
            "fields.gaussians_per_field": 3, "sensing.local_map_px": 128, "sensing.cnn_map_px": 16,
            "comm.comm_radius_m": 96.0, "episode.num_steps": 30, "dual.period_steps": 10}
    return Config().replace(**(base | over))


def observed_maps(cfg, world, positions, pad=64):
    maps = ObservationMaps(world.fields.shape[0], cfg.world.size_px, pad)
    for px in position_to_pixel(positions, cfg.world.resolution_m_per_px, cfg.world.size_px):
        maps.integrate(sense(world.fields, px, cfg.sensing.sensor_window_px))
    return maps


def make_view(cfg, world, positions, lam, team=None, robot_maps=None):
    cost, mass, cen = world.score(positions)
    from world_sim.geometry import cell_intervals, to_pixel_units
    iv = cell_intervals(to_pixel_units(positions, cfg.world.resolution_m_per_px), cfg.world.size_px, cfg.world.size_px)
    return SwarmView(positions, lam, comm_adjacency(positions, cfg.comm.comm_radius_m), robot_maps or [],
                     team, iv, mass, cen)


def test_clairvoyant_is_the_centroid_on_the_true_weighted_field():
    cfg = small_cfg()
    world = World.generate(cfg, 1)
    p = np.random.default_rng(0).uniform(0, 256, (8, 2))
    lam = np.array([0.2, 0.5, 0.3])
    goals = clairvoyant_goals(make_view(cfg, world, p, lam), cfg)
    direct = CoverageGeometry(np.tensordot(lam, world.fields, axes=1), 1.0).evaluate(p)[2][0]
    has = CoverageGeometry(np.tensordot(lam, world.fields, axes=1), 1.0).evaluate(p)[1][0] > 0
    np.testing.assert_allclose(goals[has], direct[has], rtol=1e-9)


def test_centralized_cvt_ignores_what_nobody_has_seen():
    cfg = small_cfg()
    world = World.generate(cfg, 2)
    p = np.random.default_rng(1).uniform(0, 256, (8, 2))
    lam = np.full(3, 1 / 3)
    team = observed_maps(cfg, world, p)
    before = centralized_goals(make_view(cfg, world, p, lam, team), cfg)
    altered = World(cfg, world.fields + 5.0 * (~team.seen)[None])     # change only unseen pixels
    after = centralized_goals(make_view(cfg, altered, p, lam, team), cfg)
    np.testing.assert_array_equal(before, after)
    # The clairvoyant does see the change.
    assert not np.allclose(clairvoyant_goals(make_view(cfg, world, p, lam), cfg),
                           clairvoyant_goals(make_view(cfg, altered, p, lam), cfg))


def test_decentralized_cvt_ignores_out_of_range_robots_and_others_maps():
    cfg = small_cfg()
    world = World.generate(cfg, 3)
    p = np.array([[60.0, 60.0], [100.0, 70.0], [200.0, 200.0]])     # robot 2 is out of robot 0's range
    lam = np.full(3, 1 / 3)
    own = observed_maps(cfg, world, p[:1])
    adj = comm_adjacency(p, cfg.comm.comm_radius_m)
    assert adj[0, 1] and not adj[0, 2]
    goal = decentralized_goal(own, p[0], p[adj[0]], lam, cfg)
    p_moved = p.copy()
    p_moved[2] = [240.0, 150.0]
    adj2 = comm_adjacency(p_moved, cfg.comm.comm_radius_m)
    np.testing.assert_array_equal(goal, decentralized_goal(own, p_moved[0], p_moved[adj2[0]], lam, cfg))
    # Moving an in-range neighbour changes the cell, hence the goal.
    p_moved[1] = [70.0, 64.0]
    assert not np.allclose(goal, decentralized_goal(own, p_moved[0], p_moved[adj[0]], lam, cfg))
    # Another robot's observations do not enter robot 0's decision.
    assert goal.shape == (2,) and np.isfinite(goal).all()


def test_decentralized_goal_inside_the_local_window_and_own_cell():
    cfg = small_cfg()
    world = World.generate(cfg, 4)
    p = np.array([[128.0, 128.0], [150.0, 128.0]])
    own = observed_maps(cfg, world, np.array([[128.0, 128.0], [100.0, 100.0], [140.0, 140.0]]))
    goal = decentralized_goal(own, p[0], p[1:], np.full(3, 1 / 3), cfg)
    half = cfg.sensing.local_map_px / 2
    assert np.all(np.abs(goal - p[0]) <= half + 1)
    assert np.linalg.norm(goal - p[0]) <= np.linalg.norm(goal - p[1]) + 1e-9   # in its own cell


def test_sfcc_weights_are_a_softmax_of_scaled_costs():
    w = sfcc_weights(np.array([1.0, 1.0, 1.0]))
    np.testing.assert_allclose(w, 1 / 3)
    w = sfcc_weights(np.array([1.0, 2.0, 4.0]), beta=10.0)
    assert w.sum() == pytest.approx(1.0) and w[2] > w[1] > w[0]
    np.testing.assert_allclose(sfcc_weights(np.array([2.0, 4.0, 8.0])), w)      # unit-free


@pytest.mark.parametrize("name", ["clairvoyant", "ccvt", "dcvt", "sfcc"])
def test_runner_is_deterministic(name):
    cfg = small_cfg()
    runs = []
    for _ in range(2):
        ep = Episode(EpisodeSetup.make(cfg, seed=11), CvtController(name))
        runs.append(ep.run())
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a.positions_m, b.positions_m)
        np.testing.assert_array_equal(a.costs, b.costs)
        np.testing.assert_array_equal(a.lam, b.lam)
    assert len(runs[0]) == cfg.episode.num_steps + 1


def test_runner_costs_fall_and_dual_updates_on_schedule():
    cfg = small_cfg(**{"episode.num_steps": 40})
    recs = Episode(EpisodeSetup.make(cfg, seed=5), CvtController("clairvoyant")).run()
    assert recs[0].costs.mean() == pytest.approx(1.0)           # normalised by J_ref = mean J(0)
    assert recs[-1].max_cost < recs[0].max_cost
    lam = np.stack([r.lam for r in recs])
    changed = np.flatnonzero(np.any(lam[1:] != lam[:-1], axis=1)) + 1
    assert set(changed) <= {10, 20, 30, 40} and len(changed) >= 3
    np.testing.assert_allclose(lam.sum(axis=1), 1.0)
    # Every controller starts from the same fields and positions.
    a, b = EpisodeSetup.make(cfg, seed=5), EpisodeSetup.make(cfg, seed=5)
    np.testing.assert_array_equal(a.start_m, b.start_m)
    np.testing.assert_array_equal(a.world.fields, b.world.fields)


def test_constrained_setup_samples_thresholds():
    cfg = small_cfg(**{"dual.formulation": "constrained", "dual.constraint_mu": 0.6})
    setup = EpisodeSetup.make(cfg, seed=2)
    assert setup.thresholds.shape == (3,)
    recs = Episode(setup, CvtController("ccvt")).run(12)
    assert (recs[-1].lam >= 0).all()


@pytest.mark.parametrize("short_log", [False, True])
@pytest.mark.parametrize("name", ["ccvt", "sfcc"])
def test_incremental_team_prefix_equals_full_rebuild(name, short_log):
    """The workspace refills only changed blocks (whole changed rows when the maps' change log
    does not reach back); the goals must equal a rebuild from scratch."""
    from robot_node.controllers import cvt_velocities
    cfg = small_cfg()
    ep = Episode(EpisodeSetup.make(cfg, seed=21), CvtController(name))
    if short_log:
        ep.team_maps._MAX_LOG = 2
    workspace = {}
    for step in range(15):
        view = ep.view()
        if step == 7:
            ep.dual.lam = np.array([0.6, 0.3, 0.1])      # a lambda change forces a full refill
            view = ep.view()
        np.testing.assert_array_equal(cvt_velocities(name, view, cfg, workspace), cvt_velocities(name, view, cfg))
        ep.step()


def reference_decentralized_goal(maps, p, nbrs, lam, cfg):
    """Straightforward dcvt goal: label every pixel of the robot's window with its nearest robot
    among itself and its neighbours (ties to itself), then the phi_lambda centroid of its pixels."""
    res, size = cfg.world.resolution_m_per_px, cfg.sensing.local_map_px
    origin = position_to_pixel(p, res, cfg.world.size_px) - size // 2
    pts = np.vstack([np.reshape(p, (1, 2)), np.reshape(nbrs, (-1, 2))]) / res - 0.5      # pixel-centre units
    cc, rr = np.meshgrid(np.arange(size) + origin[0], np.arange(size) + origin[1])       # world pixel centres
    d2 = (cc[..., None] - pts[:, 0]) ** 2 + (rr[..., None] - pts[:, 1]) ** 2
    own = np.argmin(d2, axis=2) == 0
    phi = maps.weighted_window(lam, origin[0], origin[1], size, size).astype(np.float64) * own
    mass = phi.sum()
    if not mass > 0:
        return np.array(p, dtype=np.float64)
    centre = np.array([(phi * cc).sum(), (phi * rr).sum()]) / mass
    return (centre + 0.5) * res


@pytest.mark.parametrize("layout", ["uniform", "clustered", "edges", "half_pixels", "same_column"])
def test_decentralized_goals_match_per_robot_brute_force(layout):
    """The batched dcvt (all robots' cells at once) against pixel labelling inside each window,
    and each robot's own decentralized_goal call against the batch, bit for bit."""
    from robot_node.controllers import decentralized_goals
    cfg = small_cfg(**{"robots.num_robots": 12, "sensing.local_map_px": 64, "comm.comm_radius_m": 60.0})
    rng = np.random.default_rng(hash(layout) % 2**32)
    world = World.generate(cfg, 8)
    lam = rng.dirichlet(np.ones(3))
    for trial in range(3):
        n = cfg.robots.num_robots
        if layout == "uniform":
            p = rng.uniform(0, 256, (n, 2))
        elif layout == "clustered":
            p = np.clip(rng.normal(128, 12, (n, 2)), 0, 256)
        elif layout == "edges":
            p = rng.uniform(0, 256, (n, 2))
            p[: n // 2, rng.integers(0, 2)] = rng.choice([0.0, 256.0, 1.3, 254.9], n // 2)
        elif layout == "half_pixels":
            p = rng.integers(40, 120, (n, 2)) / 2.0 + 60.0
            p[1] = p[0]                                      # a coincident pair
        else:
            p = np.column_stack([np.full(n, 100.5), rng.uniform(60, 160, n)])
            p[:3, 0] = [110.5, 90.5, 100.5]
        robot_maps = [observed_maps(cfg, world, np.vstack([p[i], rng.uniform(0, 256, (3, 2))])) for i in range(n)]
        view = SwarmView(p, lam, comm_adjacency(p, cfg.comm.comm_radius_m), robot_maps, None, None, None, None)
        goals = decentralized_goals(view, cfg)
        for i in range(n):
            nbrs = p[view.adjacency[i]]
            expected = reference_decentralized_goal(robot_maps[i], p[i], nbrs, lam, cfg)
            np.testing.assert_allclose(goals[i], expected, rtol=1e-9, atol=1e-9)
            own = decentralized_goal(robot_maps[i], p[i], nbrs[::-1], lam, cfg, {})     # any neighbour order
            np.testing.assert_array_equal(own, goals[i])


# -- cvt.empty_cell_rule: a robot whose cell has no mass stays, or goes to its cell's area centroid --
def test_area_centroids_are_the_mean_pixel_centre_of_each_cell():
    from world_sim.geometry import area_centroids_px, cell_intervals
    rng = np.random.default_rng(7)
    p = rng.uniform(-0.5, 63.5, (9, 2))
    p[1] = p[0] + [0.0, 1e-9]                       # a near-tie
    lo, hi = cell_intervals(p, 48, 64)
    got = area_centroids_px((lo, hi), p)
    rows, cols = np.mgrid[0:48, 0:64]
    label = np.argmin((cols[..., None] - p[:, 0]) ** 2 + (rows[..., None] - p[:, 1]) ** 2, axis=-1)
    for i in range(len(p)):
        if (label == i).any():
            np.testing.assert_allclose(got[i], [cols[label == i].mean(), rows[label == i].mean()], rtol=1e-12)
        else:
            np.testing.assert_array_equal(got[i], p[i])


def _field_in_one_corner(cfg):
    """Fields with all mass in the lower-left 40 x 40 m: most robots' cells are empty."""
    n = cfg.world.size_px
    f = np.zeros((cfg.fields.num_fields, n, n))
    f[:, :40, :40] = 1.0 / 1600.0
    return World(cfg, f)


@pytest.mark.parametrize("name", ["clairvoyant", "ccvt", "sfcc"])
def test_empty_cells_stay_or_go_to_their_area_centroid(name):
    from robot_node.controllers import cvt_velocities, empty_cell_goals
    from world_sim.world import goal_velocity
    cfg = small_cfg()
    world = _field_in_one_corner(cfg)
    p = np.array([[20.0, 20.0], [60.0, 10.0], [200.0, 200.0], [240.0, 30.0], [30.0, 230.0], [128.0, 128.0],
                  [90.0, 160.0], [170.0, 90.0]])
    lam = np.full(3, 1 / 3)
    view = make_view(cfg, world, p, lam, observed_maps(cfg, world, p))
    mass = lam @ view.true_masses
    empty = ~(mass > 0)
    assert 2 <= empty.sum() < len(p)
    key = "cvt.expert_empty_cell_rule" if name == "clairvoyant" else "cvt.empty_cell_rule"
    other = "cvt.empty_cell_rule" if name == "clairvoyant" else "cvt.expert_empty_cell_rule"
    stay = cvt_velocities(name, view, cfg.replace(**{key: "stay", other: "geometric_centroid"}))
    area = cvt_velocities(name, view, cfg.replace(**{key: "geometric_centroid", other: "stay"}))
    np.testing.assert_array_equal(stay[empty], 0.0)
    np.testing.assert_array_equal(area[~empty], stay[~empty])       # cells with mass: unchanged
    targets = empty_cell_goals(view, cfg, "geometric_centroid")
    np.testing.assert_array_equal(area[empty], goal_velocity(p, targets, cfg)[empty])
    assert (np.linalg.norm(area[empty], axis=1) > 0).all()


def test_decentralized_empty_cell_goes_to_its_window_cells_area_centroid():
    cfg = small_cfg()
    world = _field_in_one_corner(cfg)
    p = np.array([[200.0, 150.0], [230.0, 150.0]])           # nothing but zeros in robot 0's window
    own = observed_maps(cfg, world, p[:1])
    lam = np.full(3, 1 / 3)
    stay_cfg = cfg.replace(**{"cvt.empty_cell_rule": "stay", "cvt.expert_empty_cell_rule": "geometric_centroid"})
    np.testing.assert_array_equal(decentralized_goal(own, p[0], p[1:], lam, stay_cfg), p[0])
    geo = decentralized_goal(own, p[0], p[1:], lam, cfg.replace(**{"cvt.empty_cell_rule": "geometric_centroid",
                                                                   "cvt.expert_empty_cell_rule": "stay"}))
    # Window [136, 264) x [86, 214) cut to the world, minus robot 1's half: columns 136..214, rows 86..213
    # (pixel centres), so the centroid is their middle, in metres (+0.5).
    np.testing.assert_allclose(geo, [(136 + 214) / 2 + 0.5, (86 + 213) / 2 + 0.5], atol=1e-9)
