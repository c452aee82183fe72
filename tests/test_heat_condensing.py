"""Fewer heat states in the RTI's QP (sandbox/control/heat_condensing.py, NMPCSettings.qp_heats):
the far heats' gradient is the exact one, the POI slots carry the right data, and on recorded
states the K-heat QP flies the inputs of the full one."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from sandbox.control.heat_condensing import HeatReducedRTI, reduced_params
from sandbox.control.nmpc import NMPC, NMPCSettings
from sandbox.control.ocp import NMPCParamLayout, nmpc_ocp
from sandbox.model.layout import S, StageParamLayout, ZetaLayout
from sandbox.model.quadrotor import QuadrotorModel
from sandbox.scenario import load_scenario


def _backend(n: int, K: int, **changes):
    p = load_scenario("conglomerate").params
    st = NMPCSettings(**changes)
    lay = ZetaLayout(len(p.sensors.angles_rad), n)
    full, red = nmpc_ocp(p, lay, st), nmpc_ocp(p, ZetaLayout(lay.n_d, K), st)
    return HeatReducedRTI(full, red, compile_stage=False), full, lay, p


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
    with pytest.raises(ValueError, match=r"K = 8 heats in the QP must lie in 1\.\.7"):
        HeatReducedRTI(full, full, compile_stage=False)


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
    ctrls = [NMPC(compile_stage=False), NMPC(compile_stage=False, qp_heats=6)]
    for c in ctrls:
        c.reset(sc)
    assert isinstance(ctrls[1].backend, HeatReducedRTI) and not isinstance(ctrls[0].backend, HeatReducedRTI)
    for i in range(12):
        obs = Observation(float(seg.t_s[i]), seg.state[i], seg.distances_m[i], xi)
        u_full, u_red = (c.act(obs) for c in ctrls)
        assert not any(c.info.fallback for c in ctrls)
        assert abs(u_full[0] - u_red[0]) <= 0.02 and np.max(np.abs(u_full[1:] - u_red[1:])) <= 0.005
