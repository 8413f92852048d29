"""Config schema, field generator, sensing, maps, dynamics and the communication graph."""
import numpy as np
import pytest
from scipy.special import erf

from world_sim.config import Config, ConfigError, config_from_dict, dump_toml, load_config
from world_sim.fields import gaussian_mixture, generate_fields
from world_sim.sensing import ObservationMaps, sense
from world_sim.world import clip_speed, comm_adjacency, goal_velocity, integrate


# ---- config -------------------------------------------------------------------------------

def test_defaults_are_the_papers():
    cfg = Config()
    assert (cfg.world.size_m, cfg.world.resolution_m_per_px, cfg.world.size_px) == (1024.0, 1.0, 1024)
    assert (cfg.fields.num_fields, cfg.fields.sigma_min_m, cfg.fields.sigma_max_m) == (4, 40.0, 60.0)
    assert (cfg.fields.truncation_sigmas, cfg.fields.scale_min, cfg.fields.scale_max) == (3.0, 0.05, 1.0)
    assert cfg.robots.num_robots == 32 and cfg.sensing.sensor_window_px == 64
    assert cfg.comm.comm_radius_m == 256.0
    assert (cfg.dynamics.max_speed_m_per_s, cfg.dynamics.dt_s) == (1.0, 0.5)
    assert (cfg.episode.num_steps, cfg.dual.period_steps) == (500, 25)
    assert (cfg.model.gnn_layers, cfg.model.gnn_hops, cfg.model.gnn_hidden_dim) == (5, 3, 512)


@pytest.mark.parametrize("data, message", [
    ({"robots": {"num_robot": 3}}, "unknown config key 'robots.num_robot'"),
    ({"robotz": {}}, "unknown config section 'robotz'"),
    ({"robots": {"num_robots": 2.5}}, "'robots.num_robots' must be int, got 2.5"),
    ({"robots": {"num_robots": True}}, "'robots.num_robots' must be int"),
    ({"comm": {"comm_radius_m": -1.0}}, "'comm.comm_radius_m' must be > 0.0, got -1.0"),
    ({"dynamics": {"dt_s": float("nan")}}, "'dynamics.dt_s' must be a finite float, got nan"),
    ({"dual": {"formulation": "fairish"}}, "'dual.formulation' must be one of"),
    ({"fields": {"sigma_min_m": 70.0}}, "'fields.sigma_min_m' (70.0) exceeds"),
    ({"sensing": {"local_map_px": 250}}, "'sensing.local_map_px' (250) must be a multiple"),
    ({"world": "big"}, "config section 'world' must be a table"),
    ({"sensing": {"fine_map_px": -32}}, "'sensing.fine_map_px' must be >= 0, got -32"),
    ({"sensing": {"fine_map_px": 48}}, "'sensing.fine_map_px' (48) must be 0 or a multiple of 'sensing.cnn_map_px' (32)"),
    ({"sensing": {"fine_map_px": 512}}, "'sensing.fine_map_px' (512) must be 0 or a multiple"),
    ({"sensing": {"fine_map_px": 15, "cnn_map_px": 5, "local_map_px": 250}}, "'sensing.fine_map_px' (15) must be"),
])
def test_config_errors_name_key_and_value(data, message):
    with pytest.raises(ConfigError) as err:
        config_from_dict(data)
    assert message in str(err.value)


def test_fine_map_is_off_by_default_and_the_multiscale_config_sets_it():
    from pathlib import Path
    assert Config().sensing.fine_map_px == 0                     # the paper's 4 channels
    cfg = load_config(Path(__file__).resolve().parents[1] / "config" / "lpac_multiscale.toml")
    assert cfg.sensing.fine_map_px == 32 and cfg.replace(**{"sensing.fine_map_px": 0}) == Config()
    assert Config().replace(**{"sensing.fine_map_px": 256}).sensing.fine_map_px == 256   # the whole local map


def test_toml_round_trip_and_overrides(tmp_path):
    cfg = Config().replace(**{"robots.num_robots": 6, "dual.formulation": "constrained"})
    path = tmp_path / "c.toml"
    path.write_text(dump_toml(cfg))
    assert load_config(path) == cfg
    assert load_config(path, {"comm.comm_radius_m": 192.0}).comm.comm_radius_m == 192.0
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[robots\nnum_robots = 3")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="unknown config key 'robots.speed'"):
        Config().replace(**{"robots.speed": 1})


# ---- fields -------------------------------------------------------------------------------

def small_cfg(**over):
    base = {"world.size_m": 256.0, "fields.num_fields": 2, "fields.gaussians_per_field": 3}
    return Config().replace(**(base | over))


def test_fields_are_deterministic_unit_mass_and_non_negative():
    cfg = small_cfg()
    a = generate_fields(cfg, np.random.default_rng(5))
    b = generate_fields(cfg, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (2, 256, 256) and (a >= 0).all()
    np.testing.assert_allclose(a.sum(axis=(1, 2)) * cfg.world.resolution_m_per_px ** 2, 1.0, rtol=1e-12)
    assert not np.array_equal(a, generate_fields(cfg, np.random.default_rng(6)))


def test_pixel_values_are_exact_integrals_and_truncated():
    cfg = small_cfg(**{"world.size_m": 400.0, "world.resolution_m_per_px": 2.0})
    mean, sigma = np.array([[200.3, 150.7]]), np.array([45.0])
    g = gaussian_mixture(cfg.world, mean, sigma, np.array([1.0]), 3.0)
    # Inside the box the whole mass of N(mu, sigma) in [-3 sigma, 3 sigma]^2 is there ...
    assert g.sum() == pytest.approx(erf(3 / np.sqrt(2)) ** 2, rel=1e-12)
    # ... pixel (row r, col c) holds the product of the 1-D integrals over its edges ...
    r, c = 70, 103
    ix = 0.5 * (erf((2 * (c + 1) - 200.3) / (np.sqrt(2) * 45)) - erf((2 * c - 200.3) / (np.sqrt(2) * 45)))
    iy = 0.5 * (erf((2 * (r + 1) - 150.7) / (np.sqrt(2) * 45)) - erf((2 * r - 150.7) / (np.sqrt(2) * 45)))
    assert g[r, c] == pytest.approx(ix * iy, rel=1e-12)
    # ... and nothing beyond 3 sigma.
    x = (np.arange(200) + 0.5) * 2.0
    far_cols = np.abs(x - 200.3) > 3 * 45 + 2.0
    assert (g[:, far_cols] == 0).all()


def test_field_statistics_follow_the_config():
    """Centres of mass spread over the world; per-Gaussian widths lie in [40, 60] m."""
    cfg = Config().replace(**{"fields.num_fields": 1, "fields.gaussians_per_field": 1, "world.size_m": 512.0})
    rng = np.random.default_rng(0)
    centres, widths = [], []
    x = np.arange(512) + 0.5
    for _ in range(40):
        f = generate_fields(cfg, rng)[0]
        px = f.sum(0)
        cx = (px * x).sum() / px.sum()
        centres.append(cx)
        # Away from the border the std of the truncated Gaussian is 0.986 sigma.
        if 200 < cx < 312:
            widths.append(np.sqrt((px * (x - cx) ** 2).sum() / px.sum()) / 0.9866)
    centres = np.array(centres)
    assert 0 < centres.min() and centres.max() < 512 and abs(centres.mean() - 256) < 60
    assert widths and all(39.0 < w < 61.0 for w in widths)


# ---- sensing and maps ---------------------------------------------------------------------

def test_sensing_at_the_borders_reads_zeros_outside():
    fields = np.arange(2 * 16 * 16, dtype=float).reshape(2, 16, 16) + 1.0
    obs = sense(fields, np.array([1, 14]), 8)            # col 1, row 14: near left and top edges
    assert (obs.origin_col_px, obs.origin_row_px) == (-3, 10)
    assert obs.values.shape == (2, 8, 8)
    np.testing.assert_array_equal(obs.inside_world[:, :3], False)   # cols -3..-1
    np.testing.assert_array_equal(obs.inside_world[6:, :], False)   # rows 16, 17
    np.testing.assert_array_equal(obs.values[:, ~obs.inside_world], 0.0)
    np.testing.assert_array_equal(obs.values[:, :6, 3:], fields[:, 10:16, 0:5])


def test_maps_accumulate_and_record_the_boundary():
    fields = np.random.default_rng(0).random((2, 32, 32))
    maps = ObservationMaps(2, 32, pad_px=8)
    maps.integrate(sense(fields, np.array([2, 2]), 8))
    maps.integrate(sense(fields, np.array([20, 20]), 8))
    assert maps.seen.sum() == 6 * 6 + 64
    np.testing.assert_array_equal(maps.importance[:, maps.seen], fields[:, maps.seen].astype(np.float32))
    np.testing.assert_array_equal(maps.importance[:, ~maps.seen], 0.0)
    # Boundary: the 2 out-of-world rows and cols seen near the corner, in padded coordinates.
    assert maps.boundary.sum() == 64 - 36
    assert maps.boundary[8 - 2:8, 8 - 2:8 + 4].all()
    imp, bnd = maps.crop(np.array([1.0, 0.0]), np.array([2, 2]), 8)
    np.testing.assert_allclose(imp[2:, 2:], fields[0, :6, :6], rtol=1e-6)
    assert bnd[:2].all() and not bnd[2:, 2:].any()
    # The boundary window: a read-only view inside the padding, zero-padded beyond it.
    window = maps.boundary_window(-2, -2, 8)
    assert window.base is not None and not window.flags.writeable
    np.testing.assert_array_equal(window, bnd.astype(np.uint8))
    beyond = maps.boundary_window(-12, -2, 8)
    assert not beyond[:, :4].any() and beyond.flags.writeable
    np.testing.assert_array_equal(beyond[:, 4:], maps.boundary[6:14, 0:4])
    assert maps.integrations == 2
    with pytest.raises(ValueError, match="NaN or Inf"):
        bad = sense(fields, np.array([5, 5]), 8)
        bad.values[0, 0, 0] = np.nan
        maps.integrate(bad)


# ---- dynamics and graph -------------------------------------------------------------------

def test_dynamics_clip_speed_and_clamp_inside():
    cfg = Config()
    p = np.array([[1.0, 1.0], [500.0, 500.0], [1023.9, 10.0]])
    v = np.array([[-10.0, 0.0], [0.3, 0.4], [3.0, 4.0]])
    q = integrate(p, v, cfg)
    np.testing.assert_allclose(q[0], [0.5, 1.0])                 # speed clipped to 1 m/s x 0.5 s
    np.testing.assert_allclose(q[1], [500.15, 500.2])
    np.testing.assert_allclose(q[2], [1024.0, 10.4])             # clamped at the wall
    np.testing.assert_allclose(np.linalg.norm(clip_speed(v, 1.0), axis=1), [1.0, 0.5, 1.0])
    with pytest.raises(ValueError, match="velocity of robot 1 is not finite"):
        integrate(p, np.array([[0, 0], [np.nan, 0], [0, 0]]), cfg)
    # Goal control reaches a near goal in one step, a far one at v_max.
    g = goal_velocity(np.array([[0.0, 0.0], [0.0, 0.0]]), np.array([[0.2, 0.0], [10.0, 0.0]]), cfg)
    np.testing.assert_allclose(g, [[0.4, 0.0], [1.0, 0.0]])


def test_comm_graph_is_symmetric_within_radius():
    p = np.array([[0.0, 0.0], [256.0, 0.0], [256.0, 0.1], [600.0, 600.0]])
    a = comm_adjacency(p, 256.0)
    assert a[0, 1] and a[1, 0] and not a[0, 2] and a[1, 2] and not a[3].any()
    assert not a.diagonal().any() and (a == a.T).all()


def test_weighted_window_cache_and_change_log_follow_the_maps():
    """weighted_window serves a cache: after new observations and new weights it still equals the
    weighted maps bit for bit; changes_since covers every changed pixel."""
    rng = np.random.default_rng(4)
    fields = rng.random((3, 96, 96)).astype(np.float32)
    maps = ObservationMaps(3, 96, 16)
    w = np.array([0.2, 0.3, 0.5])
    version = maps.version
    for step in range(40):
        before = maps.importance.copy()
        maps.integrate(sense(fields, rng.integers(-10, 106, 2), 16))
        if step % 7 == 3:
            w = rng.dirichlet(np.ones(3))
        oc, orow = rng.integers(-20, 90, 2)
        win = maps.weighted_window(w, oc, orow, 40, 30)
        direct = np.zeros((30, 40), np.float32)
        r0, c0 = max(orow, 0), max(oc, 0)
        r1, c1 = min(orow + 30, 96), min(oc + 40, 96)
        if r1 > r0 and c1 > c0:
            direct[r0 - orow:r1 - orow, c0 - oc:c1 - oc] = maps.weighted(w, slice(r0, r1), slice(c0, c1))
        np.testing.assert_array_equal(win, direct)
        covered = np.zeros((96, 96), bool)
        for b0, b1, d0, d1 in maps.changes_since(version):
            covered[b0:b1, d0:d1] = True
        assert covered[(maps.importance != before).any(axis=0)].all()
        version = maps.version
    # A bounded log: a version it no longer reaches back to gets None (callers then rescan rows).
    maps._MAX_LOG = 4
    for step in range(12):
        maps.integrate(sense(fields, rng.integers(0, 96, 2), 16))
    assert maps.changes_since(0) is None and maps.changes_since(maps.version) == []
