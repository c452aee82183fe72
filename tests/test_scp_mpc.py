"""The SCP heat MPC (sandbox/control/scp_mpc.py): Jacobians, the QP, the tour of `distributed`."""

import dataclasses

import numpy as np
import pytest

from sandbox.control.base import Observation
from sandbox.control.linear_mpc import is_dpp
from sandbox.control.lqr import HoldPosition
from sandbox.control.registry import make_controller
from sandbox.control.scp_mpc import SCPHeatMPC, SCPSettings, heat_jacobians
from sandbox.loop import run, start_state
from sandbox.metrics import constraint_table, mean_summed_heat, visit_times
from sandbox.model.heat import heat_rates
from sandbox.model.layout import S
from sandbox.scenario import load_scenario

TOUR = {"heat.gaussian_normalised": False, "heat.rate_factor": 0.05}  # lesson 5's formulation


@pytest.mark.parametrize("normalised", [True, False])
def test_heat_jacobians_match_finite_differences(normalised):
    sc = load_scenario("distributed")
    pois = sc.poi_gains()
    heat = dataclasses.replace(sc.params.heat, gaussian_normalised=normalised)
    rng = np.random.default_rng(1)
    h = 1e-6
    for _ in range(20):
        p, xi = rng.uniform(0, 10, 2), rng.uniform(0, 1, pois.n)
        f, J_p, J_xi = heat_jacobians(p, xi, pois, heat)
        np.testing.assert_allclose(f, heat_rates(p, xi, pois, heat), atol=1e-12)
        for j, d in enumerate(np.eye(2)):
            fd = (heat_rates(p + h * d, xi, pois, heat) - heat_rates(p - h * d, xi, pois, heat)) / (2 * h)
            np.testing.assert_allclose(J_p[:, j], fd, atol=1e-8)
        for i, d in enumerate(np.eye(pois.n)):
            fd = (heat_rates(p, xi + h * d, pois, heat) - heat_rates(p, xi - h * d, pois, heat)) / (2 * h)
            assert J_xi[i] == pytest.approx(fd[i], abs=1e-8)
            np.testing.assert_allclose(np.delete(fd, i), 0.0, atol=1e-12)  # POI j's heat ignores xi_i


def test_qp_is_dpp_and_its_linear_heat_matches_the_law_on_the_reference_path():
    """Evaluated on its own linearisation path, the QP's heat model is Euler of the true law."""
    sc = load_scenario("distributed", TOUR)
    c = SCPHeatMPC(record=True)
    c.reset(sc)
    assert is_dpp(c.problem)
    x = start_state(sc)
    xy_bar = np.outer(x[[S.X, S.Y]], np.ones(c.settings.steps + 1)) + np.linspace(0, 1.2, c.settings.steps + 1)
    lin = c.linearise(xy_bar, sc.xi0())
    xi_lin = lin["a"] * lin["xi_bar"][:, :-1] + lin["bx"] * xy_bar[0, :-1] + lin["by"] * xy_bar[1, :-1] + lin["e"]
    xi_true = (
        lin["xi_bar"][:, :-1]
        + c.settings.dt_s
        * np.array([heat_rates(xy_bar[:, k], lin["xi_bar"][:, k], c.pois, c.heat) for k in range(c.settings.steps)]).T
    )
    np.testing.assert_allclose(xi_lin, xi_true, atol=1e-12)


def test_plan_respects_the_trust_region_and_the_bounds():
    sc = load_scenario("distributed", TOUR)
    c = SCPHeatMPC(trust_region_m=0.3, record=True)
    c.reset(sc)
    x = start_state(sc)
    c.act(Observation(0.0, x, np.full(4, 12.0), sc.xi0()))
    plan = c.history[-1]
    assert np.abs(plan.X[[S.X, S.Y], 1:] - plan.xy_ref[:, 1:]).max() <= 0.3 + 1e-6
    lo, hi = sc.params.bounds.state_lower(), sc.params.bounds.state_upper()
    assert (plan.X[:, 1:] >= lo[:, None] - 1e-6).all() and (plan.X[:, 1:] <= hi[:, None] + 1e-6).all()
    assert (plan.U >= sc.params.u_lower()[:, None] - 1e-6).all() and (
        plan.U <= sc.params.u_upper()[:, None] + 1e-6
    ).all()


def test_settings_are_checked_and_registered():
    with pytest.raises(TypeError, match="unknown SCP setting"):
        SCPHeatMPC(horizon=3)
    with pytest.raises(ValueError, match=r"^SCPSettings: .*trust_region_m > 0"):
        SCPSettings(trust_region_m=0.0).validate()
    c = make_controller("scp_mpc", {"steps": 10, "trust_region_m": 0.5})
    assert isinstance(c, SCPHeatMPC) and c.settings.steps == 10


def test_holds_u0_between_solves():
    """solve_every = 2: one QP per 0.1 s SCP step, its first input applied twice."""
    sc = load_scenario("distributed", TOUR)
    c = SCPHeatMPC(record=True)
    data = run(sc, c, duration_s=1.0)
    assert len(c.history) == 10 and c.compilations == 1
    np.testing.assert_allclose(data.u_cmd[0], data.u_cmd[1])


@pytest.mark.slow
def test_tours_distributed_for_120_s():
    """Lesson 5's acceptance: every POI within 1 m, J at least 30% below hovering at the start,
    bounds on the plant, no fallback, compiled once."""
    sc = load_scenario("distributed", TOUR)
    c = SCPHeatMPC()
    data = run(sc, c, duration_s=120.0)
    hover = run(sc, HoldPosition(), duration_s=120.0)
    visits = visit_times(data, radius_m=1.0)
    assert all(len(v) > 0 for v in visits), [len(v) for v in visits]
    assert mean_summed_heat(data) <= 0.7 * mean_summed_heat(hover)
    assert all(row.holds for row in constraint_table(data)), [r.name for r in constraint_table(data) if not r.holds]
    assert not data.fallback.any() and c.compilations == 1


@pytest.mark.slow
def test_printed_formulation_stalls():
    """The paper's normalised (7): after 40 s, at least two POIs were never visited (docs/paper.md)."""
    sc = load_scenario("distributed", {"heat.rate_factor": 0.05, "heat.gaussian_normalised": True})
    data = run(sc, SCPHeatMPC(), duration_s=40.0)
    assert sum(len(v) == 0 for v in visit_times(data)) >= 2
