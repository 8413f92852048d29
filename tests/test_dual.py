"""Dual updates: exact simplex projection, feasibility, and where the fair dual moves weight."""
import numpy as np
import pytest
from scipy.optimize import minimize

from dual_coordinator.dual import DualState, constrained_update, fair_update, project_simplex
from world_sim.config import Config


def qp_projection(v):
    """Reference: min ||x - v||^2 s.t. x >= 0, sum x = 1 with a generic solver."""
    n = len(v)
    res = minimize(lambda x: ((x - v) ** 2).sum(), np.full(n, 1 / n), jac=lambda x: 2 * (x - v),
                   bounds=[(0, None)] * n, constraints=[{"type": "eq", "fun": lambda x: x.sum() - 1}],
                   method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
    return res.x


def test_projection_matches_qp_reference():
    rng = np.random.default_rng(0)
    for _ in range(200):
        n = int(rng.integers(1, 9))
        v = rng.normal(0, rng.choice([0.1, 1.0, 10.0]), n)
        x = project_simplex(v)
        assert x.min() >= 0 and x.sum() == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(x, qp_projection(v), atol=1e-6)
        # KKT: x_i > 0 share one shift theta; zeroed coordinates lie below it.
        theta = (v - x)[x > 0]
        np.testing.assert_allclose(theta, theta[0], atol=1e-12)
        assert (v[x == 0] <= theta[0] + 1e-12).all()


def test_projection_is_not_a_renormalisation():
    v = np.array([0.7, 0.5, 0.1])
    x = project_simplex(v)
    np.testing.assert_allclose(x, [0.6, 0.4, 0.0], atol=1e-12)
    assert not np.allclose(x, v / v.sum())
    np.testing.assert_allclose(project_simplex(np.array([0.2, 0.3, 0.5])), [0.2, 0.3, 0.5])
    with pytest.raises(ValueError, match="finite"):
        project_simplex(np.array([np.nan, 1.0]))


def test_fair_dual_moves_weight_to_the_worst_field_and_stays_feasible():
    rng = np.random.default_rng(1)
    lam = np.full(4, 0.25)
    for _ in range(50):
        slack = rng.uniform(0.2, 1.5, 4)
        new = fair_update(lam, slack, 0.5)
        assert new.min() >= 0 and new.sum() == pytest.approx(1.0)
        worst, best = slack.argmax(), slack.argmin()
        assert new[worst] >= lam[worst] - 1e-12 and new[best] <= lam[best] + 1e-12
        lam = new


def test_constrained_dual_grows_on_violation_and_stays_non_negative():
    lam = np.array([0.5, 0.5, 0.0])
    new = constrained_update(lam, np.array([0.3, -1.0, -0.2]), 1.0)
    np.testing.assert_allclose(new, [0.8, 0.0, 0.0])


def test_dual_state_period_and_timing():
    cfg = Config().replace(**{"dual.period_steps": 3, "dual.step_size_fair": 0.5})
    dual = DualState(cfg, 2)
    costs = [np.array([1.0, 2.0]), np.array([1.0, 2.0]), np.array([1.0, 5.0])]
    assert not dual.observe(1, costs[0]) and not dual.observe(2, costs[1])
    assert dual.observe(3, costs[2])                      # update at the period's end
    np.testing.assert_allclose(dual.slack, [1.0, 3.0])    # mean over the period
    np.testing.assert_allclose(dual.lam, project_simplex(np.array([0.5, 0.5]) + 0.5 * np.array([1.0, 3.0])))
    with pytest.raises(ValueError, match="finite"):
        dual.observe(4, np.array([np.nan, 1.0]))


def test_constrained_state_with_objective_field():
    cfg = Config().replace(**{"dual.formulation": "constrained", "dual.objective_field": True,
                              "dual.period_steps": 1})
    dual = DualState(cfg, 3, thresholds=np.array([0.5, 0.5]))
    np.testing.assert_allclose(dual.field_weights(), [1.0, 0.5, 0.5])
    dual.observe(1, np.array([9.0, 0.7, 0.1]))             # field 0 is the objective: no dual
    np.testing.assert_allclose(dual.field_weights(), [1.0, 0.7, 0.1])
    with pytest.raises(ValueError, match="needs 2 thresholds"):
        DualState(cfg, 3)


@pytest.mark.parametrize("formulation", ["fair", "constrained"])
def test_resumed_state_continues_like_an_uninterrupted_run(formulation):
    """A coordinator restarted from its last published update (lambda, index, slack) and fed the later
    costs gives the updates of a run that never stopped."""
    cfg = Config().replace(**{"dual.period_steps": 5, "dual.formulation": formulation})
    rng = np.random.default_rng(0)
    costs = rng.uniform(0.2, 1.5, size=(31, 4))
    thresholds = np.array([0.5, 0.6, 0.7, 0.8]) if formulation == "constrained" else None
    ref = DualState(cfg, 4, thresholds)
    lams = {}
    for t in range(1, 31):
        if ref.observe(t, costs[t]):
            lams[t] = ref.lam.copy()
    first = DualState(cfg, 4, thresholds)
    published = None
    for t in range(1, 13):              # killed at step 12; its last update was at step 10
        if first.observe(t, costs[t]):
            published = (first.lam.copy(), first.updates, first.slack.copy())
    again = DualState(cfg, 4, thresholds)
    again.resume(*published)
    assert again.updates == 2
    for t in range(11, 31):
        if again.observe(t, costs[t]):
            np.testing.assert_array_equal(again.lam, lams[t])
    np.testing.assert_array_equal(again.lam, ref.lam)
    with pytest.raises(ValueError, match="resumed lambda"):
        again.resume(np.array([np.nan] * len(ref.lam)), 1, ref.slack)
