"""The NMPC of sandbox/control/nmpc.py: built once, plans that obey the model and the bounds,
a fallback that never raises, and (slow) a closed loop on the model itself."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import get_args, get_origin, get_type_hints

import numpy as np
import pytest

from sandbox.control.base import Observation
from sandbox.control.nmpc import (
    _NUMBER_RANGES,
    NMPC,
    PRESETS,
    SOLVERS,
    NMPCSettings,
    PresetName,
    choices_of,
    preset_params,
)
from sandbox.control.nmpc_solvers import RTIBase
from sandbox.model import heat as heat_law
from sandbox.model.layout import N_STATE, S
from sandbox.model.quadrotor import QuadrotorModel, rk4
from sandbox.params import override, paper
from sandbox.scenario import POI, Scenario

SPREAD = [(2.0, 2.0), (8.0, 2.0), (5.0, 5.0), (2.0, 8.0), (8.0, 8.0)]


def make_scenario(pois=SPREAD, start=(5.0, 1.0), xi0=None, params_over=None):
    # a short horizon (10 steps of 50 ms, one control period each) keeps the unit tests fast
    over = {"heat.gaussian_normalised": False, "heat.rate_factor": 0.05, "mpc.steps": 10, "mpc.horizon_s": 0.5}
    over.update(params_over or {})
    params = override(paper(), over)
    xi0 = xi0 if xi0 is not None else [0.2] * len(pois)
    P = tuple(POI(name=f"P{i + 1}", xy_m=xy, xi0=x0) for i, (xy, x0) in enumerate(zip(pois, xi0, strict=True)))
    return Scenario(
        name="test",
        description="unit test",
        source=Path("tests"),
        map_size_m=(10.0, 10.0),
        pois=P,
        start_xyz_m=(start[0], start[1], 1.5),
        start_yaw_rad=0.0,
        floor_urdf=None,
        obstacles=(),
        params=params,
        duration_s=30.0,
    )


def observation(sc, t=0.0, state=None, heat=None):
    if state is None:
        state = np.zeros(N_STATE)
        state[[S.X, S.Y, S.Z]] = sc.start_xyz_m
    d = np.full(len(sc.params.sensors.angles_rad), sc.params.sensors.max_range_m)
    return Observation(
        t_s=t, state=np.asarray(state, float), distances_m=d, heat=sc.xi0() if heat is None else np.asarray(heat, float)
    )


@pytest.fixture(scope="module")
def solved():
    sc = make_scenario()
    # the paper's predictor: the shared heat law, without the cost-to-go's travel term and the
    # fading cooling of cold POIs (docs/nmpc.md "Cost-to-go")
    ctrl = NMPC(cost_to_go="none", heat_cold="paper")
    ctrl.reset(sc)
    u = ctrl.act(observation(sc))
    return sc, ctrl, u


def test_built_once_and_reused():
    sc = make_scenario()
    ctrl = NMPC()
    ctrl.reset(sc)
    backend = ctrl.backend
    assert isinstance(backend, RTIBase) and ctrl.n_builds == 1
    ctrl.act(observation(sc, t=0.05))
    ctrl.reset(sc)  # same problem shape: no rebuild either
    ctrl.act(observation(sc))
    assert ctrl.n_builds == 1 and ctrl.backend is backend
    ctrl.reset(make_scenario(pois=SPREAD[:3], xi0=[0.2] * 3))  # another shape: a new backend
    assert ctrl.n_builds == 2 and ctrl.backend is not backend and ctrl.ocp.nz == 12 + 4 + 3


def test_plan_obeys_dynamics_and_bounds(solved):
    sc, ctrl, u = solved
    assert ctrl.info.status == "solved" and not ctrl.info.fallback
    ex = ctrl.info.extra
    Z, Up = ex["plan_zeta"], ex["plan_u"]
    defects = [
        np.abs(np.asarray(ctrl.F(Z[k], Up[k], ctrl.stage_params(Z[0]))).ravel() - Z[k + 1]).max()
        for k in range(len(Up))
    ]
    assert max(defects) < 1e-6
    lo, hi = sc.params.u_lower(), sc.params.u_upper()
    assert np.all(Up >= lo - 1e-9) and np.all(Up <= hi + 1e-9)  # hard input bounds, exactly
    assert np.allclose(u, Up[0])
    b = sc.params.bounds
    iota = Z[1:, :N_STATE]
    tol = 1e-3  # state bounds are soft (exact penalty): satisfied up to the solver tolerance
    assert np.all(iota >= b.state_lower() - tol) and np.all(iota <= b.state_upper() + tol)
    xi = Z[1:, ctrl.layout.xi]
    assert xi.min() > -0.05 and xi.max() < b.xi[1] + 1e-3


def test_predictor_uses_the_shared_heat_law(solved):
    sc, ctrl, _ = solved
    # one RK4 step of the shared heat law from zeta_0 must match the predictor's xi at node 1
    Z, Up = ctrl.info.extra["plan_zeta"], ctrl.info.extra["plan_u"]
    model = QuadrotorModel(sc.params.drone)
    g = sc.poi_gains()

    def f(z, u):
        xi_dot = heat_law.heat_rates(z[:2], z[N_STATE:], g, sc.params.heat)
        return np.concatenate([model.f(z[:N_STATE], u), xi_dot])

    z0 = np.concatenate([Z[0, :N_STATE], Z[0, ctrl.layout.xi]])
    z1 = rk4(f, z0, Up[0], ctrl.dt)
    assert np.allclose(z1[N_STATE:], Z[1, ctrl.layout.xi], atol=1e-9)


def test_info_reports_cost(solved):
    sc, ctrl, _ = solved
    ex = ctrl.info.extra
    q = ctrl.weights()[0]
    xi = sc.xi0()
    assert ex["J_xi"] == pytest.approx(q[ctrl.layout.xi][0] * np.sum(xi**2))
    assert ex["J"] == pytest.approx(ex["J_iota"] + ex["J_d"] + ex["J_xi"])
    assert ex["sum_heat"] == pytest.approx(xi.sum())
    assert ctrl.info.solve_time_s > 0


def test_fallback_on_max_iter_zero():
    sc = make_scenario()
    ctrl = NMPC(max_iter=0)
    ctrl.reset(sc)
    u = ctrl.act(observation(sc))
    assert ctrl.info.fallback and ctrl.n_failures == 1 and ctrl.info.status == "max_iter"
    assert np.all(np.isfinite(u)) and np.allclose(u, ctrl.u_hover)  # no plan yet: hover
    ctrl.act(observation(sc, t=0.05))
    assert ctrl.n_failures == 2


def test_fallback_uses_previous_plan_then_hover(solved):
    sc, _, _ = solved
    ctrl = NMPC()
    ctrl.reset(sc)
    ctrl.act(observation(sc))
    plan_u = ctrl.info.extra["plan_u"].copy()
    bad = np.full(N_STATE, np.nan)
    for k in range(1, ctrl.N + 2):
        u = ctrl.act(observation(sc, t=0.05 * k, state=bad))  # NaN state: no solve, no exception
        assert ctrl.info.fallback and ctrl.n_failures == k and np.all(np.isfinite(u))
        assert ctrl.info.status == "invalid_input"
        if k < ctrl.N:
            assert np.allclose(u, plan_u[k])
        else:
            assert np.allclose(u, ctrl.u_hover)
    # a good observation afterwards recovers
    ctrl.act(observation(sc, t=5.0))
    assert not ctrl.info.fallback


def test_infeasible_start_does_not_raise():
    sc = make_scenario()
    ctrl = NMPC(soft_iota=(), max_iter=30)
    ctrl.reset(sc)
    st = np.zeros(N_STATE)
    st[[S.X, S.Y, S.Z]] = (5.0, 5.0, 1.5)
    st[S.VX] = 5.0  # far outside |vx| <= 1 and too fast to brake within one step: infeasible
    u = ctrl.act(observation(sc, state=st))
    assert np.all(np.isfinite(u))
    assert ctrl.info.fallback and ctrl.n_failures == 1 and ctrl.info.status in ("max_iter", "infeasible", "numerical")


class Boom(ZeroDivisionError):
    pass


def broken_backend(ctrl):
    def solve(*args, **kwargs):
        raise Boom("a bug inside the backend")

    ctrl.backend.solve = solve


def test_unexpected_exception_is_recorded_with_its_traceback():
    sc = make_scenario()
    ctrl = NMPC()
    ctrl.reset(sc)
    broken_backend(ctrl)
    u = ctrl.act(observation(sc))
    assert ctrl.info.fallback and ctrl.info.status == "exception" and np.allclose(u, ctrl.u_hover)
    assert ctrl.info.extra["solver_message"] == "Boom: a bug inside the backend"
    assert "Traceback" in ctrl.info.extra["traceback"] and "in solve" in ctrl.info.extra["traceback"]


def test_debug_setting_re_raises_unexpected_exceptions():
    sc = make_scenario()
    ctrl = NMPC(debug=True)
    ctrl.reset(sc)
    broken_backend(ctrl)
    with pytest.raises(Boom):
        ctrl.act(observation(sc))


def test_rti_reports_its_own_status_and_timings(solved):
    _, ctrl, _ = solved
    ex = ctrl.info.extra
    assert ctrl.info.status == "solved" and "Solve_Succeeded" not in ex["solver_message"]
    assert ex["iterations"] > 0 and 0 < ex["linearise_s"] and 0 < ex["qp_s"] <= ctrl.info.solve_time_s


def test_presets():
    assert set(PRESETS) == set(get_args(PresetName)) >= {"paper-literal", "default"}
    assert NMPCSettings.from_preset("paper-literal").preset == "paper-literal"
    assert preset_params("paper-literal")["heat.gaussian_normalised"] is True
    with pytest.raises(ValueError, match=r"'default', 'paper-literal'.*did you mean 'default'"):
        NMPCSettings.from_preset("defualt")


# ------------------------------------------------------------------------------------------------
# Settings refuse bad values at construction (python-control's kwargs meta-test): every field
# whose annotation names its allowed values is found by introspection, so a new one is covered.
def choice_fields() -> dict[str, tuple]:
    hints = get_type_hints(NMPCSettings)
    out = {}
    for f in dataclasses.fields(NMPCSettings):
        allowed = choices_of(hints[f.name])
        if allowed is None and get_origin(hints[f.name]) is tuple:  # tuple[Literal[...], ...]
            allowed = choices_of(get_args(hints[f.name])[0])
        if allowed is not None:
            out[f.name] = allowed
    return out


def test_introspection_finds_the_string_and_bool_settings():
    found = choice_fields()
    assert {
        "preset",
        "solver",
        "hessian",
        "objective_scale",
        "ray_yaw",
        "rti_slacks",
        "compile_stage",
        "soft_iota",
        "xy_pull",
        "debug",
    } <= set(found)
    assert set(found["solver"]) == set(SOLVERS) and set(found["compile_stage"]) == {True, False, "auto"}
    assert set(found["soft_iota"]) == {s.name for s in S}


@pytest.mark.parametrize("name", sorted(choice_fields()))
def test_every_choice_setting_refuses_an_unknown_value(name):
    allowed = choice_fields()[name]
    bad = ("no-such-value",) if get_origin(get_type_hints(NMPCSettings)[name]) is tuple else "no-such-value"
    with pytest.raises(ValueError) as err:  # noqa: PT011 - the message is checked below, per field
        NMPCSettings(**{name: bad})
    msg = str(err.value)
    assert f"NMPCSettings.{name}" in msg and "no-such-value" in msg
    assert all(repr(v) in msg for v in allowed), msg
    for good in allowed:  # and every listed value is accepted
        NMPCSettings(**{name: (good,) if isinstance(bad, tuple) else good})


@pytest.mark.parametrize(
    "name", [f.name for f in dataclasses.fields(NMPCSettings) if get_type_hints(NMPCSettings)[f.name] is bool]
)
def test_bool_settings_refuse_lookalikes(name):
    for bad in (1, "yes", None):
        with pytest.raises(ValueError, match=f"NMPCSettings.{name} must be one of True, False"):
            NMPCSettings(**{name: bad})


def test_misspelt_setting_says_did_you_mean():
    with pytest.raises(ValueError, match=r"NMPCSettings.ray_yaw .*'frozen', 'state'.*did you mean 'frozen'"):
        NMPC(ray_yaw="Frozen")  # it used to fly the other distance model silently
    with pytest.raises(ValueError, match="did you mean 'rti-hpipm-direct'"):
        NMPCSettings(solver="rti-hpipm-dircet")
    with pytest.raises(ValueError, match=r"NMPCSettings.soft_iota .*did you mean 'VZ'"):
        NMPCSettings(soft_iota=("X", "VZZ"))


@pytest.mark.parametrize(
    "name, bad",
    [
        ("paper_step_s", 0.0),
        ("paper_step_s", math.inf),
        ("qp_tol", -1e-6),
        ("tol", math.nan),
        ("d_backoff_m", -0.01),
        ("rk4_substeps", 0),
        ("rk4_substeps", 1.5),
        ("sqp_iterations", 0),
        ("max_iter", -1),
        ("max_iter", True),
        ("slack_weight_iota", -1.0),
        ("slack_weight_xi", "big"),
        ("max_cpu_time_s", 0.0),
        ("cold_start_iterations", 0),
    ],
)
def test_numbers_out_of_range_are_refused(name, bad):
    with pytest.raises(ValueError, match=f"NMPCSettings.{name} must be an? (integer|number) >=? "):
        NMPCSettings(**{name: bad})


def test_every_number_setting_has_a_checked_range():
    hints = get_type_hints(NMPCSettings)
    numbers = {f.name for f in dataclasses.fields(NMPCSettings) if hints[f.name] in (int, float, float | None)}
    assert numbers == {r[0] for r in _NUMBER_RANGES}  # a new number field must say its range


def test_soft_iota_from_a_list_is_stored_as_a_tuple():
    assert NMPCSettings(soft_iota=["Z", "VZ"]).soft_iota == ("Z", "VZ")  # TOML gives lists


# The closed loop on the model itself (30 s, spread layout, from cold heats) is a measurement, not
# a test: docs/nmpc.md "Closed loop on the model" has the figures and the script. The plant runs
# of tests/test_paper_claims.py are the closed-loop acceptance.
