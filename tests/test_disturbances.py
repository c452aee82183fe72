"""Disturbances (sandbox/sim/disturbances.py) against theory, their settings, logs and replay.

Closed-loop checks fly the `hover` LQR (holds the start pose) on `conglomerate`: cheap, and
its steady state is what the theory speaks about (force balance, whatever the controller).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import stats

from sandbox.control.registry import make_controller
from sandbox.log import load_run, save_run
from sandbox.loop import run
from sandbox.model.layout import POS, VEL, S, U, make_input, make_state
from sandbox.params import paper
from sandbox.scenario import ScenarioError, load_scenario
from sandbox.sim import disturbances as dist
from sandbox.sim.disturbances import Disturbances, DisturbanceSettings
from sandbox.sim.mixer import Mixer
from sandbox.sim.plant import Plant

PARAMS = paper()
DRONE = PARAMS.drone
MG = DRONE.hover_thrust_n
C_DRAG = DRONE.drag_coefficient_n_s_m
DT = PARAMS.sim.control_period_s

#: Every kind on at once (no solve-time latency: it reads the wall clock).
ALL_ON = {
    "disturbances.wind.mean_m_s": [2.0, -1.0, 0.0],
    "disturbances.wind.gust_std_m_s": 1.0,
    "disturbances.wind.gust_time_constant_s": 2.0,
    "disturbances.mismatch.mass_scale": 1.1,
    "disturbances.mismatch.inertia_scale": 0.9,
    "disturbances.mismatch.arm_scale": 1.05,
    "disturbances.mismatch.rotor_max_scale": 0.95,
    "disturbances.actuators.rotor_lag_s": 0.03,
    "disturbances.actuators.thrust_noise_std_n": 0.05,
    "disturbances.estimation.position_std_m": 0.01,
    "disturbances.estimation.attitude_std_rad": 0.005,
    "disturbances.estimation.velocity_std_m_s": 0.01,
    "disturbances.estimation.euler_rate_std_rad_s": 0.01,
    "disturbances.estimation.position_bias_m": [0.01, 0.0, -0.01],
    "disturbances.latency.periods": 1,
}


def fly(overrides: dict, duration_s: float = 10.0, seed: int = 0, controller: str = "hover"):
    scenario = load_scenario("conglomerate", overrides)
    return run(scenario, make_controller(controller), duration_s=duration_s, seed=seed)


def logs_equal(a, b) -> bool:
    same = all(np.array_equal(getattr(a, n), getattr(b, n), equal_nan=True) for n in a.ARRAYS if n != "solve_time_s")
    return (
        same
        and a.extras.keys() == b.extras.keys()
        and all(np.array_equal(a.extras[k], b.extras[k], equal_nan=True) for k in a.extras)
    )


# -- settings -------------------------------------------------------------------------------------
def test_defaults_are_off_and_every_key_is_listed():
    settings = DisturbanceSettings()
    assert not settings.active
    assert not any(getattr(settings, kind).active for kind in dist.KINDS)
    assert dist.keys() == [f"{k}.{f.name}" for k in dist.KINDS for f in dataclasses.fields(getattr(settings, k))]


#: One refused value per key (wrong type for every key; out of range where a range exists).
BAD_VALUES = {
    "wind.mean_m_s": ([1.0, 2.0], "needs 3 numbers"),
    "wind.gust_std_m_s": (-0.1, "must be >= 0"),
    "wind.gust_time_constant_s": (0.0, "must be positive"),
    "mismatch.mass_scale": (0.0, "must be positive"),
    "mismatch.inertia_scale": (-1.0, "must be positive"),
    "mismatch.arm_scale": (0.0, "must be positive"),
    "mismatch.rotor_max_scale": (-2.0, "must be positive"),
    "actuators.rotor_lag_s": (-0.01, "must be >= 0"),
    "actuators.thrust_noise_std_n": (-1.0, "must be >= 0"),
    "estimation.position_std_m": (-1.0, "must be >= 0"),
    "estimation.attitude_std_rad": (-1.0, "must be >= 0"),
    "estimation.velocity_std_m_s": (-1.0, "must be >= 0"),
    "estimation.euler_rate_std_rad_s": (-1.0, "must be >= 0"),
    "estimation.position_bias_m": (0.1, "needs a value like"),
    "estimation.attitude_bias_rad": ([0, 0], "needs 3 numbers"),
    "estimation.velocity_bias_m_s": ("fast", "needs a value like"),
    "estimation.euler_rate_bias_rad_s": ([0, 0, 0, 0], "needs 3 numbers"),
    "latency.periods": (1.5, "needs a whole number"),
    "latency.solve_time": (1, "needs a value like False"),
}


def test_every_key_has_a_refused_value():
    assert sorted(BAD_VALUES) == sorted(dist.keys())


@pytest.mark.parametrize("key", sorted(BAD_VALUES))
def test_every_key_refuses_a_bad_value_naming_the_key(key):
    value, problem = BAD_VALUES[key]
    with pytest.raises(ScenarioError, match=rf"override 'disturbances\.{key}'.*{problem}"):
        load_scenario("conglomerate", {f"disturbances.{key}": value})


@pytest.mark.parametrize("key", [k for k in dist.keys() if not k.endswith("solve_time")])
def test_every_numeric_key_refuses_nan(key):
    current = dist.override(DisturbanceSettings(), {})
    kind, _, name = key.partition(".")
    size = (
        len(getattr(getattr(current, kind), name))
        if key.endswith(("_m_s", "_m", "_rad", "_rad_s")) and isinstance(getattr(getattr(current, kind), name), tuple)
        else 0
    )
    value = [math.nan] * size if size else math.nan
    with pytest.raises(ScenarioError, match=rf"disturbances\.{key}.*must be finite"):
        load_scenario("conglomerate", {f"disturbances.{key}": value})


@pytest.mark.parametrize(
    ("key", "suggestion"),
    [
        ("disturbances.wind.mean", "disturbances.wind.mean_m_s"),
        ("disturbances.wnd.gust_std_m_s", "disturbances.wind.gust_std_m_s"),
        ("disturbances.latency.period", "disturbances.latency.periods"),
    ],
)
def test_unknown_override_suggests_the_closest_key(key, suggestion):
    with pytest.raises(ScenarioError, match=rf"unknown disturbance '{key}' \(did you mean '{suggestion}'\?\)"):
        load_scenario("conglomerate", {key: 1.0})


def _world_with(tmp_path, table: str):
    """conglomerate.toml with `table` appended, written into tmp_path (its floor path made absolute)."""
    source = load_scenario("conglomerate").source
    text = source.read_text().replace('floor = "', f'floor = "{source.parent}/') + "\n" + table
    path = tmp_path / "disturbed.toml"
    path.write_text(text)
    return path


def test_toml_table_is_read_and_overrides_apply_after_it(tmp_path):
    path = _world_with(
        tmp_path, "[disturbances.wind]\nmean_m_s = [1, 2, 0]\ngust_std_m_s = 0.5\n[disturbances.latency]\nperiods = 2\n"
    )
    sc = load_scenario(path, {"disturbances.latency.periods": 3})
    assert sc.disturbances.wind.mean_m_s == (1.0, 2.0, 0.0) and sc.disturbances.wind.gust_std_m_s == 0.5
    assert sc.disturbances.latency.periods == 3 and sc.disturbances.active


@pytest.mark.parametrize(
    ("table", "expected"),
    [
        ("[disturbances.wnd]\nmean_m_s = [1, 0, 0]\n", r"disturbances\.wnd: unknown key 'wnd'.*did you mean 'wind'"),
        (
            "[disturbances.wind]\nmean_ms = [1, 0, 0]\n",
            r"disturbances\.wind\.mean_ms: unknown key 'mean_ms'.*did you mean 'mean_m_s'",
        ),
        ("[disturbances.mismatch]\nmass_scale = -1\n", r"disturbances\.mismatch\.mass_scale: .*must be positive"),
        ("[disturbances]\nwind = 3\n", r"disturbances\.wind: expected a table"),
    ],
)
def test_toml_table_refuses_unknown_keys_and_bad_values(tmp_path, table, expected):
    with pytest.raises(ScenarioError, match=expected):
        load_scenario(_world_with(tmp_path, table))


# -- nothing changes when off -----------------------------------------------------------------------
def test_table_of_zeros_flies_bit_for_bit_the_undisturbed_run():
    plain = fly({}, duration_s=3.0)
    zeros = fly({"disturbances.wind.mean_m_s": [0, 0, 0], "disturbances.mismatch.mass_scale": 1.0}, duration_s=3.0)
    assert logs_equal(plain, zeros) and plain.extras == {} and "disturbances" not in plain.meta


# -- wind -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("wind", [(2.0, 0.0, 0.0), (-1.0, 1.5, 0.0), (0.5, 0.0, 0.3)])
def test_open_loop_drift_in_constant_wind_follows_the_drag_law(wind):
    """Exact hover thrust, no wind force at rest at t = 0: m dv/dt = c (w - v), so
    v(t) = w (1 - exp(-c t / m)) and the drag force decays as c w exp(-c t / m)."""
    w = np.array(wind)
    t_end, n = 2.0, 480
    with Plant(PARAMS) as plant:
        plant.reset(make_state(pos_m=(5, 5, 2)))
        forces = []
        for _ in range(n):
            forces.append(plant.step(make_input(MG, (0, 0, 0)), 1, wind_m_s=w).wind_force_n)
        v = plant.state()[VEL]
    tau = DRONE.mass_kg / C_DRAG
    np.testing.assert_allclose(v, w * (1 - math.exp(-t_end / tau)), rtol=2e-3, atol=1e-6)
    np.testing.assert_allclose(forces[0], C_DRAG * w, rtol=1e-12)
    np.testing.assert_allclose(forces[-1], C_DRAG * w * math.exp(-t_end / tau), rtol=5e-3, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("wind", [(2.0, 0.0, 0.0), (0.0, -1.5, 0.0)])
def test_hover_in_constant_wind_balances_the_configured_drag(wind):
    """Steady hover in a constant wind: the body is at rest, so the drag is c w, and the rotors'
    horizontal force (measured from the tilt the plant flies and the thrust it applied) cancels it."""
    w = np.array(wind)
    data = fly({"disturbances.wind.mean_m_s": list(wind)}, duration_s=20.0)
    last = data.t_s >= 15.0
    last[-1] = False  # the final row has no input
    force = data.extras["dist_wind_force_n"][last].mean(axis=0)
    np.testing.assert_allclose(force, C_DRAG * w, rtol=0.01, atol=2e-3)
    phi, theta, psi = (data.state[last, i] for i in (S.PHI, S.THETA, S.PSI))
    fz = data.u_applied[last, U.FZ]
    # horizontal thrust R e3 f_z (ZYX Euler), averaged
    fx = fz * (np.cos(psi) * np.sin(theta) * np.cos(phi) + np.sin(psi) * np.sin(phi))
    fy = fz * (np.sin(psi) * np.sin(theta) * np.cos(phi) - np.cos(psi) * np.sin(phi))
    np.testing.assert_allclose([fx.mean(), fy.mean()], -C_DRAG * w[:2], rtol=0.02, atol=3e-3)
    np.testing.assert_allclose(data.extras["dist_wind_m_s"][last], np.tile(w, (last.sum(), 1)))


def test_gusts_have_the_configured_std_and_correlation_time():
    settings = dist.override(
        DisturbanceSettings(), {"wind.gust_std_m_s": 1.5, "wind.gust_time_constant_s": 0.5, "wind.mean_m_s": [1, 0, 0]}
    )
    d = Disturbances(settings, PARAMS, seed=4)
    w = np.array([d.wind_m_s() for _ in range(20000)])
    gust = w - np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(gust.std(axis=0), 1.5, rtol=0.05)
    lag1 = [np.corrcoef(gust[:-1, i], gust[1:, i])[0, 1] for i in range(3)]
    np.testing.assert_allclose(lag1, math.exp(-DT / 0.5), atol=0.01)


# -- model mismatch -------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("scale", [0.8, 1.2, 1.07])
def test_mass_scale_changes_the_hover_thrust_by_the_same_factor(scale):
    data = fly({"disturbances.mismatch.mass_scale": scale}, duration_s=15.0)
    last = (data.t_s >= 10.0) & np.isfinite(data.u_applied[:, U.FZ])
    assert data.u_applied[last, U.FZ].mean() / MG == pytest.approx(scale, rel=2e-3)
    assert np.abs(data.state[last][:, VEL]).max() < 0.01  # it did settle


@pytest.mark.parametrize("scale", [0.8, 1.25])
def test_arm_scale_scales_the_roll_torque_the_body_feels(scale):
    """The flight computer mixes with the nominal arm; the rotors act through the plant's."""
    nominal = paper()
    plant_params = dist.plant_params(nominal, dist.override(DisturbanceSettings(), {"mismatch.arm_scale": scale}))
    tau = 0.05
    rates = []
    for params, command in ((nominal, None), (plant_params, nominal.drone)):
        with Plant(params, command_drone=command) as plant:
            plant.reset(make_state(pos_m=(5, 5, 2)))
            report = plant.step(make_input(MG, (tau, 0, 0)), 6)
            rates.append(plant.state()[S.PHI_DOT])
            assert report.u_applied[U.TAU_PHI] == pytest.approx(tau * (1.0 if command is None else scale), rel=1e-9)
    assert rates[1] / rates[0] == pytest.approx(scale, rel=1e-3)


def test_mismatch_keeps_the_nominal_rotor_limit_unless_scaled():
    settings = dist.override(DisturbanceSettings(), {"mismatch.mass_scale": 1.2, "mismatch.rotor_max_scale": 0.9})
    plant = dist.plant_params(PARAMS, settings).drone
    assert plant.mass_kg == pytest.approx(1.2 * DRONE.mass_kg)
    assert plant.rotor_max_n() == pytest.approx(0.9 * DRONE.rotor_max_n())


# -- latency --------------------------------------------------------------------------------------
@pytest.mark.parametrize("k", [1, 2, 3])
def test_delay_of_k_periods_shifts_the_applied_input_by_k_steps(k):
    data = fly({"disturbances.latency.periods": k}, duration_s=2.0, controller="baseline")
    n = len(data.t_s) - 1  # the final row has no input
    u_cmd, u_plant = data.u_cmd[:n], data.extras["dist_u_plant"][:n]
    np.testing.assert_array_equal(u_plant[k:], u_cmd[:-k])
    np.testing.assert_array_equal(u_plant[:k], np.tile([MG, 0, 0, 0], (k, 1)))
    mixer = Mixer(DRONE)
    expected = np.array([mixer.apply_limits(u)[0] for u in u_cmd[:-k]])
    np.testing.assert_allclose(data.u_applied[k:n], expected, rtol=0, atol=1e-12)
    assert not np.allclose(u_cmd[k:], u_cmd[:-k])  # the commands do change, so the shift is seen


def test_solve_time_latency_holds_the_previous_input_for_the_measured_time():
    settings = dist.override(DisturbanceSettings(), {"latency.solve_time": True})
    d = Disturbances(settings, PARAMS, seed=0)
    u1, u2 = np.array([13.0, 0, 0, 0]), np.array([14.0, 0.1, 0, 0])
    previous, now, held = d.delay(u1, solve_time_s=0.010)
    assert held == math.ceil(0.010 * PARAMS.sim.physics_hz) == 3 and now is not None
    np.testing.assert_array_equal(previous, [MG, 0, 0, 0])
    previous, now, held = d.delay(u2, solve_time_s=1 / PARAMS.sim.physics_hz)
    assert held == 1
    np.testing.assert_array_equal(previous, u1)
    np.testing.assert_array_equal(now, u2)


# -- actuators ------------------------------------------------------------------------------------
@pytest.mark.parametrize("lag_steps", [6, 12, 36])
def test_rotor_lag_step_response_reaches_63_percent_at_one_time_constant(lag_steps):
    """A thrust step from hover to 1.5 m g: each rotor reaches 1 - 1/e of the step after tau;
    the body's vertical speed is the integral of the lagged thrust (checked against the law)."""
    hz = PARAMS.sim.physics_hz
    tau = lag_steps / hz
    with Plant(PARAMS, rotor_lag_s=tau) as plant:
        plant.reset(make_state(pos_m=(5, 5, 2)))
        plant.step(make_input(1.5 * MG, (0, 0, 0)), lag_steps)
        reached = (plant.rotor_thrusts_n.sum() - MG) / (0.5 * MG)
        vz = plant.state()[S.VZ]
    assert reached == pytest.approx(1 - math.exp(-1), rel=1e-9)
    # the lag updates each rotor before each physics step and Bullet's semi-implicit Euler step
    # adds a dt to vz: vz = (g / 2) dt sum_j (1 - e^(-j / N)), the right Riemann sum of the
    # continuous (g / 2) tau / e
    steps = np.arange(1, lag_steps + 1)
    expected = 0.5 * DRONE.gravity_m_s2 / hz * np.sum(1 - np.exp(-steps / lag_steps))
    assert vz == pytest.approx(expected, rel=1e-6)


@pytest.mark.slow
def test_thrust_noise_has_the_configured_std_on_the_collective_thrust():
    std = 0.2
    data = fly({"disturbances.actuators.thrust_noise_std_n": std}, duration_s=20.0)
    n = len(data.t_s) - 1
    noise = data.u_applied[:n, U.FZ] - data.u_cmd[:n, U.FZ]  # the sum of four rotors' noise
    lo, hi = _chi2_band(n, 2 * std)
    assert lo < noise.std(ddof=1) < hi


# -- estimation -----------------------------------------------------------------------------------
def _chi2_band(n: int, sigma: float, p: float = 1e-4) -> tuple[float, float]:
    """The (1 - p) band of a sample std of n normal draws of std sigma."""
    df = n - 1
    return sigma * math.sqrt(stats.chi2.ppf(p / 2, df) / df), sigma * math.sqrt(stats.chi2.ppf(1 - p / 2, df) / df)


@pytest.mark.slow
def test_observation_noise_has_the_configured_std_and_bias():
    std_pos, std_att = 0.02, math.radians(1.0)
    bias = [0.03, -0.02, 0.01]
    data = fly(
        {
            "disturbances.estimation.position_std_m": std_pos,
            "disturbances.estimation.attitude_std_rad": std_att,
            "disturbances.estimation.velocity_bias_m_s": bias,
        },
        duration_s=20.0,
    )
    err = data.extras["dist_observed_minus_true"]
    n = len(err)
    for block, sigma in ((POS, std_pos), (slice(S.PHI, S.PSI + 1), std_att)):
        lo, hi = _chi2_band(n, sigma)
        assert np.all((lo < err[:, block].std(axis=0, ddof=1)) & (err[:, block].std(axis=0, ddof=1) < hi))
        assert np.all(np.abs(err[:, block].mean(axis=0)) < 4 * sigma / math.sqrt(n))
    np.testing.assert_allclose(err[:, VEL], np.tile(bias, (n, 1)), atol=1e-12)


def test_the_log_keeps_the_true_state_the_controller_sees_the_biased_one():
    """A position bias b: the hover LQR holds the *observed* start, so the true drone sits at
    start - b, and that is what the log records."""
    b = np.array([0.2, -0.1, 0.15])
    data = fly({"disturbances.estimation.position_bias_m": list(b)}, duration_s=15.0)
    start = np.array(load_scenario("conglomerate").start_xyz_m)
    np.testing.assert_allclose(data.state[-1, POS], start - b, atol=5e-3)
    np.testing.assert_allclose(
        data.extras["dist_observed_minus_true"][:, POS], np.tile(b, (len(data.t_s), 1)), atol=1e-12
    )


# -- replay ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_same_seed_same_disturbances_same_log_bit_for_bit(tmp_path):
    a = fly(ALL_ON, duration_s=4.0, seed=7, controller="baseline")
    b = fly(ALL_ON, duration_s=4.0, seed=7, controller="baseline")
    other = fly(ALL_ON, duration_s=4.0, seed=8, controller="baseline")
    assert logs_equal(a, b) and not logs_equal(a, other)
    assert set(a.extras) == set(dist.LOG_ARRAYS) and a.meta["disturbances"]["latency"]["periods"] == 1
    loaded = load_run(save_run(a, tmp_path / "run"))
    assert logs_equal(a, loaded)
    for name, width in dist.LOG_ARRAYS.items():
        assert loaded.extras[name].shape == (len(a.t_s), width)


def test_each_kind_draws_from_its_own_stream():
    """Turning estimation noise on does not change the gusts' draws (one Generator per kind)."""
    wind = {"wind.gust_std_m_s": 1.0}
    alone = Disturbances(dist.override(DisturbanceSettings(), wind), PARAMS, seed=3)
    both = Disturbances(
        dist.override(DisturbanceSettings(), {**wind, "estimation.position_std_m": 0.1}), PARAMS, seed=3
    )
    for _ in range(20):
        both.observe(np.zeros(12))
        np.testing.assert_array_equal(alone.wind_m_s(), both.wind_m_s())


def test_a_plant_too_heavy_for_its_rotors_flies_and_falls_as_a_failure():
    """The plant is physics: a mismatch that leaves it too heavy to lift (mass x 3, the rotors
    lift 2 m g) is flown, and falls, and the verdict says so; it is not refused like a model whose
    own rotors cannot lift it, which no controller could be designed for."""
    from sandbox.verdict import verdict

    data = fly({"disturbances.mismatch.mass_scale": 3.0}, duration_s=2.0)
    v = verdict(data)
    assert not v.ok and "contact" in v.codes  # it lands on the floor
    assert data.state[-1, S.Z] < 0.5 and data.state[:, S.VZ].min() < -2.0
    with pytest.raises(ScenarioError, match=r"drone.rotor_thrust_max_n leaves at most 8 N .* cannot hold up"):
        load_scenario("conglomerate", {"drone.rotor_thrust_max_n": 2.0})
