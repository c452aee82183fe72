"""The EKF between the observation and the controller (sandbox/control/estimation.py, and the
compensation wrapper's estimator = "kalman"): exact on an exact model, its bias estimate at the
drag law's and the mass scale's values, its noise reduction at the covariance the linear theory
predicts, its settings."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg

from sandbox.control.base import Observation
from sandbox.control.compensation import CompensationSettings, LatencyCompensation
from sandbox.control.estimation import BIAS, N_AUGMENTED, KalmanEstimator, KalmanSettings
from sandbox.control.registry import make_controller
from sandbox.model.layout import EULER, N_STATE, POS, VEL, S
from sandbox.scenario import load_scenario
from tests.test_compensation import (
    DT,
    MODEL,
    PARAMS,
    HookedHover,
    fly_in_drag,
    hover_on_a_scaled_mass,
    random_case,
)


def test_the_filter_is_exact_on_an_exact_model_without_noise():
    """Plant = the shared model, observations = the true state: every prediction is exact, so the
    estimate is the true state (1e-9) and the bias stays 0 (1e-9), on a seeded family of states
    and inputs (the undisturbed runs see the state they saw without the filter)."""
    rng = np.random.default_rng(3)
    kf = KalmanEstimator(MODEL, DT)
    x, inputs = random_case(rng, 40)
    kf.update(x, None)
    for u in inputs:
        for _ in range(4):
            x = MODEL.step_rk4(x, u, DT / 4)
        est = kf.update(x, u)
        np.testing.assert_allclose(est, x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(kf.bias_m_s2, 0.0, atol=1e-9)
    assert np.abs(x - random_case(np.random.default_rng(3), 40)[0]).max() > 0.1  # it did move


def test_the_transition_jacobian_matches_finite_differences():
    rng = np.random.default_rng(8)
    kf = KalmanEstimator(MODEL, DT)
    x, (u,) = random_case(rng, 1)
    d = np.array([0.3, -0.2, 0.5])
    F = kf.transition_jacobian(x, u)
    z = np.concatenate([x, d])
    eps = 1e-6
    for j in range(N_AUGMENTED):
        dz = np.zeros(N_AUGMENTED)
        dz[j] = eps

        def step(zz):
            return np.concatenate([kf.step_model(zz[:N_STATE], u, zz[BIAS]), zz[BIAS]])

        column = (step(z + dz) - step(z - dz)) / (2 * eps)
        np.testing.assert_allclose(F[:, j], column, rtol=0, atol=1e-6)


@pytest.mark.parametrize("scale", [0.8, 1.2])
@pytest.mark.parametrize("k", [0, 1])
def test_the_vertical_bias_converges_to_the_mass_mismatch_and_the_plant_hovers(scale, k):
    """The shared model with mass x scale (and a k-period delay) under the nominal hover thrust
    (offset by the estimate): d = g (1 - s) within 0.5%, and the plant stops sinking."""
    g = PARAMS.drone.gravity_m_s2
    settings = CompensationSettings(latency_steps=k, bias_observer=True, estimator="kalman")
    comp, vz = hover_on_a_scaled_mass(settings, scale)
    assert comp.bias_m_s2 == pytest.approx(g * (1.0 - scale), rel=0.005)
    assert abs(vz[-1] - vz[-21]) < 0.005  # over the last second (without: 1.6-2.5 m/s)


@pytest.mark.parametrize("wind", [(2.0, 0.0, 0.0), (-1.0, 1.5, 0.0)])
def test_the_planar_bias_equals_the_drag_law_at_steady_hover(wind):
    """Linear drag F = c (w - v), c = 0.3 N s/m: at steady hover the estimate is c w / m (1%) and
    the hover offset is gone (< 1 mm)."""
    m = PARAMS.drone.mass_kg
    inner = HookedHover()
    settings = CompensationSettings(horizontal_observer=True, bias_observer=True, estimator="kalman")
    comp = LatencyCompensation(inner, settings)
    x, force = fly_in_drag(comp, wind)
    expected = 0.3 * np.asarray(wind)[:2] / m
    np.testing.assert_allclose(comp.horizontal_bias_m_s2, expected, rtol=0.01)
    np.testing.assert_allclose(force[:2] / m, expected, rtol=0.01)
    assert np.linalg.norm(x[[S.X, S.Y]] - inner.p_ref[:2]) < 1e-3


def error_covariance_theory(kf: KalmanEstimator, R_true: np.ndarray) -> np.ndarray:
    """The steady-state covariance of the filter's error at hover when the plant has no process
    noise and the observation noise is R_true: e+ = (I - K H) F e+ - K v, a discrete Lyapunov
    equation with the steady gain K of the linearisation."""
    x0, u0 = MODEL.hover_state((5.0, 5.0, 2.0)), MODEL.hover_input()
    K, _ = kf.steady_gain(x0, u0)
    IKH = np.eye(N_AUGMENTED)
    IKH[:, :N_STATE] -= K
    A = IKH @ kf.transition_jacobian(x0, u0)
    assert np.abs(np.linalg.eigvals(A)).max() < 1.0  # the error dynamics are stable
    return scipy.linalg.solve_discrete_lyapunov(A, K @ R_true @ K.T)


@pytest.mark.slow
def test_noise_reduction_on_a_hover_matches_the_covariance_prediction():
    """A hover (the exact model at its equilibrium, so the truth is constant) observed with the
    robustness matrix's noise (2 cm on the position, 1 deg on the attitude, none on velocity and
    rates; seeded): over 6000 periods after 200 of warm-up, the std of the estimate's error,
    pooled over the three axes of each group, is the Lyapunov prediction's within 15% (the errors
    are correlated over up to ~80 periods, so a 6000-sample std is good to a few per cent), and it
    is far below the observation's (position and attitude at least 5x)."""
    kf = KalmanEstimator(MODEL, DT)
    R_true = np.zeros((N_STATE, N_STATE))
    std = np.zeros(N_STATE)
    std[POS], std[EULER] = 0.02, math.radians(1.0)
    R_true[np.diag_indices(N_STATE)] = std**2
    sigma = np.sqrt(np.diag(error_covariance_theory(kf, R_true)))
    rng = np.random.default_rng(11)
    x0, u0 = MODEL.hover_state((5.0, 5.0, 2.0)), MODEL.hover_input()
    errors = []
    kf.update(x0 + std * rng.standard_normal(N_STATE), None)
    for step in range(6200):
        est = kf.update(x0 + std * rng.standard_normal(N_STATE), u0)
        if step >= 200:
            errors.append(np.concatenate([est - x0, kf.bias_m_s2]))
    e = np.array(errors)
    for group in (POS, EULER, slice(S.VX, S.VY + 1), slice(N_STATE, N_STATE + 2)):
        measured = math.sqrt(float(np.mean(e[:, group] ** 2)))
        predicted = math.sqrt(float(np.mean(sigma[group] ** 2)))
        assert measured == pytest.approx(predicted, rel=0.15), (group, measured, predicted)
    assert math.sqrt(float(np.mean(e[:, POS] ** 2))) < 0.02 / 5
    assert math.sqrt(float(np.mean(e[:, EULER] ** 2))) < math.radians(1.0) / 5


def test_the_planar_bias_noise_is_far_below_the_velocity_observers():
    """The Lyapunov prediction of the planar bias estimate's std under 1 deg of attitude noise is
    below the velocity-innovation observer's at its lowest measured gain (0.1: g sigma sqrt(L / (2 -
    L)) = 0.039 m/s^2; docs/robustness.md), while the filter's bias settles faster than the
    observer at gain 0.3 (error below 5% of a step 5 periods after it; the observer's 17%)."""
    kf = KalmanEstimator(MODEL, DT)
    R_true = np.zeros((N_STATE, N_STATE))
    R_true[EULER, EULER] = np.eye(3) * math.radians(1.0) ** 2
    sigma = np.sqrt(np.diag(error_covariance_theory(kf, R_true)))
    g = PARAMS.drone.gravity_m_s2
    observer_01 = g * math.radians(1.0) * math.sqrt(0.1 / 1.9)
    assert sigma[N_STATE] < observer_01
    # deterministic step response of the error: e0 = a unit bias the estimate does not have
    x0, u0 = MODEL.hover_state((5.0, 5.0, 2.0)), MODEL.hover_input()
    K, _ = kf.steady_gain(x0, u0)
    IKH = np.eye(N_AUGMENTED)
    IKH[:, :N_STATE] -= K
    A = IKH @ kf.transition_jacobian(x0, u0)
    e = np.zeros(N_AUGMENTED)
    e[N_STATE] = -1.0
    for _ in range(5):
        e = A @ e
    assert abs(e[N_STATE]) < 0.05 < (1 - 0.3) ** 5  # the observer's error after 5 periods: (1 - L)^5


def test_the_wrapper_hands_the_inner_controller_the_filtered_state():
    """With estimator = "kalman" the inner controller sees the estimate, not the observation."""
    from tests.test_compensation import Recorder

    rng = np.random.default_rng(2)
    inner = Recorder(np.tile(MODEL.hover_input(), (30, 1)))
    comp = LatencyCompensation(inner, CompensationSettings(estimator="kalman"))
    comp.reset(load_scenario("conglomerate"))
    x0 = MODEL.hover_state((5.0, 5.0, 2.0))
    observed = []
    for step in range(30):
        y = x0 + np.concatenate([0.02 * rng.standard_normal(3), np.zeros(9)])
        observed.append(y)
        comp.act(Observation(step * DT, y, np.zeros(4), np.zeros(1)))
    seen, obs = np.array(inner.seen), np.array(observed)
    np.testing.assert_array_equal(seen[0], obs[0])  # the first estimate is the first observation
    assert np.abs(seen[-10:, POS] - x0[POS]).max() < 0.5 * np.abs(obs[-10:, POS] - x0[POS]).max()
    np.testing.assert_allclose(seen[-1], comp.kalman.state)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"estimator": "ekf"}, r"estimator must be one of 'observer', 'kalman'"),
        ({"kalman": {"position_std": 0.1}}, r"unknown kalman setting 'position_std' \(did you mean 'position_std_m'"),
        ({"kalman": {"attitude_std_rad": 0.0}}, r"KalmanSettings.attitude_std_rad must be a finite number > 0"),
        ({"kalman": {"bias_walk_m_s2_sqrt_s": float("nan")}}, r"bias_walk_m_s2_sqrt_s must be a finite number"),
        ({"kalman": {"velocity_std_m_s": True}}, r"velocity_std_m_s must be a finite number > 0"),
    ],
)
def test_estimator_settings_refuse_bad_values_naming_the_field(table, message):
    with pytest.raises(ValueError, match=message):
        CompensationSettings.from_dict(table)


def test_every_kalman_setting_refuses_a_non_number():
    """python-control's meta-test: each field of KalmanSettings refuses a string and a negative."""
    for f in dataclasses.fields(KalmanSettings):
        for bad in ("1", -1.0):
            with pytest.raises(ValueError, match=f"KalmanSettings.{f.name}"):
                KalmanSettings(**{f.name: bad})


def test_the_registry_passes_the_kalman_table():
    c = make_controller("comp-safe-nmpc", {"compensation": {"estimator": "kalman", "kalman": {"position_std_m": 0.05}}})
    assert c.settings.estimator == "kalman" and c.settings.kalman.position_std_m == 0.05
    assert c.settings.kalman.attitude_std_rad == KalmanSettings().attitude_std_rad


def test_a_non_finite_observation_is_skipped():
    kf = KalmanEstimator(MODEL, DT)
    x0 = MODEL.hover_state((5.0, 5.0, 2.0))
    kf.update(x0, None)
    bad = x0.copy()
    bad[S.X] = np.nan
    est = kf.update(bad, MODEL.hover_input())
    assert np.all(np.isfinite(est)) and kf.n_rejected == 1
    np.testing.assert_allclose(est[VEL], 0.0, atol=1e-12)


def test_the_measured_configuration_is_the_matrices_set_values():
    """CompensationSettings.measured(k) is what the docs' matrices pass with --set."""
    table = {
        "bias_observer": True,
        "horizontal_observer": True,
        "vertical_bias": "mass",
        "speed_backoff_m_s": 0.05,
        "estimator": "kalman",
    }
    assert CompensationSettings.measured() == CompensationSettings.from_dict(table)
    assert CompensationSettings.measured(1) == CompensationSettings.from_dict({**table, "latency_steps": 1})
    assert CompensationSettings.measured().kalman == KalmanSettings()


def manoeuvring_flight(rng: np.random.Generator, periods: int, bias: np.ndarray):
    """The shared model flown by an attitude PD through seeded roll/pitch sweeps (up to 0.4 rad,
    near the 0.52 rad bound), a yaw sweep of +-1.5 rad from a seeded yaw, a height hold, and a
    constant acceleration bias (m/s^2) added to the plant: states and the inputs flown."""
    inertia, m, g = np.array(PARAMS.drone.inertia_kg_m2), PARAMS.drone.mass_kg, PARAMS.drone.gravity_m_s2
    w, phase = rng.uniform(0.4, 1.2, 2), rng.uniform(0, 2 * math.pi, 3)
    x = MODEL.hover_state((5.0, 5.0, 2.0), psi_rad=float(rng.uniform(-3, 3)))
    psi0 = x[S.PSI]
    states, inputs = [x], []
    for n in range(periods):
        t = n * DT
        target = np.array([0.4 * math.sin(w[0] * t + phase[0]), 0.4 * math.sin(w[1] * t + phase[1]), 0.0])
        target[2] = psi0 + 1.5 * math.sin(0.2 * t + phase[2])
        e = target - x[EULER]
        e[2] = (e[2] + math.pi) % (2 * math.pi) - math.pi
        tau = inertia * (25.0 * e - 8.0 * x[S.PHI_DOT : S.PSI_DOT + 1])
        tilt = max(math.cos(x[S.PHI]) * math.cos(x[S.THETA]), 0.5)
        u = np.array([m * (g - bias[2] + 2 * (2 - x[S.Z]) - 2 * x[S.VZ]) / tilt, *tau])
        for _ in range(4):
            x = MODEL.step_rk4(x, u, DT / 4)
        x = x.copy()
        x[POS] += 0.5 * bias * DT**2
        x[VEL] += bias * DT
        states.append(x)
        inputs.append(u)
    return states, inputs


def test_the_scheduled_gain_estimates_as_the_full_ekf_on_a_manoeuvring_flight():
    """The scheduled gain (the hover linearisation's Riccati gains, rotated to the yaw) against the
    full EKF on the same observations of seeded manoeuvring flights (tilts to 0.4 rad, yaw swept,
    a constant bias, the matrix's noise; 1200 periods, 4 seeds): after 1 s the rms difference of
    the two estimates is below 0.2 of the full EKF's own rms error in every group (measured, the
    largest of the 4 seeds: position 7e-4 of it, attitude 0.023, velocity 0.16, rates 0.004, bias
    0.078; docs/robustness.md), and the scheduled filter's rms error is the full one's within 3%."""
    std = np.zeros(N_STATE)
    std[POS], std[EULER] = 0.02, math.radians(1.0)
    for seed in range(4):
        rng = np.random.default_rng(seed)
        bias = rng.uniform(-1.0, 1.0, 3)
        states, inputs = manoeuvring_flight(rng, 1200, bias)
        scheduled, full = KalmanEstimator(MODEL, DT), KalmanEstimator(MODEL, DT, KalmanSettings(gain="full"))
        y = states[0] + std * rng.standard_normal(N_STATE)
        scheduled.update(y, None), full.update(y, None)
        diff, err_full, err_sched = [], [], []
        for x, u in zip(states[1:], inputs, strict=True):
            y = x + std * rng.standard_normal(N_STATE)
            a, b = scheduled.update(y, u), full.update(y, u)
            diff.append(np.concatenate([a - b, scheduled.bias_m_s2 - full.bias_m_s2]))
            err_full.append(np.concatenate([b - x, full.bias_m_s2 - bias]))
            err_sched.append(np.concatenate([a - x, scheduled.bias_m_s2 - bias]))
        d, ef, es = (np.array(v)[20:] for v in (diff, err_full, err_sched))
        assert max(abs(s[S.PHI]) for s in states) > 0.39  # it did manoeuvre
        for group in (POS, EULER, VEL, slice(S.PHI_DOT, S.PSI_DOT + 1), BIAS):
            rms_d, rms_f = float(np.sqrt(np.mean(d[:, group] ** 2))), float(np.sqrt(np.mean(ef[:, group] ** 2)))
            assert rms_d < 0.2 * rms_f, (seed, group, rms_d, rms_f)
            assert float(np.sqrt(np.mean(es[:, group] ** 2))) == pytest.approx(rms_f, rel=0.03)


def test_the_schedule_ends_at_the_steady_gain():
    """The schedule's last gain is the steady-state gain of the hover linearisation (1e-6)."""
    kf = KalmanEstimator(MODEL, DT)
    K, _ = kf.steady_gain(MODEL.hover_state((0.0, 0.0, 0.0)), MODEL.hover_input(), iterations=4000)
    assert kf.gains is not None and 50 < len(kf.gains) < 5000
    np.testing.assert_allclose(kf.gains[-1], K, rtol=0, atol=1e-6)
    assert np.abs(kf.gains[0] - K).max() > 0.1  # the first periods' gains are not the steady one


def test_the_buffered_casadi_calls_give_the_functions_own_results_bit_for_bit():
    """The FunctionBuffer path (fixed numpy buffers) is the same arithmetic as calling the casadi
    Function: the period's state and Jacobian, and the period alone, equal to the last bit on a
    seeded family of states and inputs (so the "full" gain is the third round's EKF unchanged)."""
    rng = np.random.default_rng(21)
    kf = KalmanEstimator(MODEL, DT, KalmanSettings(gain="full"))
    for _ in range(20):
        x, (u,) = random_case(rng, 1)
        state, jac = (a.copy() for a in kf._period(x, u))
        direct_state, direct_jac = kf._period.f(x, u)
        np.testing.assert_array_equal(state, np.asarray(direct_state).ravel())
        np.testing.assert_array_equal(jac, np.asarray(direct_jac))
        np.testing.assert_array_equal(kf._period_state(x, u)[0], np.asarray(kf._period_state.f(x, u)).ravel())
