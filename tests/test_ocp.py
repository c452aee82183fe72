"""The OCP description's named layouts and parts (sandbox/model/ocp.py, sandbox/model/layout.py,
sandbox/control/ocp.py): round trips, the soft bounds' groups and violations, the scale, and
that model/ stands without control/."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from sandbox.control.nmpc import NMPCSettings
from sandbox.control.ocp import nmpc_ocp
from sandbox.model.heat import POIGains
from sandbox.model.layout import S, StageParamLayout, ZetaLayout, poi_vector
from sandbox.model.ocp import DecisionLayout, SoftBounds, objective_scale
from sandbox.scenario import load_scenario


def seeded_gains(rng, n):
    return POIGains(
        xy_m=rng.uniform(0, 10, (n, 2)),
        k_inc=rng.uniform(0.1, 1, n),
        k_dec=rng.uniform(0.1, 1, n),
        k_sigma=rng.uniform(0.1, 1, n),
        l_max_m=rng.uniform(0.5, 2, n),
    )


@pytest.mark.parametrize("n", [0, 1, 5, 17])
def test_stage_parameters_round_trip_in_numpy_and_casadi(n):
    rng = np.random.default_rng(n)
    g = seeded_gains(rng, n)
    lay = StageParamLayout(n)
    q = lay.pack(g, 0.7)
    assert q.shape == (lay.size,) == (6 * n + 1,) and q[lay.psi_ray] == 0.7
    for got in (lay.unpack(q), [np.asarray(ca.DM(v)) for v in lay.unpack(ca.DM(q))]):
        xy, k_inc, k_dec, k_sigma, l_max, psi = got
        assert np.array_equal(np.asarray(xy).reshape(n, 2), g.xy_m)
        for a, b in ((k_inc, g.k_inc), (k_dec, g.k_dec), (k_sigma, g.k_sigma), (l_max, g.l_max_m)):
            assert np.array_equal(np.asarray(a).ravel(), b)
        assert np.asarray(psi).item() == 0.7


def test_poi_vector_is_the_layout_of_the_scenario():
    sc = load_scenario("distributed")
    g = sc.poi_gains()
    p = poi_vector(sc)
    lay = StageParamLayout(g.n)
    assert np.array_equal(p, lay.pack_poi(g)) and np.array_equal(p[lay.block("x")], g.xy_m[:, 0])
    assert np.array_equal(p[lay.block("l_max")], g.l_max_m)
    with pytest.raises(ValueError, match="expects 3"):
        StageParamLayout(3).pack_poi(g)


def test_decision_layout_round_trip_and_symbol_order():
    lay = DecisionLayout(nz=5, nu=2, n_soft=3, N=4)
    rng = np.random.default_rng(1)
    Z, U, Sl = rng.normal(size=(5, 5)), rng.normal(size=(2, 4)), rng.normal(size=(3, 4))
    w = lay.pack(Z, U, Sl)
    assert w.size == lay.size and all(np.array_equal(a, b) for a, b in zip(lay.unpack(w), (Z, U, Sl), strict=True))
    ws, Zs, Us, Ss = lay.symbols()
    f = ca.Function("f", [ws], [Zs, Us, Ss])
    assert all(np.array_equal(np.asarray(a), b) for a, b in zip(f(w), (Z, U, Sl), strict=True))


def test_soft_bounds_groups_and_violations():
    sb = SoftBounds(
        index=np.array([0, 1, 2]),
        lower=np.array([0.0, -np.inf, 1.0]),
        upper=np.array([1.0, 2.0, np.inf]),
        weight=np.ones(3),
        group=("a", "b", "a"),
    )
    assert sb.group_ids(True).tolist() == [0, 1, 0] and sb.group_ids(False).tolist() == [0, 1, 2]
    Z = np.array([[9.0, -0.5, 1.5], [9.0, 3.0, 0.0], [9.0, 0.0, 2.0]])  # node 0 is never counted
    assert np.allclose(sb.violations(Z), [[0.5, 0.5], [1.0, 0.0], [1.0, 0.0]])


def test_objective_scale():
    assert objective_scale(1.5, 0.05, 1e-3, "per-node") == pytest.approx(1 / 75000)
    assert objective_scale(1.5, 0.05, 1e-3, "per-ms") == pytest.approx(1 / 1500)


def test_nmpc_ocp_follows_the_settings():
    sc = load_scenario("conglomerate")
    p = sc.params
    lay = ZetaLayout(len(p.sensors.angles_rad), len(sc.pois))
    base = nmpc_ocp(p, lay, NMPCSettings())
    assert base.constraints.soft.group[:6] == ("position",) * 3 + ("velocity",) * 3
    assert np.all(np.isinf(base.constraints.z_lo[[S.X, S.VX]]))  # soft, so no hard box
    ocp = nmpc_ocp(
        p, lay, NMPCSettings(soft_iota=("Z",), d_backoff_m=0.1, xy_pull=True, ray_yaw="state", obstacles="paper-rays")
    )
    soft = ocp.constraints.soft
    assert soft.index[0] == S.Z and ocp.constraints.z_lo[S.X] == p.bounds.state_lower()[S.X]
    d = soft.index == lay.d.start
    assert soft.lower[d][0] == pytest.approx(p.bounds.d_min_m + 0.1)
    assert ocp.cost.q[S.X] > 0 and base.cost.q[S.X] == 0 and ocp.model.rays is None and base.model.rays is not None
    # the default keeps off obstacles with the map's half-spaces, not the ray bounds
    assert not np.isin(base.constraints.soft.index, np.arange(lay.d.start, lay.d.stop)).any()
    assert base.constraints.halfspaces.n_rows == NMPCSettings().obstacle_rows and ocp.constraints.halfspaces is None
    assert base.constraints.n_slack == len(base.constraints.soft) + NMPCSettings().obstacle_rows


def test_plan_cost_counts_the_half_space_slacks():
    sc = load_scenario("obstacle")
    p = sc.params
    lay = ZetaLayout(len(p.sensors.angles_rad), len(sc.pois))
    ocp = nmpc_ocp(p, lay, NMPCSettings())
    N, c = ocp.N, ocp.constraints
    Z, U = np.zeros((ocp.nz, N + 1)), np.zeros((ocp.nu, N))
    S0 = np.zeros((c.n_slack, N))
    S1 = S0.copy()
    S1[len(c.soft), 3] = 0.1  # 0.1 m into one half-space at node 4
    extra = ocp.plan_cost(Z, U, S1) - ocp.plan_cost(Z, U, S0)
    assert extra == pytest.approx(ocp.cost.stage_factor * c.halfspaces.weight * 0.1)
    rows = c.halfspaces.empty(N)
    rows[3, 0] = [1.0, 0.0, 0.1]  # x >= 0.1 at node 4, the plan at x = 0
    np.testing.assert_allclose(c.violations(Z, rows)[len(c.soft) :], S1[len(c.soft) :])


def test_model_package_does_not_import_control():
    code = (
        "import sys, sandbox.model.kinematic, sandbox.model.ocp, sandbox.model.layout; "
        "print(sorted(m for m in sys.modules if m.startswith('sandbox.control')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_ocp_refuses_parts_that_do_not_fit():
    sc = load_scenario("conglomerate")
    p = sc.params
    ocp = nmpc_ocp(p, ZetaLayout(len(p.sensors.angles_rad), len(sc.pois)), NMPCSettings())
    with pytest.raises(ValueError, match=r"cost\.r has 3 entries, the model needs 4"):
        dataclasses.replace(ocp, cost=dataclasses.replace(ocp.cost, r=ocp.cost.r[:3]))
    soft = ocp.constraints.soft
    swapped = dataclasses.replace(soft, lower=soft.upper, upper=soft.lower)
    with pytest.raises(ValueError, match="soft lower bound above the upper one"):
        dataclasses.replace(ocp, constraints=dataclasses.replace(ocp.constraints, soft=swapped))
    with pytest.raises(ValueError, match=r"soft\.index must lie in"):
        dataclasses.replace(
            ocp,
            constraints=dataclasses.replace(ocp.constraints, soft=dataclasses.replace(soft, index=soft.index + 100)),
        )


def _stage_inputs(rng, lay: ZetaLayout, plo, drone_hover_n: float):
    """A seeded state near flight (position in a 10 m map, small angles and rates, rays 0.3-3 m,
    heats 0-1), an input near hover and q of seeded POIs (travel gains where the layout has them)."""
    iota = np.zeros(12)
    iota[[S.X, S.Y]] = rng.uniform(0, 10, 2)
    iota[S.Z] = rng.uniform(0.5, 2)
    iota[3:] = rng.normal(0, 0.3, 9)
    z = lay.pack(iota, rng.uniform(0.3, 3, lay.n_d), rng.uniform(0, 1, lay.n_xi))
    u = np.array([drone_hover_n, 0, 0, 0]) + rng.normal(0, [1, 0.02, 0.02, 0.005])
    n = lay.n_xi  # gains around the scenarios' (K_inc 1, K_dec 3, K_sigma 1, l_max 10 m)
    g = POIGains(
        rng.uniform(0, 10, (n, 2)),
        rng.uniform(0.5, 2, n),
        rng.uniform(1, 5, n),
        rng.uniform(0.5, 2, n),
        rng.uniform(5, 15, n),
    )
    psi = rng.uniform(-np.pi, np.pi)
    q = (
        plo.pack(g, psi, rng.uniform(0, 0.2, lay.n_xi), iota[[S.X, S.Y]])  # directions taken at the state
        if hasattr(plo, "travel") and plo.cost_to_go
        else plo.pack(g, psi)
    )
    return z, u, q


@pytest.mark.parametrize("n", [5, 50])
@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"cost_to_go": "none"},
        {"ray_yaw": "state"},
        {"rk4_substeps": 2, "heat_far": "paper"},
        {"known_acceleration": True, "cost_to_go": "none"},
        {"known_acceleration": True},
    ],
    ids=["default", "no-cost-to-go", "rays-in-state", "substeps-paper-far", "known-accel", "known-accel-cost-to-go"],
)
def test_mapped_heats_linearise_like_the_expanded_ones(n, changes):
    """heat_form "mapped" (one POI's heat law mapped over the POIs, the linearisation from F's
    structure) gives the expanded form's F and its RTI linearisation (c, A, B) to 1e-12."""
    from sandbox.control.nmpc_solvers import RTIBase
    from sandbox.model.quadrotor import QuadrotorModel

    p = load_scenario("conglomerate").params
    lay = ZetaLayout(len(p.sensors.angles_rad), n)
    st = NMPCSettings(**changes)
    ocps = {form: nmpc_ocp(p, lay, st, heat_form=form) for form in ("expanded", "mapped")}
    assert ocps["expanded"].model.linearisation is None and ocps["mapped"].model.linearisation is not None
    lins = {form: RTIBase(o, compile_stage=False).stage_linearisation(f"lin_{form}") for form, o in ocps.items()}
    hover = float(QuadrotorModel(p.drone).hover_input()[0])
    rng = np.random.default_rng(n)
    for _ in range(5):
        plo = ocps["expanded"].model.params
        z, u, q = _stage_inputs(rng, lay, plo, hover)
        if st.known_acceleration:  # a force estimate the model adds (m/s^2): both forms take it
            q[plo.accel] = rng.normal(0.0, 0.5, 3)
            q0 = q.copy()
            q0[plo.accel] = 0.0
            dt = p.mpc.dt_s
            for o in ocps.values():  # a constant acceleration a adds a dt to the velocities
                dv = np.asarray(o.model.F(z, u, q) - o.model.F(z, u, q0)).ravel()[[S.VX, S.VY, S.VZ]]
                np.testing.assert_allclose(dv, q[plo.accel] * dt, atol=1e-9)
        f_e, f_m = (np.asarray(o.model.F(z, u, q)) for o in ocps.values())
        assert np.max(np.abs(f_e - f_m)) <= 1e-12 * max(1.0, np.max(np.abs(f_e)))
        for name, a, b in zip("cAB", lins["expanded"](z, u, q), lins["mapped"](z, u, q), strict=True):
            a, b = np.asarray(a), np.asarray(b)
            assert a.shape == b.shape
            assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(a))), name
        # the heats really are driven: their rows of A have entries in x, y (else the test is empty)
        # and agree on their own scale (the entries are small: dt times the heat law's gradient)
        A_e, A_m = (np.asarray(lin(z, u, q)[1])[-n:, [S.X, S.Y]] for lin in lins.values())
        assert np.max(np.abs(A_e)) > 1e-4
        assert np.max(np.abs(A_e - A_m)) <= 1e-12 * np.max(np.abs(A_e))


def test_heat_form_auto_and_unknown_values():
    from sandbox.control.ocp import HEAT_FORMS, MAPPED_FROM_POIS, heat_form_used

    assert heat_form_used("auto", MAPPED_FROM_POIS - 1) == "expanded"
    assert heat_form_used("auto", MAPPED_FROM_POIS) == "mapped"
    assert all(heat_form_used(f, 3) in ("expanded", "mapped") for f in HEAT_FORMS)
    p = load_scenario("conglomerate").params
    with pytest.raises(ValueError, match=r"heat_form must be one of \('auto', 'expanded', 'mapped'\), got 'mapd'"):
        nmpc_ocp(p, ZetaLayout(len(p.sensors.angles_rad), 3), NMPCSettings(), heat_form="mapd")


@pytest.mark.parametrize("form", ["expanded", "mapped"])
def test_the_travel_term_is_linear_in_the_state(form):
    """The cost-to-go's travel term a_i t . (vx, vy) (docs/nmpc.md "Cost-to-go"): one interval
    raises heat i by a_i t . (p_next - p), t = (p_from - v_i) / sqrt(|p_from - v_i|^2 + sigma_max^2)
    the smoothed distance's gradient at the measured position p_from (q's travel_from), whatever
    the node's own position; and it adds no curvature in the position and
    velocity, so that the RTI's Gauss-Newton QP takes it exactly (with the gradient at each node
    the QP lacked a 1/l lateral curvature and the plan flipped sides every period)."""
    p = load_scenario("conglomerate").params
    lay = ZetaLayout(len(p.sensors.angles_rad), 3)
    ocp = nmpc_ocp(p, lay, NMPCSettings(cost_to_go="geodesic"), heat_form=form)
    plo = ocp.model.params
    rng = np.random.default_rng(7)
    z, u, _ = _stage_inputs(rng, lay, plo, p.drone.hover_thrust_n)
    z[[S.VX, S.VY]] = [0.6, -0.4]
    g = POIGains(
        np.array([[2.0, 2.0], [8.0, 3.0], [5.0, 8.0]]), np.ones(3), np.full(3, 3.0), np.ones(3), np.full(3, 10.0)
    )
    a = np.array([0.0, 0.3, 0.1])
    p_from = np.array([4.0, 5.0])
    q_on, q_off = plo.pack(g, 0.2, a, p_from), plo.pack(g, 0.2)
    nxt_on, nxt_off = (np.asarray(ocp.model.F(z, u, q)).ravel() for q in (q_on, q_off))
    d = p_from - g.xy_m
    t = d / np.sqrt((d**2).sum(axis=1) + p.heat.sigma_max_m**2)[:, None]
    step = nxt_on[[S.X, S.Y]] - z[[S.X, S.Y]]
    rise = nxt_on[lay.xi] - nxt_off[lay.xi]
    # to the heat law's feedback of the raised heat within the interval (K_dec + xi): 0.1-0.2 %
    np.testing.assert_allclose(rise, a * (t @ step), rtol=1e-2, atol=1e-12)
    assert abs(rise[1]) > 1e-3  # the case is not trivial: the term moved the heat
    # no curvature in (x, y, vx, vy): the Hessian of each heat is the heat law's alone
    zs = ca.SX.sym("z", lay.size)
    idx = [int(S.X), int(S.Y), int(S.VX), int(S.VY)]
    hess = []
    for q in (q_on, q_off):
        xi_next = ocp.model.F(zs, u, q)[lay.xi.start + 1]
        H = ca.Function("H", [zs], [ca.hessian(xi_next, zs)[0]])
        hess.append(np.asarray(H(z))[np.ix_(idx, idx)])
    # the travel term's own share: the heat law's feedback only, against the curvature a_i dt / l
    # (l the smoothed distance at the node) a gradient taken at each node would have added
    l_node = math.hypot(*(z[[S.X, S.Y]] - g.xy_m[1]), p.heat.sigma_max_m)
    assert np.abs(hess[0] - hess[1]).max() < 0.01 * a[1] * ocp.model.dt_s / l_node


@pytest.mark.parametrize("form", ["expanded", "mapped"])
def test_the_predicted_heat_of_a_cold_poi_stays_at_or_above_zero(form):
    """heat_cold "fading" (default): the predictor's cooling of POI i is the printed (7) times
    xi_i / (xi_i + HEAT_COLD_SCALE xi_max). A POI at 0 with the drone above it keeps a predicted
    heat >= 0 over a horizon (the printed law drives it below 0, where the heats' soft bound, an
    exact penalty, charged the plan), and a warm one is cooled as printed to within that factor."""
    from sandbox.control.ocp import HEAT_COLD_SCALE

    p = load_scenario("conglomerate").params
    lay = ZetaLayout(len(p.sensors.angles_rad), 2)
    g = POIGains(np.array([[3.0, 3.0], [3.2, 3.0]]), np.ones(2), np.full(2, 3.0), np.ones(2), np.full(2, 10.0))
    z = lay.pack(np.zeros(12), np.full(lay.n_d, 5.0), np.array([0.0, 0.5]))
    z[[S.X, S.Y, S.Z]] = [3.0, 3.0, 1.5]
    u = np.array([p.drone.hover_thrust_n, 0, 0, 0])
    out = {}
    for cold in ("fading", "paper"):
        ocp = nmpc_ocp(p, lay, NMPCSettings(heat_cold=cold, cost_to_go="none"), heat_form=form)
        q = ocp.model.params.pack(g, 0.0)
        x = z.copy()
        for _ in range(ocp.model.N):
            x = np.asarray(ocp.model.F(x, u, q)).ravel()
        out[cold] = x[lay.xi]
    assert out["paper"][0] < -0.05  # the printed law cools a POI at 0 further
    assert 0.0 <= out["fading"][0] < 0.01
    # the warm POI: cooled by the printed law to within the fading factor at its final heat
    drop_paper, drop_fading = 0.5 - out["paper"][1], 0.5 - out["fading"][1]
    assert drop_paper > 0.05
    assert drop_fading == pytest.approx(drop_paper, rel=2 * HEAT_COLD_SCALE / max(out["fading"][1], HEAT_COLD_SCALE))


@pytest.mark.slow
def test_the_rti_follows_ipopt_with_the_travel_term_grown():
    """The one-step RTI against IPOPT with the cost-to-go's travel term at most of its size, on
    states of IPOPT's own flight: from the recorded state of `distributed` at 20 s (where the
    target's gain is at its cap and the plan turns the drone round at the rate bounds), the
    states are IPOPT's predicted node 1 of each solve, so the closed loop has no gap between the
    plan and the next state. The first thrusts agree to the bound of tests/test_nmpc_solvers.py
    (0.1 N) once the gains have grown past 60 % of their target (the committed recorded states
    come from flights without the cost-to-go, 1.7 rad/s in rate from its plan: docs/safety.md
    "The remedy as the default")."""
    from sandbox.bench import load_states
    from sandbox.control.base import Observation
    from sandbox.control.nmpc import NMPC

    seg = next(s for s in load_states() if s.name == "distributed_1")
    sc = load_scenario(seg.scenario)
    ipopt, rti = NMPC(solver="ipopt"), NMPC()
    ipopt.reset(sc)
    rti.reset(sc)
    obs, lay = seg.observations(1)[0], ipopt.layout
    steps, share, d_thrust = 40, [], []
    for _ in range(steps):
        u_ref = ipopt.act(obs)
        u = rti.act(obs)
        assert not ipopt.info.fallback and not rti.info.fallback
        zeta0 = np.concatenate([obs.state, obs.distances_m, obs.heat])
        target = rti.travel_gains(zeta0)
        j = int(np.argmax(target))
        share.append(rti._travel[j] / target[j])
        d_thrust.append(abs(u[0] - u_ref[0]))
        z = ipopt.predicted()["zeta"][1]
        obs = Observation(obs.t_s + ipopt.dt, z[lay.iota], z[lay.d], np.maximum(z[lay.xi], 0.0))
    late = np.asarray(share) > 0.6
    assert late.sum() >= 10, f"the travel gains reached only {max(share):.0%} of their target"
    assert max(np.asarray(d_thrust)[late]) <= 0.1, f"first thrusts differ by {max(np.asarray(d_thrust)[late]):.3g} N"


def test_the_travel_gains_grow_from_zero_after_the_plan_is_forgotten():
    """NMPC._update_travel: at a reset, and after a supervisor's drop_warm_start, the filtered
    travel gains start from 0 and approach the target's at the rate control period / horizon (a
    start is a step in q as a target switch is; docs/nmpc.md "Starts")."""
    from sandbox.bench import load_states
    from sandbox.control.nmpc import NMPC

    seg = next(s for s in load_states() if s.name == "distributed_1")
    ctrl = NMPC()
    ctrl.reset(load_scenario(seg.scenario))
    lay = ctrl.ocp.model.params
    alpha = ctrl.params.sim.control_period_s / ctrl.params.mpc.horizon_s
    obs = seg.observations(3)

    def gains_after(o):
        ctrl.act(o)
        zeta0 = np.concatenate([o.state, o.distances_m, o.heat])
        return ctrl.stage_params(zeta0)[lay.travel], ctrl.travel_gains(zeta0)

    a1, target1 = gains_after(obs[0])
    assert target1.max() > 0 and np.allclose(a1, alpha * target1)
    a2, target2 = gains_after(obs[1])
    assert np.allclose(a2, a1 + alpha * (target2 - a1))
    ctrl.drop_warm_start()
    a3, target3 = gains_after(obs[2])
    assert np.allclose(a3, alpha * target3)
