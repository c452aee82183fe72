"""Fewer heat states in the RTI's QP (sandbox/control/heat_condensing.py, NMPCSettings.qp_heats):
the far heats' gradient is the exact one, the POI slots carry the right data, the slots' rule
(reach, promotion, the cap's warning) on constructed cases, qp_heats = "auto" flies the full QP
up to 10 POIs, and on recorded states the K-heat QP flies the inputs of the full one."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from sandbox.control import heat_condensing as hc
from sandbox.control.heat_condensing import HeatReducedRTI, reduced_params
from sandbox.control.hpipm_solver import DirectRTISolver
from sandbox.control.nmpc import NMPC, NMPCSettings
from sandbox.control.ocp import NMPCParamLayout, nmpc_ocp
from sandbox.control.solve import RealTimeWarning
from sandbox.model.layout import S, StageParamLayout, ZetaLayout
from sandbox.model.quadrotor import QuadrotorModel
from sandbox.scenario import load_scenario


def _backend(n: int, K: int, heat: bool = False, **changes):
    p = load_scenario("conglomerate").params
    st = NMPCSettings(**changes)
    lay = ZetaLayout(len(p.sensors.angles_rad), n)
    full, red = nmpc_ocp(p, lay, st), nmpc_ocp(p, ZetaLayout(lay.n_d, K), st)
    return HeatReducedRTI(full, red, compile_stage=False, heat=p.heat if heat else None), full, lay, p


def test_reduced_params_put_each_selected_poi_in_its_slot():
    rng = np.random.default_rng(3)
    pairs = [
        (StageParamLayout(7), StageParamLayout(3)),
        (NMPCParamLayout(7, True), NMPCParamLayout(3, True)),
        (NMPCParamLayout(7, False, True), NMPCParamLayout(3, False, True)),  # the known acceleration
        (NMPCParamLayout(7, True, True), NMPCParamLayout(3, True, True)),
    ]
    for full, red in pairs:
        q = rng.normal(size=full.size)
        sel = np.array([1, 4, 6])
        qr = reduced_params(full, red, q, sel)
        for name in full.FIELDS:
            assert np.array_equal(qr[red.block(name)], q[full.block(name)][sel])
        if isinstance(full, NMPCParamLayout):
            if full.cost_to_go:
                assert np.array_equal(qr[red.travel], q[full.travel][sel])
            assert np.array_equal(qr[red.accel], q[full.accel])
            assert (red.accel.stop - red.accel.start) == 3 * full.known_acceleration
        assert qr[red.psi_ray] == q[full.psi_ray]


@pytest.mark.parametrize("cost_to_go", ["none", "geodesic"])
@pytest.mark.parametrize("n", [9, 14])  # below and above MAPPED_FROM_POIS: both heat forms' rows
def test_far_heat_gradient_is_the_exact_one(cost_to_go, n):
    """On a plan without gaps (rolled out through F), the adjoint gradient of the far heats' cost
    equals CasADi's gradient of that cost through F's heat rows, with respect to every drone state
    and input of the plan."""
    K = 3
    rti, full, lay, p = _backend(n, K, cost_to_go=cost_to_go)
    N, m = full.N, full.model
    rng = np.random.default_rng(11)
    plo = m.params
    q = np.zeros(plo.size)
    q[plo.xy] = rng.uniform(0, 10, 2 * n)
    for name, lo, hi in (("k_inc", 0.5, 2), ("k_dec", 1, 5), ("k_sigma", 0.5, 2), ("l_max", 5, 15)):
        q[plo.block(name)] = rng.uniform(lo, hi, n)
    if isinstance(plo, NMPCParamLayout) and plo.cost_to_go:
        q[plo.travel] = rng.uniform(0, 0.2, n)
    iota = np.zeros(12)
    iota[[S.X, S.Y, S.Z]] = [4.0, 5.0, 1.0]
    iota[[S.VX, S.VY]] = [0.8, -0.5]
    zeta0 = lay.pack(iota, rng.uniform(0.5, 3, lay.n_d), rng.uniform(0.05, 0.9, n))
    hover = QuadrotorModel(p.drone).hover_input()
    U = hover[:, None] + rng.normal(0, [[0.3], [0.002], [0.002], [0.0005]], (4, N))
    Z = np.zeros((lay.size, N + 1))
    Z[:, 0] = zeta0
    for k in range(N):
        Z[:, k + 1] = np.asarray(m.F(Z[:, k], U[:, k], q)).ravel()
    rti._zeta0, rti._q, rti._Z = zeta0, q, Z.copy()
    rti._sel = rti.select(zeta0, q)
    rti._far = np.setdiff1d(np.arange(n), rti._sel)
    keep_r = np.r_[np.arange(lay.xi.start), lay.xi.start + rti._sel]
    gx, gu = rti.gradient(Z[keep_r], U)
    # the same cost through F's heat rows, the drone's plan as free variables
    Xs, Us = ca.SX.sym("X", 12, N), ca.SX.sym("U", 4, N)
    far = lay.xi.start + rti._far
    h, cost = ca.SX(zeta0[far]), 0
    c = full.cost
    for k in range(N):
        z = ca.vertcat(Xs[:, k], ca.SX(Z[12 : lay.xi.start, k]), ca.SX(Z[lay.xi, k]))
        z[far] = h
        h = m.F(z, Us[:, k], q)[far]
        w = c.qf[far] if k == N - 1 else c.stage_factor * c.q[far]
        cost += c.scale * ca.sum1(ca.SX(w) * h**2)
    g = ca.Function("g", [Xs, Us], [ca.jacobian(cost, Xs).reshape((12, N)), ca.jacobian(cost, Us).reshape((4, N))])
    gx_ref, gu_ref = (np.asarray(v) for v in g(Z[:12, :N], U))
    assert np.max(np.abs(gx_ref)) > 0  # the far heats do pull
    assert np.max(np.abs(gx[:, 1:] - gx_ref[:, 1:])) <= 1e-9 * np.max(np.abs(gx_ref))
    assert np.max(np.abs(gu - gu_ref)) <= 1e-9 * np.max(np.abs(gu_ref))


def test_select_takes_the_nearest_pois():
    rti, full, lay, _ = _backend(8, 3)
    plo = full.model.params
    q = np.zeros(plo.size)
    xy = np.array([[0, 0], [9, 9], [5, 5], [4, 6], [1, 9], [6, 4], [9, 0], [2, 2]], float)
    q[plo.xy] = xy.ravel("F")
    zeta0 = np.zeros(lay.size)
    zeta0[[S.X, S.Y]] = [5.2, 5.1]
    assert rti.select(zeta0, q).tolist() == [2, 3, 5]
    with pytest.raises(ValueError, match=r"K = 8 heats in the QP must lie in 1\.\.3"):
        HeatReducedRTI(_backend(3, 1)[1], full, compile_stage=False)


@pytest.mark.slow
def test_fewer_qp_heats_fly_the_inputs_of_the_full_qp():
    """On conglomerate's recorded states with 16 seeded POIs, the QP with 6 heats gives the full
    QP's inputs: thrust within 0.02 N and torques within 0.005 N m at every step, no fallback;
    the reduced plan's heats are finite everywhere."""
    from sandbox.bench.measure import scaled_scenario
    from sandbox.bench.states import load_states
    from sandbox.control.base import Observation

    seg = next(s for s in load_states() if s.scenario == "conglomerate")
    sc = scaled_scenario(16, 30)
    xi = sc.xi0()
    ctrls = [NMPC(compile_stage=False, qp_heats=0), NMPC(compile_stage=False, qp_heats=6)]
    for c in ctrls:
        c.reset(sc)
    assert isinstance(ctrls[1].backend, HeatReducedRTI) and not isinstance(ctrls[0].backend, HeatReducedRTI)
    for i in range(12):
        obs = Observation(float(seg.t_s[i]), seg.state[i], seg.distances_m[i], xi)
        u_full, u_red = (c.act(obs) for c in ctrls)
        assert not any(c.info.fallback for c in ctrls)
        assert abs(u_full[0] - u_red[0]) <= 0.02 and np.max(np.abs(u_full[1:] - u_red[1:])) <= 0.005


# ------------------------------------------------------------------------------------------------
# The slots' rule: reach and promotion, from the heat law's own parameters
def _analytic_pulls(l_m, xi, k_inc, k_dec, k_sigma, l_max, heat):
    """|d h_dec / d l| and |d h_inc / d l| written out by hand (the unnormalised well of the
    calibrated default), independently of the grid in heat_condensing."""
    sig = heat.sigma_min_m + np.tanh(k_sigma * xi) * (heat.sigma_max_m - heat.sigma_min_m)
    well = (k_dec + xi) * l_m / sig**2 * np.exp(-(l_m**2) / (2 * sig**2))
    s = (l_m / l_max) ** 2
    inc = np.abs(k_inc * 2 * (1 - 2 * s * np.tanh(s)) / np.cosh(s) ** 2 * 2 * l_m / l_max**2)
    return well, inc


@pytest.mark.parametrize("gains", [(1.0, 3.0, 1.0, 10.0), (2.0, 1.0, 0.5, 6.0), (0.5, 5.0, 2.0, 15.0)])
def test_well_radius_is_where_the_well_pull_falls_below_the_heating(gains):
    """Beyond the radius the well's pull is below the heating's largest at every heat up to the
    bound; just inside it some heat's is above (hand-written derivatives, not the module's grid)."""
    heat = load_scenario("conglomerate").params.heat
    k_inc, k_dec, k_sigma, l_max = gains
    [r] = hc.well_radius_m([k_inc], [k_dec], [k_sigma], [l_max], heat, 1.0)
    ls = np.linspace(0, 3 * l_max, 30001)
    inc_max = _analytic_pulls(ls, 0.0, *gains, heat)[1].max()
    xis = np.linspace(0, 1, 201)[:, None]
    outside = _analytic_pulls(np.linspace(r + 0.05, r + 10, 2000)[None, :], xis, *gains, heat)[0]
    assert outside.max() < inc_max
    inside = _analytic_pulls(np.array([[r - 0.05]]), xis, *gains, heat)[0]
    assert inside.max() >= inc_max
    assert 1.0 < r < 10.0  # a well of metres, as sigma_max = 2 m makes it
    # the fastest rise: the rate factor x h_inc's peak, 0.8955 K_inc (sandbox/model/heat.py)
    [rise] = hc.heating_rise_per_s([k_inc], [l_max], heat)
    assert rise == pytest.approx(heat.rate_factor * 0.8955 * k_inc, rel=1e-3)


def _world(n: int, K: int, xy: np.ndarray, drone_xy=(0.0, 0.0)):
    rti, full, lay, p = _backend(n, K, heat=True)
    plo = full.model.params
    q = np.zeros(plo.size)
    q[plo.xy] = xy.ravel("F")
    for name, v in (("k_inc", 1.0), ("k_dec", 3.0), ("k_sigma", 1.0), ("l_max", 10.0)):
        q[plo.block(name)] = v
    zeta0 = np.zeros(lay.size)
    zeta0[[S.X, S.Y]] = drone_xy
    return rti, full, q, zeta0, p


def test_reach_is_the_speed_bound_times_the_horizon_plus_the_well():
    """A POI just beyond the reach is out of it, one just inside is in; the reach is the planar
    speed bound x the horizon + the well radius of the POIs' gains."""
    n, K = 12, 3
    rti, full, q, zeta0, p = _world(n, K, np.zeros((12, 2)))
    [well] = hc.well_radius_m([1.0], [3.0], [1.0], [10.0], p.heat, p.bounds.xi[1])
    reach = np.hypot(p.bounds.vxy_m_s, p.bounds.vxy_m_s) * full.N * full.model.dt_s + well
    xy = np.zeros((n, 2))
    xy[:, 0] = np.r_[[0.5, reach - 0.05], reach + 0.05 + np.arange(n - 2)]  # two in reach
    rti, full, q, zeta0, _ = _world(n, K, xy)
    sel = rti.select(zeta0, q)
    assert rti.last is not None and rti.last.reach_m == pytest.approx(reach)
    assert rti.last.in_reach.tolist() == [True, True] + [False] * (n - 2)
    assert rti.last.needed == 2 and not rti.capped_warned  # 2 <= K: no warning
    assert sel.tolist() == [0, 1, 2]  # the free slot takes the next nearest


def test_a_far_poi_near_its_bound_is_promoted_into_the_qp():
    """A far POI whose plan comes within one period's largest rise of the upper bound takes a
    slot before the nearer ones; one planned two such rises below does not."""
    n, K = 10, 3
    xy = np.c_[np.arange(n) * 1.0, np.zeros(n)]
    rti, full, q, zeta0, p = _world(n, K, xy)
    margin = full.model.dt_s * hc.heating_rise_per_s([1.0], [10.0], p.heat)[0]
    hi = p.bounds.xi[1]
    plan = np.full((n, full.N + 1), 0.5)
    plan[9, -1] = hi - 0.5 * margin  # the farthest: promoted
    plan[8, -1] = hi - 2.0 * margin  # not near enough
    sel = rti.select(zeta0, q, plan)
    assert sel.tolist() == [0, 1, 9]
    assert rti.last is not None and rti.last.promoted.tolist() == [False] * 9 + [True]
    plan[8, 1] = hi + 0.1  # a broken bound anywhere in the plan: promoted too
    assert rti.select(zeta0, q, plan).tolist() == [0, 8, 9]


def test_more_pois_in_reach_than_slots_warns_once_and_keeps_the_nearest():
    n, K = 8, 3
    xy = np.c_[np.linspace(0.5, 4.0, n), np.zeros(n)]  # all within a few metres: in reach
    rti, _, q, zeta0, _ = _world(n, K, xy)
    with pytest.warns(RealTimeWarning, match=r"8 POIs are within reach .* the QP holds 3 .*the other 5"):
        assert rti.select(zeta0, q).tolist() == [0, 1, 2]
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rti.select(zeta0, q)  # once per backend


def test_far_heat_broken_bound_adds_its_penalty_gradient():
    """A far heat planned above its upper bound pulls by rho per unit of violation on top of its
    quadratic cost: the gradient with the bound lowered under the plan minus the gradient without
    it is the adjoint of rho at the violating nodes."""
    n, K = 6, 2
    rti, full, lay, p = _backend(n, K)
    N, m = full.N, full.model
    rng = np.random.default_rng(5)
    plo = m.params
    q = np.zeros(plo.size)
    q[plo.xy] = rng.uniform(0, 10, 2 * n)
    for name, v in (("k_inc", 1.0), ("k_dec", 3.0), ("k_sigma", 1.0), ("l_max", 10.0)):
        q[plo.block(name)] = v
    iota = np.zeros(12)
    iota[[S.X, S.Y, S.Z]] = [4.0, 5.0, 1.8]
    zeta0 = lay.pack(iota, rng.uniform(0.5, 3, lay.n_d), rng.uniform(0.2, 0.6, n))
    U = np.tile(QuadrotorModel(p.drone).hover_input()[:, None], (1, N))
    Z = np.zeros((lay.size, N + 1))
    Z[:, 0] = zeta0
    for k in range(N):
        Z[:, k + 1] = np.asarray(m.F(Z[:, k], U[:, k], q)).ravel()
    rti._zeta0, rti._q, rti._Z = zeta0, q, Z.copy()
    rti._sel = rti.select(zeta0, q)
    rti._far = np.setdiff1d(np.arange(n), rti._sel)
    keep_r = np.r_[np.arange(lay.xi.start), lay.xi.start + rti._sel]
    g0 = rti.gradient(Z[keep_r], U)
    j = rti._far[0]
    rti._xi_hi[j] = Z[lay.xi.start + j, N // 2] - 1e-9  # the plan breaks the bound from about N/2 on
    g1 = rti.gradient(Z[keep_r], U)
    h = Z[lay.xi.start + j, 1:]
    pen = rti._rho[j] * (h > rti._xi_hi[j])
    _, D, a, b = (v for v in rti._rows(Z, U))
    lam = np.zeros(N)  # the adjoint of the penalty alone: lam_k-1 = pen_k-1 + D_k lam_k
    lam[N - 1] = pen[N - 1]
    for k in range(N - 1, 0, -1):
        lam[k - 1] = pen[k - 1] + D[j, k] * lam[k]
    assert pen.any() and rti._rho[j] > 0
    assert np.allclose(g1[0] - g0[0], a[:, j] * lam, rtol=1e-9, atol=1e-12)
    assert np.allclose(g1[1] - g0[1], b[:, j] * lam, rtol=1e-9, atol=1e-12)


# ------------------------------------------------------------------------------------------------
# The setting
@pytest.mark.parametrize("bad", ["Auto", "all", "", -1, 1.5, True, None, [10]])
def test_qp_heats_refuses_bad_values_listing_the_allowed_ones(bad):
    with pytest.raises(ValueError, match=r"^NMPCSettings\.qp_heats must be 'auto' or an integer >= 0") as err:
        NMPCSettings(qp_heats=bad)
    assert repr(bad) in str(err.value)
    if bad == "Auto":
        assert "did you mean 'auto'" in str(err.value)
    for good in ("auto", 0, 1, 10, 200):
        assert NMPCSettings(qp_heats=good).qp_heats == good


def test_auto_keeps_the_full_qp_up_to_the_cap_and_the_cap_beyond():
    assert NMPCSettings().qp_heats == "auto"
    assert [hc.auto_qp_heats(n) for n in (1, 5, 10, 11, 50, 100)] == [1, 5, 10, 10, 10, 10]


def _recorded_inputs(n_pois: int, settings: list[dict], steps: int, swap=None):
    """Each controller's inputs on conglomerate's recorded states (n_pois seeded POIs; 5: the
    scenario's own), (steps, n_ctrl, 4); `swap(ctrls)` may replace backends after the reset."""
    from sandbox.bench.measure import scaled_scenario
    from sandbox.bench.states import load_states
    from sandbox.control.base import Observation

    seg = next(s for s in load_states() if s.scenario == "conglomerate")
    sc = load_scenario("conglomerate") if n_pois == 5 else scaled_scenario(n_pois, 30)
    xi = sc.xi0()
    ctrls = [NMPC(compile_stage=False, **c) for c in settings]
    for c in ctrls:
        c.reset(sc)
    if swap is not None:
        swap(ctrls)
    out = []
    for i in range(steps):
        obs = Observation(float(seg.t_s[i]), seg.state[i], seg.distances_m[i], xi)
        out.append([c.act(obs) for c in ctrls])
        assert not any(c.info.fallback for c in ctrls)
    return ctrls, np.array(out)


@pytest.mark.slow
@pytest.mark.parametrize("n_pois", [5, 10])
def test_auto_flies_the_full_qp_with_few_pois(n_pois):
    """With at most 10 POIs the default (qp_heats = "auto") builds the full QP's solver, and its
    inputs on recorded states equal those of qp_heats = 0 (every heat) to 1e-12."""
    ctrls, u = _recorded_inputs(n_pois, [{}, {"qp_heats": 0}], 6)
    assert all(type(c.backend) is DirectRTISolver for c in ctrls)
    assert np.max(np.abs(u[:, 0] - u[:, 1])) <= 1e-12


@pytest.mark.slow
def test_reduced_rti_with_every_heat_in_its_slots_is_the_full_rti():
    """HeatReducedRTI with K = n (no far heat: every heat through the slots, the adjoint and the
    plan's reassembly) gives the full RTI's inputs to 1e-12 on recorded states; with 16 POIs
    "auto" builds 10 slots."""
    ctrls, _ = _recorded_inputs(16, [{}], 1)
    assert isinstance(ctrls[0].backend, HeatReducedRTI) and ctrls[0].backend.K == 10

    def swap(ctrls):
        c, st = ctrls[1], ctrls[1].settings
        c.backend = HeatReducedRTI(
            c.ocp,
            c.ocp,
            False,
            None,
            st.qp_tol,
            st.max_iter,
            st.rti_eliminate_d,
            tol_comp=st.qp_tol_comp,
            heat=c.params.heat,
            embed_x0=st.qp_x0 == "embedded",  # the same QP form as the full RTI it is compared with
        )

    ctrls, u = _recorded_inputs(8, [{"qp_heats": 0}, {"qp_heats": 0}], 6, swap)
    assert isinstance(ctrls[1].backend, HeatReducedRTI) and ctrls[1].backend.K == 8
    assert np.max(np.abs(u[:, 0] - u[:, 1])) <= 1e-12
