"""Shared fixtures of the test suite: the small test world, a random LPAC model, a claimed ROS domain.

Markers: ``ros`` (real ROS processes over DDS) and ``slow``; pytest.ini registers them and sets the
per-test timeout (pytest-timeout)."""
import pytest

from tests.stack_helpers import N, SMALL
from scripts import ros_env


@pytest.fixture(scope="session")
def small_config(tmp_path_factory):
    """The small world of the stack tests (256 m, 16 px CNN maps, dual updates every 10 steps), seed 1:
    pairs of robots cross r_c + margin during the runs."""
    path = tmp_path_factory.mktemp("config") / "small.toml"
    path.write_text(SMALL.format(seed=1))
    return path


@pytest.fixture(scope="session")
def random_model(tmp_path_factory, small_config):
    """Random LPAC weights whose actions mostly saturate, so that robots move (torch seed 0)."""
    import torch
    from robot_node.lpac import LpacPolicy
    from world_sim.config import load_config
    cfg = load_config(small_config, {"robots.num_robots": N})
    torch.manual_seed(0)
    policy = LpacPolicy.new(cfg)
    policy.net.action_std.fill_(10.0)
    path = tmp_path_factory.mktemp("model") / "random_lpac.pt"
    policy.save(path)
    return path


@pytest.fixture
def claimed_domain():
    """A free ROS domain id, held (flock) for the test and released after it."""
    domain = ros_env.free_domain_id()
    try:
        yield domain
    finally:
        domain.release()
