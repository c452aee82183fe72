"""The OCP description's named layouts and parts (sandbox/model/ocp.py, sandbox/model/layout.py,
sandbox/control/ocp.py): round trips, the soft bounds' groups and violations, the scale, and
that model/ stands without control/."""

from __future__ import annotations

import dataclasses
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
        plo.pack(g, psi, rng.uniform(0, 0.2, lay.n_xi))
        if hasattr(plo, "travel") and plo.cost_to_go
        else plo.pack(g, psi)
    )
    return z, u, q


@pytest.mark.parametrize("n", [5, 50])
@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"cost_to_go": "geodesic"},
        {"ray_yaw": "state"},
        {"rk4_substeps": 2, "heat_far": "paper"},
        {"known_acceleration": True},
        {"known_acceleration": True, "cost_to_go": "geodesic"},
    ],
    ids=["default", "cost-to-go", "rays-in-state", "substeps-paper-far", "known-accel", "known-accel-cost-to-go"],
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
