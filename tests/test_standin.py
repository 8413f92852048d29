"""world_sim.standin: the stand-in real robot's own integrator, latency, noise and command timeout."""
import numpy as np
import pytest

from world_sim.standin import StandinRobot


def test_commands_take_effect_after_the_latency_and_stop_after_the_timeout():
    r = StandinRobot(np.array([10.0, 10.0]), 1.0, 100.0, latency_s=0.2, cmd_timeout_s=0.5)
    r.advance(0.0)
    r.command([1.0, 0.0], 0.0)
    np.testing.assert_allclose(r.advance(0.2), [10.0, 10.0])          # not yet in effect
    np.testing.assert_allclose(r.advance(0.4), [10.2, 10.0])
    r.command([0.0, 2.0], 0.4)                                         # over v_max: clipped to 1 m/s
    np.testing.assert_allclose(r.advance(0.6), [10.4, 10.0])           # old command until 0.6
    np.testing.assert_allclose(r.advance(0.8), [10.4, 10.2])
    # last command arrived at 0.4: it stops at 0.9, once 0.5 s passed without one
    np.testing.assert_allclose(r.advance(2.0), [10.4, 10.3], atol=1e-12)
    assert r.stopped_by_timeout == 1 and not r.velocity.any()


def test_world_bounds_noise_and_bad_commands():
    r = StandinRobot(np.array([99.5, 50.0]), 1.0, 100.0, pose_noise_m=0.5, seed=3)
    r.advance(0.0)
    r.command([1.0, 0.0], 0.0)
    assert r.advance(0.9)[0] == 100.0                                  # clamped at the border
    m = np.array([r.measured_position() for _ in range(200)])
    assert (m >= 0).all() and (m <= 100).all() and 0.3 < m[:, 1].std() < 0.7
    with pytest.raises(ValueError, match="not finite"):
        r.command([np.nan, 0.0], 1.0)
    with pytest.raises(ValueError, match="latency_s"):
        StandinRobot(np.zeros(2), 1.0, 100.0, latency_s=-1)
