"""The NMPC's solver configurations (sandbox/control/nmpc_solvers.py, docs/speed.md): every one
solves on states recorded from the five scenarios and agrees with the IPOPT reference.

No timing is asserted here: speed is what `recon bench` prints.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sandbox.bench import CONFIGS, REFERENCE, load_states, measure_config
from sandbox.control.hpipm_solver import TESTED_CASADI, DirectRTISolver
from sandbox.control.hpipm_solver import available as direct_hpipm_available
from sandbox.control.ipopt_backend import IpoptBackend, IpoptOptions
from sandbox.control.nmpc import NMPC, SOLVERS
from sandbox.control.nmpc_solvers import RTISolver, compiled_function, compiler_available
from sandbox.control.solve import SolveStatus
from sandbox.model.layout import TAU, S, U
from sandbox.scenario import load_scenario

#: The direct HPIPM binding runs only on the CasADi versions it was tested against; elsewhere the
#: NMPC falls back to rti-hpipm (test_default_is_the_direct_hpipm_rti checks that), and the tests
#: of the binding itself are skipped with this reason instead of failing.
needs_direct_hpipm = pytest.mark.skipif(
    not direct_hpipm_available(),
    reason=f"direct HPIPM binding tested on CasADi {', '.join(TESTED_CASADI)} only; the NMPC uses rti-hpipm here",
)

#: states per recorded window in these tests (the first is a cold start)
STEPS = 4
#: agreement with IPOPT on the recorded states, per input component: the largest first-input
#: difference of the thrust (N; hover ~12.6 N) and of the torques (N m; IPOPT's are below
#: 0.03 N m on these states), and the largest relative difference of the OCP's cost.
#: An RTI step is one SQP iteration from the shifted plan, so its plan lags IPOPT's converged one
#: a little; the measured figures are in docs/speed.md.
TOL_THRUST_N = {"sqp2-hpipm": 0.5}
TOL_THRUST_N_DEFAULT = 0.1
TOL_TORQUE_NM = 0.01
TOL_COST = 0.02
#: configurations whose first torques are not held to TOL_TORQUE_NM against IPOPT: one full SQP
#: step a period (RTI) differs from IPOPT by up to 0.19 N m on the conglomerate and obstacle
#: windows, where the undamped SQP iteration does not converge but cycles (docs/speed.md
#: "Agreement per component"); what holds instead is test_damped_sqp_converges_to_ipopt
TORQUE_GAP = (
    "rti-hpipm",
    "rti-hpipm-plain",
    "rti-hpipm-direct",
    "rti-hpipm-x0box",
    "rti-hpipm-vm",
    "sqp2-hpipm",
    "rti-qp-heats-10",
    "rti-full-qp",
)

FAST = ("rti-hpipm", "rti-hpipm-plain", "rti-hpipm-direct", "ipopt-per-ms")
#: rti-osqp and rti-qrqp are bench-only: they fail on this QP (docs/speed.md)
BENCH_ONLY = ("rti-osqp", "rti-qrqp")
SLOW = tuple(c for c in CONFIGS if c not in FAST + BENCH_ONLY and c != REFERENCE)


@pytest.fixture(scope="module")
def segments():
    return load_states()[::3]  # every third window: each scenario appears, the test stays short


@pytest.fixture(scope="module")
def reference(segments, tmp_path_factory):
    changes, description = CONFIGS[REFERENCE]
    return measure_config(REFERENCE, changes, description, segments, STEPS, None)


_RESULTS: dict = {}


def measured(label, segments):
    if label not in _RESULTS:
        changes, description = CONFIGS[label]
        _RESULTS[label] = measure_config(label, changes, description, segments, STEPS, None)
    return _RESULTS[label]


def check_agreement(label, segments, reference):
    res = measured(label, segments)
    assert res.error is None
    assert res.failures == 0, f"{label}: {res.failures} fallbacks on recorded states"
    du = np.abs(np.asarray(res.u0) - np.asarray(reference.u0))
    tol = TOL_THRUST_N.get(label, TOL_THRUST_N_DEFAULT)
    assert du[:, U.FZ].max() <= tol, f"{label}: first thrusts differ by {du[:, U.FZ].max():.3g} N"
    a, b = np.asarray(res.objective), np.asarray(reference.objective)
    rel = np.abs(a - b) / np.abs(b)
    assert np.all(np.isfinite(a)) and rel.max() <= TOL_COST, f"{label}: cost differs by {rel.max():.2%}"


def check_torques(label, segments, reference, tol=TOL_TORQUE_NM):
    du = np.abs(np.asarray(measured(label, segments).u0) - np.asarray(reference.u0))[:, TAU]
    assert du.max() <= tol, f"{label}: first torques differ by {du.max():.3g} N m (bound {tol:g})"


def torque_cases(labels):
    return [c for c in labels if c not in TORQUE_GAP]


def test_every_solver_is_a_bench_config():
    used = {CONFIGS[c][0].get("solver", "rti-hpipm") for c in CONFIGS}
    assert used == set(SOLVERS)


def test_reference_solves_every_recorded_state(reference):
    assert reference.failures == 0 and len(reference.u0) > 0


@pytest.mark.parametrize("label", FAST)
def test_config_agrees_with_ipopt(label, segments, reference):
    check_agreement(label, segments, reference)


@pytest.mark.parametrize("label", torque_cases(FAST))
def test_config_first_torques_agree_with_ipopt(label, segments, reference):
    check_torques(label, segments, reference)


@pytest.mark.slow
@pytest.mark.parametrize("label", SLOW)
def test_slow_config_agrees_with_ipopt(label, segments, reference):
    check_agreement(label, segments, reference)


@pytest.mark.parametrize("other", ["rti-hpipm", "rti-hpipm-plain"])
def test_default_rti_torques_agree_with_the_conic_rti(other, segments):
    """The default's first torques are not IPOPT's (the one-iteration RTI differs by up to
    0.19 N m, more than IPOPT's torques themselves: docs/speed.md), so they are cross-checked
    against the same RTI solved through CasADi's conic interface on the same OCP, per component:
    a sign, a scale or a row wrong in the direct HPIPM path shows here (its torques reach
    0.15 N m on these states; the two paths differ by at most 2e-3 N m, measured)."""
    direct = np.asarray(measured("rti-hpipm-direct", segments).u0)[:, TAU]
    conic = np.asarray(measured(other, segments).u0)[:, TAU]
    du = np.abs(direct - conic).max(axis=0)
    assert np.all(du <= TOL_TORQUE_NM), f"rti-hpipm-direct vs {other}: first torques differ by {du} N m"


# (the slow configurations are all real-time iterations, in TORQUE_GAP: no torque test against IPOPT)
assert not torque_cases(SLOW), "a slow non-RTI configuration needs its torque test back"


def test_rti_plan_obeys_its_linearised_model_and_bounds():
    sc = load_scenario("conglomerate")
    seg = load_states()[0]
    ctrl = NMPC()
    ctrl.reset(sc)
    for obs in seg.observations(3):
        ctrl.act(obs)
    plan = ctrl.predicted()
    Z, U = plan["zeta"].T, plan["u"].T
    lo, hi = sc.params.u_lower(), sc.params.u_upper()
    assert np.all(U >= lo[:, None] - 1e-6) and np.all(U <= hi[:, None] + 1e-6)
    # one RTI step from a good guess: the plan's defects against the nonlinear RK4 model are small
    q = ctrl.stage_params(Z[:, 0])
    defects = [np.abs(np.asarray(ctrl.F(Z[:, k], U[:, k], q)).ravel() - Z[:, k + 1]).max() for k in range(ctrl.N)]
    assert max(defects) < 0.05
    # the eliminated ray distances are rebuilt exactly from the position (frozen ray heading) at
    # every node: d_k = d_0 - [cos, sin](alpha + psi_0) . (p_k - p_0), written out here
    lay = ctrl.layout
    assert np.allclose(Z[lay.d, 0], seg.distances_m[2])
    h = np.asarray(sc.params.sensors.angles_rad)[:, None] + Z[S.PSI, 0]
    d_want = Z[lay.d, :1] - np.cos(h) * (Z[S.X] - Z[S.X, 0]) - np.sin(h) * (Z[S.Y] - Z[S.Y, 0])
    assert np.abs(Z[lay.d] - d_want).max() < 1e-9
    # and the nonlinear model moves d as it moves the position: the d-defect of every interval is
    # the position defect seen along each ray
    for k in range(ctrl.N):
        zn = np.asarray(ctrl.F(Z[:, k], U[:, k], q)).ravel()
        dp = Z[[S.X, S.Y], k + 1] - zn[[S.X, S.Y]]
        assert np.allclose(Z[lay.d, k + 1] - zn[lay.d], -(np.cos(h[:, 0]) * dp[0] + np.sin(h[:, 0]) * dp[1]), atol=1e-9)


def test_rti_failure_uses_the_fallback_path():
    sc = load_scenario("conglomerate")
    seg = load_states()[0]
    ctrl = NMPC(max_iter=0)  # zero QP iterations: HPIPM reports failure
    ctrl.reset(sc)
    u = ctrl.act(seg.observations(1)[0])
    assert ctrl.info.fallback and ctrl.n_failures == 1 and np.all(np.isfinite(u))
    assert ctrl.info.extra["u_source"] == "hover"


def test_unknown_solver_says_what_is_valid():
    sc = load_scenario("conglomerate")
    with pytest.raises(ValueError, match="rti-hpipm"):
        NMPC(solver="acados").reset(sc)


def test_compiled_function_is_cached(tmp_path):
    import casadi as ca

    x = ca.SX.sym("x", 3)
    f = ca.Function("bench_test_fn", [x], [ca.sin(x) * 2])
    _g1, cached1 = compiled_function(f, tmp_path)
    g2, cached2 = compiled_function(f, tmp_path)
    assert (cached1, cached2) == (False, True)
    assert np.allclose(np.asarray(g2([1.0, 2.0, 3.0])).ravel(), 2 * np.sin([1.0, 2.0, 3.0]))
    assert len(list(tmp_path.glob("*.so"))) == 1


@needs_direct_hpipm
def test_compiled_glue_gives_the_same_steps_as_the_per_stage_calls():
    """The C glue (the whole QP, the guess, the solve and the solution in one call,
    hpipm_solver.OneCallSolve) hands HPIPM the same QP as one ctypes call per stage: bit-identical
    inputs on an obstacle window (rays and half-space rows) and a conglomerate window."""
    for seg in (load_states()[0], load_states()[6]):
        us = []
        for glue in (True, False):
            ctrl = NMPC(solver="rti-hpipm-direct")
            ctrl.reset(load_scenario(seg.scenario))
            if not glue:
                ctrl.rti.hp.glue, ctrl.rti.hp._ux_ptrs = None, None
            us.append([ctrl.act(o) for o in seg.observations(5)])
            assert (ctrl.rti._one_call() is not None) == glue
        assert np.array_equal(np.array(us[0]), np.array(us[1])), seg.name


@pytest.mark.parametrize("damage", ["truncate", "random-bytes", "empty", "no-record", "same-size-flip"])
def test_corrupted_cache_entry_is_rebuilt(tmp_path, damage):
    """A damaged library in the compile cache (issue 11: a truncated .so killed every run with
    SIGBUS) is detected against the size and SHA-256 recorded at build time and rebuilt; the
    rebuilt function gives the original results and the entry verifies again."""
    import casadi as ca

    from sandbox.control.nmpc_solvers import compiled_library, verify_entry

    x = ca.SX.sym("x", 3)
    f = ca.Function("bench_test_corrupt", [x], [ca.cos(x) * x])
    lib, cached = compiled_library(f, tmp_path)
    assert not cached and verify_entry(lib)
    good = lib.read_bytes()
    rng = np.random.default_rng(11)
    record = lib.with_name(lib.name + ".sha256")
    if damage == "truncate":
        lib.write_bytes(good[: len(good) // 3])
    elif damage == "random-bytes":
        lib.write_bytes(rng.integers(0, 256, len(good), dtype=np.uint8).tobytes())
    elif damage == "empty":
        lib.write_bytes(b"")
    elif damage == "no-record":
        record.unlink()
    else:  # one byte changed, the size kept: only the checksum can tell
        bad = bytearray(good)
        bad[len(bad) // 2] ^= 0xFF
        lib.write_bytes(bytes(bad))
    assert not verify_entry(lib)
    lib2, cached2 = compiled_library(f, tmp_path)
    assert lib2 == lib and not cached2, "a damaged entry must be rebuilt, not loaded"
    assert verify_entry(lib) and lib.read_bytes() == good
    g = ca.external(f.name(), str(lib))
    v = np.array([0.3, -1.2, 2.5])
    assert np.array_equal(np.asarray(g(v)).ravel(), np.asarray(f(v)).ravel())
    assert compiled_library(f, tmp_path)[1], "the rebuilt entry is reused"
    assert not list(tmp_path.glob(".*.part")), "no temporary file left behind"


def test_cache_key_includes_flags_and_cpu(tmp_path):
    """-march=native libraries are keyed by the CPU too; other flags by the flags alone."""
    import casadi as ca

    from sandbox.control import nmpc_solvers

    x = ca.SX.sym("x", 2)
    f = ca.Function("bench_test_key", [x], [x * 2])
    a, _ = nmpc_solvers.compiled_library(f, tmp_path, ("-O2",))
    b, _ = nmpc_solvers.compiled_library(f, tmp_path, ("-O3", "-march=native"))
    assert a != b
    saved = nmpc_solvers._CPU
    try:
        nmpc_solvers._CPU = "another CPU"
        c, cached = nmpc_solvers.compiled_library(f, tmp_path, ("-O3", "-march=native"))
        d, _ = nmpc_solvers.compiled_library(f, tmp_path, ("-O2",))
    finally:
        nmpc_solvers._CPU = saved
    assert c != b and not cached and d == a


@pytest.mark.parametrize("solver", ["rti-hpipm", pytest.param("rti-hpipm-direct", marks=needs_direct_hpipm)])
def test_compile_off_gives_the_same_step(solver):
    sc = load_scenario("conglomerate")
    obs = load_states()[0].observations(2)
    us = []
    for compile_stage in (True, False):
        ctrl = NMPC(solver=solver, compile_stage=compile_stage)
        ctrl.reset(sc)
        us.append([ctrl.act(o) for o in obs])
        assert ctrl.rti.compiled == compile_stage and ctrl.solver_used == solver
    assert np.allclose(us[0], us[1], atol=1e-6)


def test_default_is_the_direct_hpipm_rti():
    from sandbox.control.hpipm_solver import DirectRTISolver, available

    ctrl = NMPC()
    ctrl.reset(load_scenario("conglomerate"))
    assert ctrl.settings.solver == "rti-hpipm-direct"
    assert isinstance(ctrl.backend, DirectRTISolver if available() else RTISolver) and ctrl.rti is ctrl.backend
    assert NMPC(solver="ipopt").rti is None


def test_untested_casadi_warns_and_names_the_fallback(monkeypatch):
    """On a CasADi the direct binding was not tested on, the library (not only the CLI) warns
    that the default drops to the slower rti-hpipm, and builds that one."""
    from sandbox.control import hpipm_solver

    monkeypatch.setattr(hpipm_solver, "available", lambda: False)
    ctrl = NMPC()
    with pytest.warns(RuntimeWarning, match=r"falls back to rti-hpipm.*casadi=="):
        ctrl.reset(load_scenario("conglomerate"))
    assert ctrl.solver_used == "rti-hpipm" and isinstance(ctrl.backend, RTISolver)


# ------------------------------------------------------------------------------------------------
# Each backend against the IPOPT reference on the same OCP description: the NLP's solution is a
# fixed point of an SQP step (Gauss-Newton or not), so one RTI step from IPOPT's converged plan
# must return it. One recorded state per scenario.
#: per component: thrust N, torques N m (measured at most 0.033 N and 0.0025 N m, docs/speed.md)
TOL_FIXED_POINT = (0.05, 0.005)
BACKENDS = {
    "rti-hpipm": lambda ocp, it=100: RTISolver(ocp, "hpipm", False, qp_iter_max=it),
    "rti-hpipm-per-bound": lambda ocp, it=100: RTISolver(
        ocp, "hpipm", False, qp_iter_max=it, shared_slacks=False, eliminate_d=False
    ),
    "rti-hpipm-direct": pytest.param(
        lambda ocp, it=100: DirectRTISolver(ocp, False, qp_iter_max=it), marks=needs_direct_hpipm
    ),
}


@pytest.fixture(scope="module")
def ipopt_references():
    """(ocp, zeta0, q, IPOPT's tight solution) on the third state of every other window."""
    out = []
    for seg in load_states()[::2]:
        ctrl = NMPC()
        ctrl.reset(load_scenario(seg.scenario))
        obs = seg.observations(3)[2]
        zeta0 = np.concatenate([obs.state, obs.distances_m, obs.heat])
        q = ctrl.stage_params(zeta0)
        ref = IpoptBackend(ctrl.ocp, IpoptOptions(tol=1e-10, max_iter=500)).solve(zeta0, q, ctrl._initial_guess(zeta0))
        assert ref.ok, ref.message
        out.append((seg.scenario, ctrl.ocp, zeta0, q, ref))
    return out


@pytest.mark.parametrize("make", BACKENDS.values(), ids=BACKENDS.keys())
def test_backend_keeps_ipopt_solution_of_the_same_ocp(make, ipopt_references):
    for name, ocp, zeta0, q, ref in ipopt_references:
        res = make(ocp).iterate(zeta0, q, ref.Z, ref.U, 1)
        assert res.status is SolveStatus.SOLVED and res.ok, f"{name}: {res.status} {res.message}"
        du = np.abs(res.U - ref.U)
        assert du[U.FZ].max() <= TOL_FIXED_POINT[0], f"{name}: thrust plan moved by {du[U.FZ].max():.3g} N"
        assert du[TAU].max() <= TOL_FIXED_POINT[1], f"{name}: torque plan moved by {du[TAU].max():.3g} N m"
        assert res.iterations > 0 and res.qp_s > 0 and res.message == "one SQP step"


#: damped SQP against IPOPT's tight solution: step length, iterations, and per component the
#: largest first-input difference (thrust N, torques N m; measured at most 0.011 N and 1.6e-4 N m,
#: 1.5e-6 N m on the two windows where the full step cycles, docs/speed.md) and the largest
#: defect of the plan against the nonlinear model (measured at most 4.3e-10)
DAMPED_SQP = (0.5, 100)
TOL_DAMPED = (0.02, 1e-3, 1e-9)


@pytest.mark.slow
@needs_direct_hpipm
def test_damped_sqp_converges_to_ipopt():
    """What the torque gap is (docs/speed.md): the RTI's QP is right, the undamped SQP iteration
    is what fails to converge on some states. From the RTI controller's own warm guess on the
    second state of every tested window, SQP steps damped to half length converge (the plan
    satisfies the nonlinear dynamics) to IPOPT's tight solution of the same OCP, torques
    included, on every window, those where the full step cycles among them."""
    alpha, iterations = DAMPED_SQP
    for seg in load_states()[::3]:
        ctrl = NMPC(solver="rti-hpipm-direct")
        ctrl.reset(load_scenario(seg.scenario))
        first, obs = seg.observations(2)
        ctrl.act(first)
        zeta0 = np.concatenate([obs.state, obs.distances_m, obs.heat])
        q, guess = ctrl.stage_params(zeta0), ctrl._initial_guess(zeta0)
        assert not guess.cold
        rows = ctrl.halfspace_rows(guess)
        ref = IpoptBackend(ctrl.ocp, IpoptOptions(tol=1e-10, max_iter=1000)).solve(zeta0, q, guess, rows)
        assert ref.ok, ref.message
        rti = DirectRTISolver(ctrl.ocp, True, qp_iter_max=200)
        Z, Uu = guess.Z.copy(), guess.U.copy()
        for _ in range(iterations):
            res = rti.iterate(zeta0, q, Z, Uu, 1, rows)
            assert res.ok, f"{seg.name}: {res.message}"
            Z, Uu = Z + alpha * (res.Z - Z), Uu + alpha * (res.U - Uu)
        ocp = ctrl.ocp
        defect = np.abs(np.asarray(ocp.model.F.map(ocp.N)(Z[:, :-1], Uu, q))[rti.keep] - Z[rti.keep, 1:]).max()
        assert defect <= TOL_DAMPED[2], f"{seg.name}: the damped SQP did not converge (defect {defect:.2g})"
        du = np.abs(Uu[:, 0] - ref.U[:, 0])
        assert du[U.FZ] <= TOL_DAMPED[0], f"{seg.name}: first thrust {du[U.FZ]:.3g} N from IPOPT's"
        assert du[TAU].max() <= TOL_DAMPED[1], f"{seg.name}: first torques {du[TAU].max():.3g} N m from IPOPT's"


@pytest.mark.parametrize("make", BACKENDS.values(), ids=BACKENDS.keys())
def test_backend_reports_failure_as_a_status(make, ipopt_references):
    _name, ocp, zeta0, q, ref = ipopt_references[0]
    res = make(ocp, it=0).iterate(zeta0, q, ref.Z, ref.U, 1)  # no QP iteration allowed
    assert not res.ok and res.status is SolveStatus.MAX_ITER and res.message == "hpipm failed: status 1"


def test_kinematic_ocp_shares_the_nmpc_description():
    from sandbox.model.kinematic import kinematic_ocp

    sc = load_scenario("conglomerate")
    # the kinematic planner keeps the paper's ray bounds and cost (no cost-to-go)
    ctrl = NMPC(obstacles="paper-rays", cost_to_go="none")
    ctrl.reset(sc)
    kin, lay = kinematic_ocp(sc)
    full = ctrl.ocp
    assert kin.model.params == full.model.params and kin.N == full.N and kin.model.dt_s == full.model.dt_s
    assert kin.cost.scale == full.cost.scale and kin.cost.stage_factor == full.cost.stage_factor
    soft_k, soft_f = kin.constraints.soft, full.constraints.soft
    d_full = soft_f.lower[np.isin(soft_f.index, np.arange(ctrl.layout.d.start, ctrl.layout.d.stop))]
    d_kin = soft_k.lower[np.isin(soft_k.index, np.arange(lay.d.start, lay.d.stop))]
    assert np.array_equal(d_full, d_kin)  # the same ray margin (d_min + backoff)
    assert soft_k.weight[0] == ctrl.settings.slack_weight_iota


def test_direct_hpipm_failure_uses_the_fallback_path():
    sc = load_scenario("conglomerate")
    ctrl = NMPC(solver="rti-hpipm-direct", max_iter=0)
    ctrl.reset(sc)
    u = ctrl.act(load_states()[0].observations(1)[0])
    assert ctrl.info.fallback and ctrl.n_failures == 1 and np.all(np.isfinite(u))


def test_kinematic_model_plans_with_the_rti():
    from sandbox.bench import _kinematic_latency, scaled_scenario

    seg = next(s for s in load_states() if s.scenario == "conglomerate")
    row = _kinematic_latency(scaled_scenario(5, 15), seg, 4, None)
    assert row["failures"] == 0 and row["nz"] == 3 + 4 + 5


def test_compiled_stage_function_called_directly_matches_casadi(tmp_path):
    import casadi as ca

    from sandbox.control.hpipm_solver import CFunction
    from sandbox.control.nmpc_solvers import compiled_library

    x, y = ca.SX.sym("x", 3, 2), ca.SX.sym("y", 2)
    f = ca.Function("bench_test_cfn", [x, y], [ca.sin(x) @ y, ca.densify(x * 3), ca.densify(ca.sum2(x).T)])
    lib, _ = compiled_library(f, tmp_path)
    g = CFunction(f, lib)
    xv, yv = np.arange(6.0).reshape(3, 2), np.array([0.5, -2.0])
    out = g(xv, yv)
    ref = f(xv, yv)
    for o, r in zip(out, ref, strict=True):
        assert o.shape == r.shape and np.allclose(o, np.asarray(r), rtol=0, atol=1e-14)


@needs_direct_hpipm
def test_direct_hpipm_fast_paths_match_hpipm_getters():
    """The default solver calls its compiled linearisation through ctypes and reads/writes the
    primal solution through numpy views on HPIPM's memory; both agree with the slow paths."""
    ctrl = NMPC(solver="rti-hpipm-direct")
    ctrl.reset(load_scenario("conglomerate"))
    for o in load_states()[0].observations(3):
        ctrl.act(o)
    rti = ctrl.rti
    assert rti._lin_c is not None and rti.hp._ux is not None and rti.hp.glue is not None
    X, U = rti.hp.solution()  # the compiled glue
    glue, rti.hp.glue = rti.hp.glue, None
    X1, U1 = rti.hp.solution()  # numpy views
    views, rti.hp._ux = rti.hp._ux, None
    try:
        X2, U2 = rti.hp.solution()  # HPIPM's getters
    finally:
        rti.hp._ux, rti.hp.glue = views, glue
    assert np.array_equal(X, X1) and np.array_equal(U, U1)
    assert np.array_equal(X, X2) and np.array_equal(U, U2)
    zeta = np.zeros((rti.ocp.nz, rti.ocp.N))
    u = np.zeros((rti.ocp.nu, rti.ocp.N))
    q = ctrl.stage_params(np.zeros(rti.ocp.nz))
    zeta[:, :], u[:, :] = 0.1, 0.2
    for a, b in zip(rti._lin_c(zeta, u, q), rti.lin(zeta, u, q), strict=True):
        assert np.allclose(a, np.asarray(b), rtol=0, atol=1e-12)


# ------------------------------------------------------------------------------------------------
# The HPIPM built for this CPU (sandbox/control/hpipm_lib.py) against CasADi's bundled one
_HPIPM_RUN = """
import json, sys
from pathlib import Path

import numpy as np
from sandbox.bench import load_states
from sandbox.control import hpipm_lib
from sandbox.control.nmpc import NMPC
from sandbox.scenario import load_scenario
ctrl = NMPC(solver="rti-hpipm-direct")
u0, its = [], []
for seg in load_states()[::3]:
    ctrl.reset(load_scenario(seg.scenario))
    for obs in seg.observations(8):
        u0.append([float(v) for v in ctrl.act(obs)])
        its.append(int(ctrl.info.extra["iterations"]))
print(json.dumps({"kind": hpipm_lib.info().kind, "u0": u0, "it": its, "glue": ctrl.rti.hp.glue is not None}))
"""

#: per component, thrust N and torques N m: the two BLASFEO builds round differently (the AVX2
#: kernels fuse multiply-adds and sum in another order) and HPIPM's interior point, stopped at
#: 1e-6, carries those 1e-16 relative differences into the solution (measured at most 6.8e-9 N
#: and 4.1e-10 N m over the 300 recorded states, docs/speed.md)
TOL_OPTIMISED = (3e-8, 3e-9)


def _hpipm_run(choice: str, tmp_path) -> dict:
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ, RECON_HPIPM=choice)
    out = subprocess.run([sys.executable, "-c", _HPIPM_RUN], capture_output=True, text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@needs_direct_hpipm
@pytest.mark.skipif(
    not __import__("sandbox.control.hpipm_lib", fromlist=["x"]).optimised_status()[0],
    reason="the optimised HPIPM is not fetched or this CPU has no AVX2/FMA (make hpipm)",
)
def test_optimised_hpipm_gives_the_bundled_inputs(tmp_path):
    """The AVX2 HPIPM + BLASFEO solves the same QPs as CasADi's bundled one: the same first inputs
    to rounding (per component) on recorded states of every scenario; the compiled glue is on."""
    fast, ref = _hpipm_run("auto", tmp_path), _hpipm_run("bundled", tmp_path)
    assert (fast["kind"], ref["kind"]) == ("optimised", "bundled")
    assert fast["glue"] and ref["glue"]
    du = np.abs(np.array(fast["u0"]) - np.array(ref["u0"]))
    assert du[:, U.FZ].max() <= TOL_OPTIMISED[0], f"thrust differs by {du[:, U.FZ].max():.3g} N"
    assert du[:, TAU].max() <= TOL_OPTIMISED[1], f"torques differ by {du[:, TAU].max():.3g} N m"
    assert fast["it"] == ref["it"], "the same interior-point iterations"


def test_optimised_hpipm_is_refused_where_it_cannot_run(monkeypatch, tmp_path):
    """No AVX2/FMA, not fetched, a tampered file, or RECON_HPIPM=bundled: the bundled HPIPM, and
    the reason says why; an unknown RECON_HPIPM lists the allowed values."""
    import json

    from sandbox.control import hpipm_lib

    monkeypatch.setenv("RECON_HPIPM_DIR", str(tmp_path))
    monkeypatch.setenv("RECON_HPIPM", "auto")
    monkeypatch.setattr(hpipm_lib, "cpu_flags", lambda: {"sse2", "avx", "avx2", "fma"})
    ok, why = hpipm_lib.optimised_status()
    assert not ok and "not fetched" in why
    for name in hpipm_lib.LIBS:
        (tmp_path / name).write_bytes(b"x" * 64)
    record = {n: hpipm_lib._sha256(tmp_path / n) for n in hpipm_lib.LIBS}
    (tmp_path / hpipm_lib.RECORD).write_text(json.dumps(record))
    assert hpipm_lib.optimised_status() == (True, "")
    (tmp_path / "libhpipm.so").write_bytes(b"x" * 63)  # truncated after the fetch
    ok, why = hpipm_lib.optimised_status()
    assert not ok and "SHA-256" in why
    (tmp_path / "libhpipm.so").write_bytes(b"x" * 64)
    monkeypatch.setattr(hpipm_lib, "cpu_flags", lambda: {"sse2", "avx"})
    ok, why = hpipm_lib.optimised_status()
    assert not ok and "AVX2" in why
    monkeypatch.setattr(hpipm_lib, "cpu_flags", lambda: {"avx2", "fma"})
    monkeypatch.setenv("RECON_HPIPM", "bundled")
    assert hpipm_lib.optimised_status() == (False, "RECON_HPIPM=bundled")
    monkeypatch.setenv("RECON_HPIPM", "fastest")
    with pytest.raises(ValueError, match="auto, optimised, bundled"):
        hpipm_lib.optimised_status()


def test_real_time_monitor_warns_once_when_the_period_is_missed():
    """RealTimeWarning when the median of the first warm solves exceeds the control period, with
    the figures and what to change; never for cold solves, never twice, never when fast enough."""
    import warnings

    from sandbox.control.solve import RealTimeMonitor, RealTimeWarning

    slow = RealTimeMonitor(0.05, "X on 66 states (50 POIs), N = 30", n_check=5)
    with pytest.warns(RealTimeWarning, match=r"X on 66 states.*median solve takes 60\.0 ms.*50 ms control period"):
        slow.record(1.0, cold=True)  # a cold start is not counted
        for t in (0.06, 0.07, 0.04, 0.06, 0.08):
            slow.record(t, cold=False)
    fast = RealTimeMonitor(0.05, "Y", n_check=5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for t in (0.01, 0.2, 0.02, 0.03, 0.2, 0.3, 0.3):  # median of the first five: 30 ms
            fast.record(t, cold=False)
        for _ in range(20):
            slow.record(1.0, cold=False)  # already warned
    assert slow.warned and not fast.warned


def test_nmpc_backend_warns_when_it_cannot_keep_the_period():
    """The NMPC's backends carry the monitor with the OCP's period: a period shorter than any
    solve (here 1 us) makes a real flight's steps raise the RealTimeWarning naming the POIs."""
    from sandbox.control.solve import RealTimeWarning

    ctrl = NMPC(solver="rti-hpipm")
    ctrl.reset(load_scenario("conglomerate"))
    ctrl.backend.real_time.period_s = 1e-6
    with pytest.warns(RealTimeWarning, match=r"\(5 POIs\)"):
        for obs in load_states()[0].observations(12):
            ctrl.act(obs)


# ------------------------------------------------------------------------------------------------
# The default solver's per-step glue (issue 16, "The limit per step"): the rewritten Python around
# HPIPM must give the inputs, plans and iterations it gave before, on the recorded states
REFERENCE_STEPS = Path(__file__).parent / "data" / "default_nmpc_steps.npz"
#: first inputs (N, N m), plans and the OCP's cost (paper's units): the code recorded in
#: REFERENCE_STEPS and this one must agree to rounding (the same QPs to the last bits)
TOL_SAME_STEPS = 1e-9


def _platform_key() -> str:
    """What decides the last bits of a step: the HPIPM loaded, CasADi, the compile flags, the CPU."""
    import hashlib

    import casadi as ca

    from sandbox.control import hpipm_lib
    from sandbox.control.nmpc_solvers import cpu_signature, native_flags

    what = f"{hpipm_lib.info().kind};{ca.__version__};{' '.join(native_flags())};{cpu_signature()}"
    return hashlib.sha256(what.encode()).hexdigest()[:16]


def default_steps() -> dict[str, np.ndarray]:
    """The default NMPC on every third recorded window, 8 steps each (a cold start, then warm
    ones): first inputs, objectives, plans (flattened) and QP iterations. With HPIPM's exit
    tolerance and x_0 form of the recording (qp_tol_comp = None: qp_tol; qp_x0 = "box"), which
    documented settings changed since (NMPCSettings.qp_tol_comp, qp_x0; the default's agreement
    with IPOPT is what the tests above check, the x_0 forms' with each other
    `test_embedded_x0_solves_the_boxed_qp`)."""
    ctrl = NMPC(qp_tol_comp=None, qp_x0="box")
    u, obj, plans, its = [], [], [], []
    for seg in load_states()[::3]:
        ctrl.reset(load_scenario(seg.scenario))
        for obs in seg.observations(8):
            u.append(ctrl.act(obs))
            obj.append(ctrl.info.extra["objective"])
            plans.append(ctrl.info.extra["plan_zeta"].ravel())
            its.append(ctrl.info.extra["iterations"])
    return {
        "u": np.array(u),
        "objective": np.array(obj),
        "plans": np.concatenate(plans),
        "iterations": np.array(its),
        "platform": np.array(_platform_key()),
    }


@needs_direct_hpipm
def test_embedded_x0_solves_the_boxed_qp():
    """x_0 embedded in stage 0 (b_0 = c_0 + A_0 x_0, no state there) is the QP with x_0 pinned by
    the box lbx_0 = ubx_0 = x_0, written without 2 nx inequalities: solved tightly (HPIPM's
    tolerances 1e-8), both forms give the same first inputs on windows with rays only and with
    the map's half-spaces, and every solve succeeds; at the default tolerance they differ by
    the interior point's own stopping error, measured in docs/speed.md ("x_0 embedded")."""
    tight = {"qp_tol": 1e-8, "qp_tol_comp": 1e-8, "max_iter": 300}
    for seg in (load_states()[0], load_states()[6]):
        us = []
        for form in ("embedded", "box"):
            ctrl = NMPC(qp_x0=form, **tight)
            ctrl.reset(load_scenario(seg.scenario))
            us.append([ctrl.act(o) for o in seg.observations(10)])
            assert ctrl.n_failures == 0, f"{seg.name}, x_0 {form}: {ctrl.n_failures} failed solves"
        du = np.abs(np.array(us[0]) - np.array(us[1])).max(axis=0)
        assert du[U.FZ] <= 5e-3, f"{seg.name}: first thrusts differ by {du[U.FZ]:.3g} N"
        assert du[TAU].max() <= 5e-4, f"{seg.name}: first torques differ by {du[TAU].max():.3g} N m"


@needs_direct_hpipm
def test_default_steps_equal_the_recorded_ones():
    """The default NMPC's inputs, plans, costs and iterations on recorded states equal those
    recorded before the per-step glue was rewritten (regenerate: python tests/test_nmpc_solvers.py
    record, only for a change that is meant to move them)."""
    ref = np.load(REFERENCE_STEPS)
    if str(ref["platform"]) != _platform_key():
        pytest.skip("recorded with another HPIPM, CasADi, compile flags or CPU: the last bits differ (docs/speed.md)")
    new = default_steps()
    assert np.array_equal(new["iterations"], ref["iterations"]), "the same interior-point iterations"
    for name in ("u", "objective", "plans"):
        d = np.abs(new[name] - ref[name]).max()
        assert d <= TOL_SAME_STEPS, f"{name} differs by {d:.3g} from the recorded steps"


if __name__ == "__main__":
    import sys

    if sys.argv[1:] == ["record"]:
        REFERENCE_STEPS.parent.mkdir(exist_ok=True)
        np.savez_compressed(REFERENCE_STEPS, **default_steps())
        sys.stdout.write(f"wrote {REFERENCE_STEPS}\n")


@pytest.mark.skipif(not compiler_available(), reason="no C compiler: the half-space rows stay in numpy")
def test_compiled_halfspace_rows_equal_numpy():
    """MapHalfSpaces.rows through its C port (obstacles.ROWS_C) gives numpy's rows to the last bit
    on a seeded family of maps: 1-8 rotated boxes, duplicated boxes (ties), points inside, on a
    side and far away, 1-5 rows, ranges 0.5-6 m."""
    from sandbox.control.obstacles import MapHalfSpaces
    from sandbox.geometry import Footprint

    rng = np.random.default_rng(16)
    for trial in range(200):
        m = int(rng.integers(1, 9))
        fps = [
            Footprint(
                (float(rng.uniform(0, 10)), float(rng.uniform(0, 10))),
                (float(rng.uniform(0.05, 1.5)), float(rng.uniform(0.05, 1.5))),
                float(rng.choice([0.0, rng.uniform(-3, 3)])),
            )
            for _ in range(m)
        ]
        if trial % 5 == 0:
            fps.append(Footprint(fps[0].center_xy, fps[0].half_xy, fps[0].yaw_rad))
        n_rows, range_m = int(rng.integers(1, 6)), float(rng.uniform(0.5, 6.0))
        fast = MapHalfSpaces(fps, n_rows, 0.35, range_m, compiled=True)
        slow = MapHalfSpaces(fps, n_rows, 0.35, range_m, compiled=False)
        p = rng.uniform(-1, 11, (30, 2))
        p[0] = fps[0].center_xy
        p[1] = (fps[0].center_xy[0] + fps[0].half_xy[0], fps[0].center_xy[1])  # on a side (yaw 0)
        assert np.array_equal(fast.rows(p), slow.rows(p)), f"trial {trial}: the compiled rows differ"


@pytest.mark.skipif(not compiler_available(), reason="no C compiler: the plan's slacks and cost stay in numpy")
def test_compiled_plan_check_equals_numpy():
    """The plan's slacks and cost through PLAN_C (nmpc_solvers.PlanCheck, what NMPC.solve uses
    with a compiler), and NMPC's numpy path for them without one, equal OCPConstraints.violations
    and OCPCost.plan_cost to the last bit on a seeded family of plans round each scenario's OCP:
    states inside and outside their soft bounds (some on a bound), inputs about hover, half-space
    rows active, inactive and violated."""
    from sandbox.control.nmpc_solvers import PlanCheck

    rng = np.random.default_rng(16)
    for name in ("conglomerate", "obstacle", "wall"):
        ctrl = NMPC()
        ctrl.reset(load_scenario(name))
        ocp = ctrl.ocp
        check = PlanCheck.build(ocp)
        assert check is not None
        con, N = ocp.constraints, ocp.N
        soft, hs = con.soft, con.halfspaces
        rho = con.slack_weights()
        for trial in range(40):
            Z = rng.normal(0.0, 1.0, (ocp.nz, N + 1)) * rng.choice([0.01, 1.0, 5.0])
            lo = np.where(np.isfinite(soft.lower), soft.lower, 0.0)
            Z[soft.index[: len(soft) // 2], 1:3] = lo[: len(soft) // 2, None]  # on a bound
            U = ctrl.u_hover[:, None] + rng.normal(0.0, 0.5, (ocp.nu, N))
            rows = None
            if hs is not None:
                rows = hs.empty(N)
                active = rng.random((N, hs.n_rows)) < 0.6
                ang = rng.uniform(0, 2 * np.pi, (N, hs.n_rows))
                rows[..., 0] = np.where(active, np.cos(ang), 0.0)
                rows[..., 1] = np.where(active, np.sin(ang), 0.0)
                rows[..., 2] = np.where(active, rng.normal(0.0, 2.0, (N, hs.n_rows)), rows[..., 2])
            S, cost = check(Z, U, rows)
            S_np = con.violations(Z, rows)
            assert np.array_equal(S, S_np), f"{name} trial {trial}: the slacks differ"
            assert cost == ocp.cost.plan_cost(Z, U, S_np, rho), f"{name} trial {trial}: the cost differs"
            # and NMPC's numpy path without a compiler
            assert np.array_equal(ctrl._violations(Z, rows), S_np)
            assert ctrl._plan_cost(Z, U, S_np) == cost
            assert (S > 0).any() and (S == 0).any()


@pytest.mark.parametrize(
    "scenario, changes",
    [
        ("conglomerate", {}),
        ("wall", {"rk4_substeps": 2}),
        ("obstacle", {"known_acceleration": True, "cost_to_go": "geodesic", "heat_cold": "fading"}),
        ("conglomerate", {"rti_eliminate_d": False, "heat_far": "paper"}),
    ],
)
def test_chain_rule_linearisation_is_casadis_jacobian(scenario, changes):
    """The stage linearisation by the chain rule through RK4's stages (rk4_chain_rule) gives F's
    value to the last bit and CasADi's Jacobian of F to rounding, at seeded points around the
    recorded states (every shape of F: substeps, the travel term, the known acceleration, the rays
    kept as states); a stage function that is not RK4 of f is left to CasADi."""
    import dataclasses

    import casadi as ca

    from sandbox.control.nmpc_solvers import RTIBase, rk4_chain_rule

    ctrl = NMPC(solver="rti-hpipm", compile_stage=False, **changes)
    ctrl.reset(load_scenario(scenario))
    ocp = ctrl.ocp
    assert ocp.model.linearisation is None  # the expanded F (the mapped one has its own)
    rti = RTIBase(ocp, compile_stage=False, eliminate_d=ctrl.settings.rti_eliminate_d)
    keep = rti.keep.tolist()
    zs, us, qs = ca.SX.sym("z", ocp.nz), ca.SX.sym("u", ocp.nu), ca.SX.sym("q", ocp.model.params.size)
    chain = rk4_chain_rule(ocp, rti.keep, zs, us, qs)
    assert chain is not None
    zn_f = ocp.model.F(zs, us, qs)[keep]
    ref = ca.Function("ref", [zs, us, qs], [zn_f, ca.jacobian(zn_f, zs)[:, keep], ca.jacobian(zn_f, us)])
    new = ca.Function("new", [zs, us, qs], list(chain))
    rng = np.random.default_rng(16)
    seg = next(s for s in load_states() if s.scenario == scenario)
    for obs in seg.observations(6):
        zeta = np.concatenate([obs.state, obs.distances_m, obs.heat])
        zeta = zeta + rng.normal(0.0, 0.05, zeta.size)
        u = ctrl.u_hover + rng.normal(0.0, 0.3, ocp.nu)
        q = ctrl.stage_params(zeta)
        (x0, A0, B0), (x1, A1, B1) = ([np.asarray(v) for v in f(zeta, u, q)] for f in (ref, new))
        assert np.array_equal(x1, x0), "F's value to the last bit"
        for got, want in ((A1, A0), (B1, B0)):
            assert np.abs(got - want).max() <= 1e-13 * max(1.0, np.abs(want).max())
    euler = ca.Function("F", [zs, us, qs], [zs + ocp.model.dt_s * ocp.model.f(zs, us, qs)])
    other = dataclasses.replace(ocp, model=dataclasses.replace(ocp.model, F=euler))
    assert rk4_chain_rule(other, rti.keep, zs, us, qs) is None, "an Euler step is not RK4"


@needs_direct_hpipm
def test_direct_rti_checks_the_whole_plan_it_assembles():
    """The compiled call assembles the plan (the kept states and the rebuilt ray distances) and
    checks every entry of it: a plan is ok and marked checked on a recorded state, a measured ray
    distance that is not finite (the QP never sees it) makes the plan's rows non-finite and the
    solve a NUMERICAL failure, and a result marked checked still fails on non-finite slacks or on
    a plan put in its Z afterwards (as HeatReducedRTI does with the far heats)."""
    from sandbox.control.solve import Guess, SolveResult

    ctrl = NMPC()
    ctrl.reset(load_scenario("conglomerate"))
    obs = load_states()[0].observations(3)
    for o in obs:
        ctrl.act(o)
    assert ctrl.info.status == "solved"
    res = ctrl._warm
    assert res.finite_plan is not None and res.finite_plan[0] is res.Z and res.ok
    zeta0 = res.Z[:, 1].copy()
    q = ctrl.stage_params(zeta0)
    guess = ctrl._initial_guess(zeta0)
    bad = zeta0.copy()
    bad[ctrl.layout.d.start] = np.nan
    out = ctrl.backend.solve(bad, q, guess, ctrl.halfspace_rows(guess))
    assert out.status is SolveStatus.NUMERICAL and not out.ok
    good = ctrl.backend.solve(zeta0, q, guess, ctrl.halfspace_rows(guess))
    assert good.ok and np.isfinite(good.Z).all()
    S = np.zeros((ctrl.ocp.constraints.n_slack, ctrl.N))
    S[0, 0] = np.inf
    checked = SolveResult(SolveStatus.SOLVED, Z=good.Z, U=good.U, S=S, finite_plan=(good.Z, good.U))
    assert not checked.ok, "the slacks are still checked"
    Z_bad = good.Z.copy()
    Z_bad[0, 3] = np.nan
    replaced = SolveResult(SolveStatus.SOLVED, Z=Z_bad, U=good.U, finite_plan=(good.Z, good.U))
    assert not replaced.ok, "a plan put in Z after the backend's check is checked again"
    assert ctrl.rti._plan_checked() and isinstance(guess, Guess)
