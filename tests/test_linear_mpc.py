"""The linear MPC (sandbox/control/linear_mpc.py): model, DPP and compiled once, bounds, closed loop."""

from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest

from sandbox.control.linear_mpc import (
    USABLE_STATUSES,
    LinearModel,
    LinearMPC,
    LinearMPCProblem,
    LinearMPCSettings,
    augment_with_distances,
    bound_violation,
    distance_matrix,
    is_dpp,
)
from sandbox.control.registry import make_controller
from sandbox.loop import run
from sandbox.metrics import constraint_table
from sandbox.model.distance import distance_rates
from sandbox.model.layout import N_STATE, POS, S, make_state
from sandbox.model.quadrotor import QuadrotorModel
from sandbox.params import override, paper
from sandbox.scenario import POI, Scenario, load_scenario


def free_scenario(start=(2.0, 2.0, 2.0)) -> Scenario:
    return Scenario(
        name="free",
        description="empty 10 x 10 m map",
        source=Path("test"),
        map_size_m=(10.0, 10.0),
        pois=(POI("P1", (7.0, 7.0)),),
        start_xyz_m=start,
        start_yaw_rad=0.0,
        floor_urdf=None,
        obstacles=(),
        params=paper(),
        duration_s=10.0,
    )


# -- the model --------------------------------------------------------------------------------
def test_hover_is_a_fixed_point_of_the_affine_model():
    params = paper()
    m = LinearModel.hover(params)
    x = make_state((3.0, 4.0, 2.0))
    np.testing.assert_allclose(m.step(x, m.u_hover), x, atol=1e-12)
    # no thrust: the drone falls g dt^2 / 2 in one step (gravity sits in c)
    x1 = m.step(x, np.zeros(4))
    assert x1[S.Z] == pytest.approx(2.0 - 0.5 * 9.81 * m.dt_s**2, abs=1e-12)
    assert x1[S.VZ] == pytest.approx(-9.81 * m.dt_s, abs=1e-12)


def test_zoh_model_matches_the_library_discretisation():
    params = paper()
    quad = QuadrotorModel(params.drone)
    A, B = quad.linearize(quad.hover_state(), quad.hover_input())
    Ad, Bd = QuadrotorModel.discretize(A, B, 0.05, "zoh")
    m = LinearModel.hover(params)
    np.testing.assert_allclose(m.Ad, Ad, atol=1e-14)
    np.testing.assert_allclose(m.Bd, Bd, atol=1e-14)


@pytest.mark.parametrize("psi", [0.0, 0.4, -1.2])
def test_distance_rows_follow_equation_4(psi):
    angles = paper().sensors.angles_rad
    D = distance_matrix(angles, psi)
    v = np.array([0.3, -0.7])
    np.testing.assert_allclose(D @ v, distance_rates(v[0], v[1], psi, angles), atol=1e-14)
    Az, Bz = augment_with_distances(np.zeros((N_STATE, N_STATE)), np.zeros((N_STATE, 4)), angles, psi)
    assert Az.shape == (N_STATE + 4, N_STATE + 4) and Bz.shape == (N_STATE + 4, 4)
    np.testing.assert_allclose(Az[N_STATE:, [S.VX, S.VY]], D)


def test_distance_states_integrate_the_velocity():
    """Flying at 1 m/s towards the front wall, the front distance drops by exactly 1 m/s * dt."""
    params = paper()
    m = LinearModel.hover(params, angles_rad=params.sensors.angles_rad)
    z = np.concatenate([make_state((2.0, 2.0, 2.0), vel_m_s=(1.0, 0.0, 0.0)), [3.0, 5.0, 4.0, 6.0]])
    z1 = m.step(z, m.u_hover)
    np.testing.assert_allclose(z1[N_STATE:], [3.0 - m.dt_s, 5.0, 4.0 + m.dt_s, 6.0], atol=1e-12)


# -- the problem -----------------------------------------------------------------------------
def test_problem_is_dpp_and_compiled_once():
    params = paper()
    mpc = LinearMPCProblem(LinearModel.hover(params), params)
    problem = mpc.problem
    rng = np.random.default_rng(0)
    for _ in range(6):
        x0 = make_state((rng.uniform(2, 8), rng.uniform(2, 8), 2.0), vel_m_s=rng.uniform(-0.5, 0.5, 3))
        sol = mpc.solve(x0, make_state((5.0, 5.0, 2.2)))
        assert sol.status == cp.OPTIMAL
        np.testing.assert_allclose(mpc.x0.value, x0)  # the parameter was re-assigned ...
    assert mpc.problem is problem  # ... in the same Problem object ...
    assert problem.is_dpp() and is_dpp(problem)
    assert mpc.builds == 1 and mpc.compilations == 1  # ... compiled by CVXPY once


def test_non_dpp_cost_is_refused_and_would_recompile():
    params = paper()

    def quad_form_cost(X, U, x_ref, u_ref, Q, R, P):
        N = U.shape[1]
        return cp.sum_squares(X[:, :N] - x_ref[:, :N]) + cp.quad_form(X[:, N] - x_ref[:, N], P)

    with pytest.raises(ValueError, match="not DPP"):
        LinearMPCProblem(LinearModel.hover(params), params, cost=quad_form_cost)
    mpc = LinearMPCProblem(LinearModel.hover(params), params, cost=quad_form_cost, require_dpp=False)
    for k in range(3):
        mpc.solve(make_state((2.0 + 0.1 * k, 2.0, 2.0)), make_state((3.0, 2.0, 2.0)))
    assert mpc.compilations == 3


def test_bounds_hold_on_the_prediction():
    """From moving, tilted states, every prediction keeps every bound (tol 1e-6).

    (Not from any state: tilted 0.34 rad while already at 0.63 m/s, the drone cannot level off
    before v_x passes 1 m/s, and the hard-bounded QP is rightly infeasible.)"""
    params = paper()
    mpc = LinearMPCProblem(LinearModel.hover(params), params, LinearMPCSettings(steps=25))
    rng = np.random.default_rng(3)
    for _ in range(8):
        x0 = make_state(
            (rng.uniform(1, 9), rng.uniform(1, 9), rng.uniform(1.6, 2.7)),
            rng.uniform(-0.15, 0.15, 3),
            rng.uniform(-0.6, 0.6, 3) * [1, 1, 0.5],
            rng.uniform(-1.0, 1.0, 3),
        )
        goal = make_state((rng.uniform(0, 10), rng.uniform(0, 10), rng.uniform(1.5, 2.8)))
        sol = mpc.solve(x0, goal)
        assert sol.status in USABLE_STATUSES
        viol = bound_violation(mpc, sol)
        assert viol["state"] < 1e-6 and viol["input"] < 1e-6, viol


def test_an_infeasible_start_falls_back_without_raising():
    """Far below z_min and falling, no input reaches z >= 1.5 m in one step: status infeasible,
    the controller holds hover thrust and says so."""
    sc = free_scenario()
    c = LinearMPC(waypoints_m=[(3.0, 2.0, 2.0)])
    c.reset(sc)
    from sandbox.control.base import Observation

    x = make_state((2.0, 2.0, 0.5), vel_m_s=(0.0, 0.0, -0.5))
    u = c.act(Observation(0.0, x, np.full(4, 12.0), np.zeros(1)))
    assert c.info.fallback and c.info.status not in USABLE_STATUSES
    np.testing.assert_allclose(u, c.mpc.model.u_hover)


def test_registry_builds_the_linear_mpc():
    c = make_controller("linear_mpc", {"steps": 12, "waypoints_m": [[1.0, 1.0, 2.0]]})
    assert isinstance(c, LinearMPC) and c.settings.steps == 12
    with pytest.raises(ValueError, match="bad settings"):
        make_controller("linear_mpc", {"no_such_setting": 1})


# -- closed loop on the plant ----------------------------------------------------------------
def test_waypoint_step_on_the_plant():
    """A 3.2 m step: within 5 cm at 8 s, bounds within 1% on the plant, no fallback, compiled once."""
    sc = free_scenario()
    goal = np.array([5.0, 3.5, 2.4])
    c = LinearMPC(waypoints_m=[goal], loop=False, record=True)
    data = run(sc, c, duration_s=8.0)
    assert np.linalg.norm(data.state[-1, POS] - goal) < 0.05
    broken = [r.name for r in constraint_table(data) if not r.holds and r.name not in ("xi", "d [m]")]
    assert not broken, broken
    assert max(bound_violation(c.mpc, s)["state"] for s in c.history) < 1e-6
    assert not data.fallback.any() and c.mpc.compilations == 1 and c.mpc.builds == 1


@pytest.mark.slow
def test_stops_at_d_min_before_the_wall():
    """With the distance states and P = Q the drone stops 0.40 m from the wall and never touches it."""
    sc = load_scenario("wall")
    c = LinearMPC(waypoints_m=[(8.0, 1.0, 1.8)], loop=False, with_distances=True, terminal="q")
    data = run(sc, c, duration_s=8.0)
    front = data.distances_m[:, 0]
    assert front.min() >= 0.38
    assert front[-1] == pytest.approx(0.40, abs=0.01)
    assert data.state[:, S.X].max() < 4.9 and not data.contact.any()


def test_tighter_velocity_bound_is_respected():
    params = override(paper(), {"bounds.vxy_m_s": 0.6})
    mpc = LinearMPCProblem(LinearModel.hover(params), params)
    sol = mpc.solve(make_state((2.0, 2.0, 2.0)), make_state((8.0, 8.0, 2.0)))
    assert np.abs(sol.X[S.VX]).max() <= 0.6 + 1e-6
    assert np.abs(sol.X[S.VX]).max() > 0.55  # it rides the bound


def test_distance_states_default_on_only_where_there_are_obstacles():
    c = LinearMPC()
    c.reset(load_scenario("wall"))
    assert c.mpc.model.n_d == 4
    c.reset(load_scenario("distributed"))
    assert c.mpc.model.n_d == 0
    c = LinearMPC(with_distances=False)
    c.reset(load_scenario("wall"))
    assert c.mpc.model.n_d == 0
