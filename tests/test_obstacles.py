"""The NMPC's obstacle handling: the map's half-spaces, the backends that take them, the geodesic
guide of the heat predictor, and the parks metric (issue 10, items 1 and 3)."""

from __future__ import annotations

import numpy as np
import pytest

from sandbox import worldgen
from sandbox.control.hpipm_solver import DirectRTISolver
from sandbox.control.hpipm_solver import available as direct_hpipm_available
from sandbox.control.ipopt_backend import IpoptBackend, IpoptOptions
from sandbox.control.nmpc import NMPC, NMPCSettings
from sandbox.control.nmpc_solvers import RTISolver
from sandbox.control.obstacles import MapHalfSpaces
from sandbox.control.solve import SolveStatus
from sandbox.geometry import Footprint
from sandbox.log import RunData
from sandbox.loop import start_state
from sandbox.metrics import PARK_MIN_S, parks
from sandbox.model.layout import TAU, S, U
from sandbox.model.ocp import INACTIVE_B_M, HalfSpaceRows
from sandbox.planning import GeodesicGuide

needs_direct_hpipm = pytest.mark.skipif(not direct_hpipm_available(), reason="direct HPIPM binding not available")


def random_footprints(rng, n):
    return [
        Footprint(
            (float(rng.uniform(2, 8)), float(rng.uniform(2, 8))),
            (float(rng.uniform(0.05, 1.0)), float(rng.uniform(0.05, 1.0))),
            float(rng.uniform(-np.pi, np.pi)),
        )
        for _ in range(n)
    ]


# ------------------------------------------------------------------------------------------------
# MapHalfSpaces
def test_half_space_separates_the_point_from_its_footprint():
    """Each row keeps its whole footprint (its corners) on the far side, and its margin at the
    node's position is the signed distance minus the clearance (seeded random boxes and points)."""
    rng = np.random.default_rng(3)
    clearance = 0.5
    for _ in range(20):
        fp = random_footprints(rng, 1)[0]
        gen = MapHalfSpaces([fp], 1, clearance, range_m=50.0)
        pts = rng.uniform(0, 10, (40, 2))
        rows = gen.rows(pts)[:, 0]
        n, b = rows[:, :2], rows[:, 2]
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-9)
        corners = fp.corners()
        # every corner of the footprint: n . c <= b - clearance (on the far side)
        assert np.all(corners @ n.T <= (b - clearance)[None] + 1e-9)
        sd = np.asarray(fp.signed_distance(pts))
        np.testing.assert_allclose(np.einsum("ni,ni->n", n, pts) - b, sd - clearance, atol=1e-9)


def test_rows_are_the_nearest_boxes_and_padded_inactive():
    near, far = Footprint((3.0, 0.0), (0.5, 0.5)), Footprint((9.0, 0.0), (0.5, 0.5))
    gen = MapHalfSpaces([far, near], 3, 0.5, range_m=4.0)
    rows = gen.rows(np.array([[0.0, 0.0], [6.0, 0.0]]))
    # at x = 0 only `near` is in range (2.5 m; `far` at 8.5 m): one active row, two inactive
    np.testing.assert_allclose(rows[0, 0], [-1.0, 0.0, -2.5 + 0.5])  # n = -x at c = (2.5, 0)
    assert np.all(rows[0, 1:, :2] == 0) and np.all(rows[0, 1:, 2] == INACTIVE_B_M)
    # at x = 6 both are 2.5 m away: two active rows (normals +x from near, -x from far)
    assert sorted(rows[1, :2, 0].tolist()) == [-1.0, 1.0] and rows[1, 2, 2] == INACTIVE_B_M
    assert MapHalfSpaces([], 2, 0.5, 3.0).rows(np.zeros((4, 2))).shape == (4, 2, 3)


def test_point_inside_a_box_gets_the_nearest_side_outward():
    fp = Footprint((0.0, 0.0), (1.0, 0.2))
    row = MapHalfSpaces([fp], 1, 0.5, 5.0).rows(np.array([[0.3, 0.1]]))[0, 0]
    np.testing.assert_allclose(row, [0.0, 1.0, 0.2 + 0.5])


def test_half_space_rows_refuse_bad_data():
    hs = HalfSpaceRows(2, 1e4)
    with pytest.raises(ValueError, match=r"shape \(N, n_rows, 3\) = \(5, 2, 3\)"):
        hs.check(np.zeros((5, 3, 3)), 5)
    with pytest.raises(ValueError, match="finite"):
        hs.check(np.full((5, 2, 3), np.nan), 5)
    with pytest.raises(ValueError, match="n_rows must be an integer >= 1"):
        HalfSpaceRows(0, 1.0)
    np.testing.assert_array_equal(hs.check(None, 5), hs.empty(5))


def test_obstacle_settings_choose_the_ocp_parts():
    from sandbox.scenario import load_scenario

    sc = load_scenario("obstacle")
    for name, rays, rows in (("map", False, True), ("paper-rays", True, False), ("map+rays", True, True)):
        c = NMPC(obstacles=name, compile_stage=False)
        c.reset(sc)
        soft = c.ocp.constraints.soft
        has_rays = bool(np.isin(soft.index, np.arange(c.layout.d.start, c.layout.d.stop)).any())
        assert has_rays is rays and (c.ocp.constraints.halfspaces is not None) is rows, name
    assert NMPCSettings.from_preset("paper-literal").obstacles == "paper-rays"
    with pytest.raises(ValueError, match="'map', 'paper-rays', 'map\\+rays'"):
        NMPCSettings(obstacles="rays")


# ------------------------------------------------------------------------------------------------
# The backends with active half-spaces, against IPOPT: IPOPT's tight solution is a fixed point of
# an SQP step of each RTI backend under the same rows (as test_nmpc_solvers for the other rows).
TOL_FIXED_POINT = (0.05, 0.005)  # thrust N, torques N m (the same figures as test_nmpc_solvers)
BACKENDS = {
    "rti-hpipm": lambda ocp: RTISolver(ocp, "hpipm", False, qp_iter_max=100),
    "rti-hpipm-per-bound": lambda ocp: RTISolver(
        ocp, "hpipm", False, qp_iter_max=100, shared_slacks=False, eliminate_d=False
    ),
    "rti-hpipm-direct": pytest.param(
        lambda ocp: DirectRTISolver(ocp, False, qp_iter_max=100), marks=needs_direct_hpipm
    ),
}


@pytest.fixture(scope="module")
def near_obstacle(tmp_path_factory):
    """A drone 0.62 m from a pillar face flying at it at 0.8 m/s, too fast to keep the 0.5 m
    clearance (the soft rows' slacks are in play): IPOPT's tight plan, its rows. The paper's cost
    (no cost-to-go): the case tests the rows; with the cost-to-go (the default) the pull follows
    the geodesic path round the pillar, and the plan without rows goes 1.25x deeper, not 1.5x."""
    sc = worldgen.family(tmp_path_factory.mktemp("w"), seeds=[0], kinds=["pillars"])[0]
    fp = sc.footprints()[0]
    ctrl = NMPC(compile_stage=False, cost_to_go="none")
    ctrl.reset(sc)
    x = start_state(sc)
    x[S.X], x[S.Y] = fp.center_xy[0] - fp.half_xy[0] - 0.62, fp.center_xy[1] + 0.05
    x[S.VX] = 0.8
    zeta0 = np.concatenate([x, np.full(ctrl.layout.n_d, 5.0), sc.xi0()])
    guess = ctrl._initial_guess(zeta0)
    rows = ctrl.halfspace_rows(guess)
    q = ctrl.stage_params(zeta0)
    ref = IpoptBackend(ctrl.ocp, IpoptOptions(tol=1e-10, max_iter=500)).solve(zeta0, q, guess, rows)
    assert ref.ok, ref.message
    return ctrl.ocp, zeta0, q, rows, ref


def test_ipopt_plan_is_held_back_by_the_half_spaces(near_obstacle):
    ocp, zeta0, q, rows, ref = near_obstacle
    hs = ocp.constraints.halfspaces
    margin = (
        np.einsum("nr,nr->nr", rows[:, :, 0], np.repeat(ref.Z[S.X, 1:, None], hs.n_rows, 1))
        + rows[:, :, 1] * ref.Z[S.Y, 1:, None]
        - rows[:, :, 2]
    )
    assert -0.2 < margin.min() < -1e-3  # the rows are in play: violated a little, penalised
    np.testing.assert_allclose(ref.S[len(ocp.constraints.soft) :], np.maximum(0, -margin).T, atol=1e-6)
    free = IpoptBackend(ocp, IpoptOptions(tol=1e-10, max_iter=500)).solve(zeta0, q, _hover_guess(ocp, zeta0), None)
    assert free.ok
    free_margin = rows[:, :, 0] * free.Z[S.X, 1:, None] + rows[:, :, 1] * free.Z[S.Y, 1:, None] - rows[:, :, 2]
    # without the rows the plan goes deeper, for longer
    deep, held = np.maximum(0, -free_margin).sum(), np.maximum(0, -margin).sum()
    assert deep > 1.5 * held, f"summed violation {deep:.3f} m free vs {held:.3f} m held back"


def _hover_guess(ocp, zeta0):
    from sandbox.control.solve import Guess

    N = ocp.N
    Z = np.repeat(zeta0[:, None], N + 1, axis=1)
    Z[S.VX : S.PSI_DOT + 1, 1:] = 0.0
    Uk = np.repeat(ocp.cost.u_ref[:, None], N, axis=1)
    return Guess(Z, Uk, np.zeros((ocp.constraints.n_slack, N)))


@pytest.mark.parametrize("make", BACKENDS.values(), ids=BACKENDS.keys())
def test_backend_keeps_ipopt_solution_under_the_half_spaces(make, near_obstacle):
    ocp, zeta0, q, rows, ref = near_obstacle
    res = make(ocp).iterate(zeta0, q, ref.Z, ref.U, 1, rows)
    assert res.status is SolveStatus.SOLVED and res.ok, f"{res.status} {res.message}"
    du = np.abs(res.U - ref.U)
    assert du[U.FZ].max() <= TOL_FIXED_POINT[0], f"thrust plan moved by {du[U.FZ].max():.3g} N"
    assert du[TAU].max() <= TOL_FIXED_POINT[1], f"torque plan moved by {du[TAU].max():.3g} N m"
    v_ref = ocp.constraints.halfspaces.violations(ref.Z, rows)
    np.testing.assert_allclose(ocp.constraints.halfspaces.violations(res.Z, rows), v_ref, atol=1e-3)


# ------------------------------------------------------------------------------------------------
# The geodesic guide
def test_virtual_goal_is_the_goal_in_sight_and_around_the_wall_otherwise():
    wall = Footprint((5.0, 5.0), (0.1, 2.0))  # a thin wall x = 5, y in [3, 7]
    goals = np.array([[8.0, 5.0], [2.0, 8.0]])
    guide = GeodesicGuide([wall], (0.0, 10.0), (0.0, 10.0), goals, clearance_m=0.5)
    p0 = np.array([2.0, 5.0])
    v = guide.virtual_goals(p0)
    np.testing.assert_array_equal(v[1], goals[1])  # in sight: the goal itself
    D = float(guide.fields[0].at(p0))
    assert D > np.linalg.norm(goals[0] - p0) + 0.5  # the path goes round the wall
    np.testing.assert_allclose(np.linalg.norm(v[0] - p0), D, rtol=1e-9)
    t = (v[0] - p0) / D
    # the first direction leads towards one end of the wall (|y - 5| grows), not into it
    assert abs(t[1]) > 0.5 and not wall.crosses(p0, p0 + 1.0 * t, 0.5)


def test_predictor_uses_the_virtual_goals_only_where_hidden(tmp_path):
    sc = worldgen.family(tmp_path, seeds=[0], kinds=["behind"])[0]
    geo, euc = NMPC(compile_stage=False), NMPC(heat_distance="euclidean", compile_stage=False)
    geo.reset(sc)
    euc.reset(sc)
    zeta0 = np.concatenate([start_state(sc), np.full(geo.layout.n_d, 5.0), sc.xi0()])
    lay = geo.ocp.model.params
    qg, qe = (
        geo.stage_params(zeta0)[lay.xy].reshape(-1, 2, order="F"),
        euc.stage_params(zeta0)[lay.xy].reshape(-1, 2, order="F"),
    )
    np.testing.assert_array_equal(qe, sc.poi_gains().xy_m)
    start = np.asarray(sc.start_xyz_m[:2])
    hidden = [any(fp.crosses(start, p, 0.0) for fp in sc.footprints()) for p in sc.poi_gains().xy_m]
    assert any(hidden)  # a "behind" world hides some POI from the start
    for k, h in enumerate(hidden):
        if not h:
            np.testing.assert_array_equal(qg[k], qe[k])
    assert any(not np.allclose(qg[k], qe[k]) for k, h in enumerate(hidden) if h)


# ------------------------------------------------------------------------------------------------
# Parks
def _run(speed, heat_total, dt=0.1):
    n = len(speed)
    state = np.zeros((n, 12))
    state[:, S.VX] = speed
    return RunData(
        t_s=np.arange(n) * dt,
        state=state,
        u_cmd=np.zeros((n, 4)),
        u_applied=np.zeros((n, 4)),
        saturated=np.zeros(n, bool),
        heat=np.asarray(heat_total, float)[:, None],
        distances_m=np.full((n, 4), 5.0),
        contact=np.zeros(n, bool),
        solve_time_s=np.zeros(n),
        fallback=np.zeros(n, bool),
        cost=np.zeros(n),
        meta={},
    )


def test_parks_count_still_stretches_while_the_heat_rises():
    n = 300  # 30 s at 10 Hz
    speed = np.full(n, 0.5)
    speed[20:100] = 0.01  # 7.9 s still, heat rising: a park
    speed[150:190] = 0.01  # 3.9 s still: too short
    speed[200:280] = 0.0  # 7.9 s still, heat falling (a POI being cooled): not a park
    heat = np.linspace(0.0, 3.0, n)
    heat[200:280] = np.linspace(3.0, 1.0, 80)
    got = parks(_run(speed, heat))
    assert len(got) == 1 and got[0][0] == pytest.approx(2.0) and got[0][1] - got[0][0] == pytest.approx(7.9)
    assert PARK_MIN_S == 5.0


# ------------------------------------------------------------------------------------------------
# The predictor's heating beyond h_inc's peak
def test_capped_predictor_never_heats_slower_farther_away():
    """heat_far "capped": the predictor's xi_dot of a POI grows with the distance up to h_inc's
    peak and stays there (the printed law falls again beyond 0.8785 l_max); near the POI it is the
    plant's law; "paper" is the printed law everywhere."""
    from sandbox.model import heat as heat_law
    from sandbox.scenario import load_scenario

    sc = load_scenario("conglomerate")
    g = sc.poi_gains()
    out = {}
    for far in ("capped", "paper"):
        # the heat law alone, as printed near the POI: no travel block in q, the printed cooling
        c = NMPC(heat_far=far, compile_stage=False, cost_to_go="none", heat_cold="paper")
        c.reset(sc)
        q = np.concatenate([c._p_poi, [0.0]])
        xi = np.zeros(len(sc.pois))
        poi = g.xy_m[0]
        ls = np.linspace(0.0, 14.0, 141)
        out[far] = np.array([float(c.ocp.model.xi_dot(poi + [d, 0.0], xi, q)[0]) for d in ls])
    plant = heat_law.xi_dot(ls, 0.0, g.k_inc[0], g.k_dec[0], g.k_sigma[0], g.l_max_m[0], sc.params.heat)
    np.testing.assert_allclose(out["paper"], plant, rtol=1e-9, atol=1e-12)
    near = ls <= 0.8785 * g.l_max_m[0] - 1.0
    np.testing.assert_allclose(out["capped"][near], plant[near], rtol=1e-3, atol=1e-9)
    beyond = ls >= 0.8785 * g.l_max_m[0] + 0.5
    assert np.all(np.diff(out["capped"][beyond]) >= -1e-12)  # never slower farther away
    assert np.any(np.diff(plant[beyond]) < -1e-6)  # while the printed law is
