"""Latency compensation (sandbox/control/compensation.py): the predictor against the model, the
wrapper in a delayed loop, its settings, and the closed loop on the plant with one period of delay."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sandbox.control.base import ControllerInfo, Observation
from sandbox.control.compensation import CompensationSettings, DelayPredictor, LatencyCompensation
from sandbox.control.registry import is_registered, make_controller, scenario_settings
from sandbox.loop import run
from sandbox.model.layout import EULER_RATE, S, make_state
from sandbox.model.quadrotor import QuadrotorModel
from sandbox.params import paper
from sandbox.scenario import load_scenario

PARAMS = paper()
DT = PARAMS.sim.control_period_s
MODEL = QuadrotorModel(PARAMS.drone)
MG = PARAMS.drone.hover_thrust_n
#: CompensationSettings' own defaults as a table: "comp-safe-nmpc" by name starts from the
#: measured configuration (the registry), so the tests of one remedy start from none
PLAIN = dataclasses.asdict(CompensationSettings())


def random_case(rng: np.random.Generator, k: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """A state near hover in flight and k inputs around hover (seeded)."""
    x = make_state(
        pos_m=rng.uniform([1, 1, 1.5], [9, 9, 3]),
        euler_rad=rng.uniform(-0.3, 0.3, 3),
        vel_m_s=rng.uniform(-0.8, 0.8, 3),
        euler_rate_rad_s=rng.uniform(-1.0, 1.0, 3),
    )
    inputs = [np.array([MG * rng.uniform(0.7, 1.3), *rng.uniform(-0.05, 0.05, 3)]) for _ in range(k)]  # layout U
    return x, inputs


@pytest.mark.parametrize("k", [1, 2, 3])
def test_predictor_equals_the_models_k_step_prediction(k):
    """Against the shared model integrated finely (1 ms RK4) with each pending input held for
    one period, oldest first, on a seeded family of states and inputs."""
    rng = np.random.default_rng(17 + k)
    for _ in range(5):
        x, inputs = random_case(rng, k)
        pred = DelayPredictor(MODEL, DT, k, substeps=4)
        for u in inputs:
            pred.sent(u)
        reference = x
        for u in inputs:
            reference = MODEL.simulate(reference, u, DT, dt_s=1e-3)[-1]
        got = pred.predict(x)
        np.testing.assert_allclose(got, reference, rtol=0, atol=1e-6)
        # and the order matters: the inputs reversed give another state (so the check can fail)
        if k > 1:
            reversed_ref = x
            for u in inputs[::-1]:
                reversed_ref = MODEL.simulate(reversed_ref, u, DT, dt_s=1e-3)[-1]
            assert np.abs(reversed_ref - got).max() > 1e-4


def test_predictor_starts_from_the_hover_input_the_flight_computer_applies():
    """Before k inputs are sent, the queue holds [m g, 0, 0, 0]: a hovering state stays put."""
    x = MODEL.hover_state((5.0, 5.0, 2.0))
    pred = DelayPredictor(MODEL, DT, 2)
    np.testing.assert_allclose(pred.predict(x), x, rtol=0, atol=1e-12)
    u = np.array([MG * 1.2, 0.0, 0.0, 0.0])
    pred.sent(u)  # the queue is now [hover, u]
    expected = MODEL.simulate(MODEL.simulate(x, MODEL.hover_input(), DT, dt_s=1e-3)[-1], u, DT, dt_s=1e-3)[-1]
    np.testing.assert_allclose(pred.predict(x), expected, rtol=0, atol=1e-6)
    assert expected[S.VZ] > 0.3 * DT * 9.81 * 0.2  # the 20% extra thrust does climb in the second period


class Recorder:
    """A controller returning a seeded input sequence and remembering the states it was given."""

    name = "recorder"

    def __init__(self, inputs: np.ndarray):
        self.inputs, self.seen, self.info = inputs, [], ControllerInfo()

    def reset(self, scenario) -> None:
        self.seen = []

    def act(self, obs: Observation) -> np.ndarray:
        self.seen.append(np.array(obs.state))
        return self.inputs[len(self.seen) - 1]


@pytest.mark.parametrize("k", [1, 2])
def test_wrapper_gives_the_inner_controller_the_state_its_input_lands_on(k):
    """A plant that is the model with a k-period input delay: the state the inner controller sees
    at step n is the plant's true state at step n + k (the predictor is exact when the model is)."""
    rng = np.random.default_rng(5)
    n = 12
    inputs = np.array([[MG * rng.uniform(0.8, 1.2), *rng.uniform(-0.03, 0.03, 3)] for _ in range(n)])
    scenario = load_scenario("conglomerate")
    inner = Recorder(inputs)
    comp = LatencyCompensation(inner, CompensationSettings(latency_steps=k, substeps=4))
    comp.reset(scenario)
    x = make_state(pos_m=(5, 5, 2), vel_m_s=(0.3, -0.2, 0.0))
    queue = [MODEL.hover_input()] * k
    true = [x]
    for step in range(n):
        obs = Observation(t_s=step * DT, state=true[-1], distances_m=np.zeros(4), heat=np.zeros(1))
        queue.append(comp.act(obs))
        applied = queue.pop(0)
        for _ in range(4):  # the same integration as the predictor: the check is of the bookkeeping
            x = MODEL.step_rk4(x, applied, DT / 4)
        true.append(x)
    for step in range(n - k):
        np.testing.assert_allclose(inner.seen[step], true[step + k], rtol=0, atol=1e-9)
    assert np.abs(inner.seen[n - k - 1] - true[n - k - 1]).max() > 1e-3  # not the delayed state itself


def test_zero_latency_passes_the_observation_through():
    inner = Recorder(np.tile([MG, 0.0, 0.0, 0.0], (3, 1)))
    comp = LatencyCompensation(inner, CompensationSettings(latency_steps=0))
    comp.reset(load_scenario("conglomerate"))
    x = make_state(pos_m=(5, 5, 2), vel_m_s=(0.5, 0, 0))
    comp.act(Observation(0.0, x, np.zeros(4), np.zeros(1)))
    np.testing.assert_array_equal(inner.seen[0], x)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"latency_steps": -1}, "latency_steps must be an integer >= 0"),
        ({"latency_steps": 1.5}, "latency_steps must be an integer >= 0"),
        ({"latency_steps": True}, "latency_steps must be an integer >= 0"),
        ({"substeps": 0}, "substeps must be an integer >= 1"),
        ({"latency_step": 1}, "unknown compensation setting 'latency_step'.*latency_steps"),
    ],
)
def test_settings_refuse_bad_values_naming_the_field(table, message):
    with pytest.raises(ValueError, match=message):
        CompensationSettings.from_dict(table)


def test_registry_builds_the_wrapper_around_the_layered_controller():
    assert is_registered("comp-safe-nmpc") and is_registered("comp-baseline")
    assert not is_registered("comp-nonsense")
    c = make_controller("comp-safe-baseline", {"compensation": {"latency_steps": 2}})
    assert isinstance(c, LatencyCompensation) and c.settings.latency_steps == 2
    assert c.name == "comp-safe-baseline"
    tables = {"baseline": {"tolerance_m": 0.2}, "comp-baseline": {"compensation": {"latency_steps": 3}}}
    settings = scenario_settings(tables, "comp-baseline")
    assert settings == {"tolerance_m": 0.2, "compensation": {"latency_steps": 3}}
    with pytest.raises(ValueError, match="unknown compensation setting"):
        make_controller("comp-baseline", {"compensation": {"steps": 1}})


def max_rate_and_events(name: str, latency: int, duration_s: float, settings: dict | None = None):
    scenario = load_scenario("conglomerate", {"disturbances.latency.periods": latency})
    controller = make_controller(name, {**scenario_settings(scenario.controller, name), **(settings or {})})
    data = run(scenario, controller, duration_s=duration_s)
    return float(np.abs(data.state[:, EULER_RATE]).max()), int(data.contact.sum()), int(data.fallback.sum())


@pytest.mark.slow
def test_compensation_keeps_the_delayed_nmpc_within_its_rate_bounds():
    """One period of delay on conglomerate (seed 0, 3 s): the layered NMPC breaks its 2 rad/s rate
    bound (docs/robustness.md: from 0.15-0.2 s); with the compensation told k = 1, it holds it."""
    bound = PARAMS.bounds.euler_rate_rad_s
    rate, _, _ = max_rate_and_events("safe-nmpc", 1, 3.0)
    assert rate > 1.5 * bound
    rate_c, contact_c, fallbacks_c = max_rate_and_events(
        "comp-safe-nmpc", 1, 3.0, {"compensation": {**PLAIN, "latency_steps": 1}}
    )
    assert rate_c <= 1.01 * bound
    assert contact_c == 0 and fallbacks_c == 0


class Constant:
    """A controller returning the nominal hover input whatever it sees."""

    name = "constant"

    def __init__(self):
        self.info = ControllerInfo()

    def reset(self, scenario) -> None:
        pass

    def act(self, obs: Observation) -> np.ndarray:
        return MODEL.hover_input()


def hover_on_a_scaled_mass(settings: CompensationSettings, scale: float, seconds: float = 3.0):
    """The wrapper around a controller commanding the nominal hover, flying the shared model with
    mass x scale and the wrapper's k-period delay from a hover at (5, 5, 2): (wrapper, vz per
    period)."""
    k = int(settings.latency_steps)
    plant = QuadrotorModel(dataclasses.replace(PARAMS.drone, mass_kg=PARAMS.drone.mass_kg * scale))
    comp = LatencyCompensation(Constant(), settings)
    comp.reset(load_scenario("conglomerate"))
    x = MODEL.hover_state((5.0, 5.0, 2.0))
    queue = [MODEL.hover_input()] * k
    vz = []
    for step in range(round(seconds / DT)):
        queue.append(comp.act(Observation(step * DT, x, np.zeros(4), np.zeros(1))))
        for _ in range(4):
            x = plant.step_rk4(x, queue[0], DT / 4)
        queue.pop(0)
        vz.append(x[S.VZ])
    return comp, vz


@pytest.mark.parametrize("scale", [0.8, 0.9, 1.2])
@pytest.mark.parametrize("k", [0, 1])
def test_bias_observer_converges_to_the_mass_mismatch_bias_and_the_plant_hovers(scale, k):
    """Plant: the shared model with mass x scale (and a k-period delay). The inner controller
    commands the nominal hover thrust m g; at the observer's fixed point the offset thrust
    m (g - d) holds the plant, which needs m s g: d = g (1 - s), and the plant stops sinking."""
    g = PARAMS.drone.gravity_m_s2
    comp, vz = hover_on_a_scaled_mass(CompensationSettings(latency_steps=k, bias_observer=True), scale)
    expected = g * (1.0 - scale)
    assert comp.bias_m_s2 == pytest.approx(expected, rel=0.005)
    # the plant's vertical acceleration is gone: over the last second vz changes by < 5 mm/s
    # (without the observer by |g (1/s - 1)| x 1 s, 1.6-2.5 m/s)
    assert abs(vz[-1] - vz[-21]) < 0.005
    assert comp.info.extra["comp_bias_m_s2"] == comp.bias_m_s2


def test_bias_observer_refuses_bad_settings():
    for table, message in (
        ({"bias_observer": 1}, "bias_observer must be true or false"),
        ({"bias_gain": 0.0}, r"bias_gain must be a number in \(0, 1\]"),
        ({"bias_gain": 1.5}, r"bias_gain must be a number in \(0, 1\]"),
        ({"bias_max_m_s2": float("inf")}, "bias_max_m_s2 must be a finite number > 0"),
        ({"bias_max_m_s2": -1.0}, "bias_max_m_s2 must be a finite number > 0"),
        ({"horizontal_observer": "yes"}, "horizontal_observer must be true or false"),
        ({"horizontal_gain": 0.0}, r"horizontal_gain must be a number in \(0, 1\] or None"),
        ({"bias_init": "last"}, "bias_init"),
        ({"speed_backoff_m_s": -0.1}, "speed_backoff_m_s must be a finite number >= 0"),
        ({"tilt_backoff_rad": float("nan")}, "tilt_backoff_rad must be a finite number >= 0"),
    ):
        with pytest.raises(ValueError, match=message):
            CompensationSettings.from_dict(table)


@pytest.mark.slow
def test_bias_observer_keeps_the_lighter_drone_within_its_speed_bound():
    """Mass -20% on conglomerate (seed 0, 8 s): the layered NMPC passes its planar speed bound by
    more than the verdict's 1 % tolerance (docs/robustness.md: from 0.55 s; by less since the
    layer's yaw-last desaturation, measured there); with the bias observer it holds it, without
    a fallback."""
    overrides = {"disturbances.mismatch.mass_scale": 0.8}

    def fly(name: str, settings: dict):
        scenario = load_scenario("conglomerate", overrides)
        controller = make_controller(name, {**scenario_settings(scenario.controller, name), **settings})
        data = run(scenario, controller, duration_s=8.0)
        speed = float(np.abs(data.state[:, [S.VX, S.VY]]).max())
        return speed, int(data.fallback.sum()), controller, scenario.params.bounds.vxy_m_s

    speed, _, _, bound = fly("safe-nmpc", {})
    assert speed > 1.01 * bound  # the verdict's tolerance (sandbox/verdict.py): a broken bound
    speed_c, fallbacks_c, controller, _ = fly("comp-safe-nmpc", {"compensation": {**PLAIN, "bias_observer": True}})
    assert speed_c <= 1.01 * bound and fallbacks_c == 0
    assert controller.bias_m_s2 == pytest.approx(PARAMS.drone.gravity_m_s2 * 0.2, rel=0.01)


@pytest.mark.parametrize(
    ("extra", "pattern"),
    [
        (["--set", "nmpc.compensation.latency_steps=1"], "--set needs CONTROLLER.key=value with CONTROLLER one of"),
        (["--set", "comp-safe-nmpc=1"], "--set needs CONTROLLER.key=value"),
        (["--set", "comp-safe-nmpc.compensation.latency_steps=-1"], "latency_steps must be an integer >= 0"),
    ],
)
def test_robustness_cli_refuses_bad_controller_settings_in_one_line(extra, pattern, capsys, tmp_path, monkeypatch):
    from sandbox.cli import main
    from sandbox.cli.common import EXIT_USER_ERROR

    monkeypatch.chdir(tmp_path)
    argv = ["robustness", "conglomerate", "--controllers", "comp-safe-nmpc", "--kinds", "delay", "--duration", "0.1"]
    status = main(argv + extra)
    err = capsys.readouterr().err.strip().splitlines()
    assert status == EXIT_USER_ERROR and len(err) == 1 and pattern in err[0], err


def test_robustness_passes_controller_settings_to_every_cell():
    from sandbox.robustness import merge_settings, robustness

    base = {"safety": {"d_safe_m": 0.5}, "horizon": 10}
    assert merge_settings(base, {"safety": {"memory_s": 2.0}, "compensation": {"latency_steps": 1}}) == {
        "safety": {"d_safe_m": 0.5, "memory_s": 2.0},
        "horizon": 10,
        "compensation": {"latency_steps": 1},
    }
    with pytest.raises(ValueError, match="settings given for controller 'nmpc', which is not flown"):
        robustness(["conglomerate"], ["baseline"], ["delay"], controller_settings={"nmpc": {}})
    with pytest.raises(ValueError, match="latency_steps must be an integer >= 0"):  # before flying
        robustness(
            ["conglomerate"],
            ["comp-baseline"],
            ["delay"],
            controller_settings={"comp-baseline": {"compensation": {"latency_steps": -1}}},
        )
    settings = {"comp-baseline": {"compensation": {"latency_steps": 1}}}
    result = robustness(["conglomerate"], ["comp-baseline"], ["delay"], duration_s=0.5, controller_settings=settings)
    assert result.controller_settings == settings
    assert [c.error for c in result.cells] == [None, None] and all(c.contact_steps == 0 for c in result.cells)


def test_a_non_finite_prediction_gives_the_inner_controller_the_observed_state():
    """A tumbling drone can overflow the RK4 prediction; the inner controller then gets the
    observed state (finite) and the event is counted, instead of a NaN reaching its solver."""
    inner = Recorder(np.tile([MG, 0.0, 0.0, 0.0], (2, 1)))
    comp = LatencyCompensation(inner, CompensationSettings(latency_steps=1))
    comp.reset(load_scenario("conglomerate"))
    x = make_state(pos_m=(5, 5, 2), euler_rate_rad_s=(1e200, -1e200, 1e200))
    with np.errstate(all="ignore"):
        assert not np.all(np.isfinite(comp.predictor.predict(x)))
        comp.act(Observation(0.0, x, np.zeros(4), np.zeros(1)))
    np.testing.assert_array_equal(inner.seen[0], x)
    assert comp.info.extra["comp_nonfinite_predictions"] == 1


@pytest.mark.parametrize("k", [0, 1])
def test_a_non_finite_inner_input_is_a_hover_fallback_not_a_nan(k):
    """An inner controller (a safety layer after a tumble) that returns NaN torques: the wrapper
    returns the hover input it assumes lands (finite, so the run goes on), flags that period as
    a fallback (a run of them is the verdict's fallback cascade) and counts it; the next finite
    input passes through again, unflagged."""
    bad = np.array([21.9, np.nan, np.nan, np.nan])
    inner = Recorder(np.array([[MG, 0.0, 0.0, 0.0], bad, [MG, 0.01, 0.0, 0.0]]))
    comp = LatencyCompensation(inner, CompensationSettings(latency_steps=k))
    comp.reset(load_scenario("conglomerate"))
    x = make_state(pos_m=(5, 5, 2))
    flags, counts, out = [], [], []
    for i in range(3):
        out.append(comp.act(Observation(0.05 * i, x, np.full(4, 3.0), np.zeros(5))))
        flags.append(comp.info.fallback)
        counts.append(comp.info.extra["comp_nonfinite_inputs"])
    np.testing.assert_array_equal(out[1], [comp.predictor.model.drone.hover_thrust_n, 0.0, 0.0, 0.0])
    assert flags == [False, True, False] and counts == [0, 1, 1]
    np.testing.assert_array_equal(out[2], [MG, 0.01, 0.0, 0.0])


# --- the horizontal force estimate (horizontal_observer) ------------------------------------------
@dataclasses.dataclass(frozen=True)
class HookSettings:
    known_acceleration: bool = False


class HookedHover:
    """A hover LQR at a fixed point with a known-acceleration hook (as the NMPC's): it holds the
    attitude whose thrust cancels the known acceleration, so with the true one it hovers at the
    point, and with none the drag's force pushes it off by F / (its position gain)."""

    name = "hooked-hover"

    def __init__(self, p_ref_m=(5.0, 5.0, 2.0)):
        from sandbox.control.lqr import HoverLQR

        self.settings = HookSettings()
        self.known_acceleration_m_s2 = np.zeros(3)
        self.lqr = HoverLQR(PARAMS)
        self.p_ref = np.array(p_ref_m)
        self.info = ControllerInfo()

    def reset(self, scenario) -> None:
        pass

    def act(self, obs: Observation) -> np.ndarray:
        g = PARAMS.drone.gravity_m_s2
        d = self.known_acceleration_m_s2
        # psi = 0: R e3 = [cos(phi) sin(theta), -sin(phi), cos(phi) cos(theta)]
        x_ref = make_state(pos_m=self.p_ref, euler_rad=(np.arcsin(d[1] / g), np.arctan(-d[0] / g), 0.0))
        return self.lqr.command(obs.state, x_ref)


def fly_in_drag(comp, wind_m_s, seconds: float = 8.0, c: float = 0.3, p0=(5.0, 5.0, 2.0)):
    """The shared model plus a linear drag c (w - v) (the plant's law, sandbox/sim/plant.py), 4
    RK4 steps per period with the force held over each; returns the last state and the drag
    force at the end (N)."""
    m = PARAMS.drone.mass_kg
    w = np.asarray(wind_m_s, float)
    x = MODEL.hover_state(p0)
    comp.reset(load_scenario("conglomerate"))
    h = DT / 4
    force = np.zeros(3)
    for step in range(round(seconds / DT)):
        u = comp.act(Observation(step * DT, x, np.zeros(4), np.zeros(1)))
        for _ in range(4):
            force = c * (w - x[S.VX : S.VZ + 1])
            x = MODEL.step_rk4(x, u, h)
            x[S.X : S.Z + 1] += 0.5 * force / m * h**2
            x[S.VX : S.VZ + 1] += force / m * h
    return x, force


@pytest.mark.parametrize("wind", [(2.0, 0.0, 0.0), (-1.0, 1.5, 0.0)])
def test_horizontal_observer_estimates_the_drag_force_and_removes_the_hover_offset(wind):
    """Constant wind w, linear drag F = c (w - v), c = 0.3 N s/m: at steady hover (v = 0) the
    estimate equals F / m = c w / m within 1% and the hover offset goes to zero (< 1 mm), where
    without the observer the drag holds the drone off its point (measured below: > 2 cm)."""
    m = PARAMS.drone.mass_kg
    inner = HookedHover()
    comp = LatencyCompensation(inner, CompensationSettings(horizontal_observer=True, bias_observer=True))
    x, force = fly_in_drag(comp, wind)
    expected = 0.3 * np.asarray(wind)[:2] / m
    np.testing.assert_allclose(comp.horizontal_bias_m_s2, expected, rtol=0.01)
    np.testing.assert_allclose(force[:2] / m, expected, rtol=0.01)  # it is at rest: F = c w
    assert inner.settings.known_acceleration  # the wrapper switched the hook on
    np.testing.assert_allclose(inner.known_acceleration_m_s2[:2], comp.horizontal_bias_m_s2)
    offset = np.linalg.norm(x[[S.X, S.Y]] - inner.p_ref[:2])
    assert offset < 1e-3
    assert comp.info.extra["comp_bias_x_m_s2"] == pytest.approx(expected[0], rel=0.01)

    bare = LatencyCompensation(HookedHover(), CompensationSettings())
    x_bare, _ = fly_in_drag(bare, wind)
    assert np.linalg.norm(x_bare[[S.X, S.Y]] - inner.p_ref[:2]) > 0.02


def test_horizontal_observer_refuses_a_chain_without_the_hook():
    comp = LatencyCompensation(Constant(), CompensationSettings(horizontal_observer=True))
    with pytest.raises(ValueError, match="horizontal_observer needs a controller with a known-acceleration hook"):
        comp.reset(load_scenario("conglomerate"))


def test_the_nmpc_model_adds_the_known_acceleration_exactly():
    """The NMPC's stage function with the hook's parameters set to d is the one without, plus
    d dt on the velocities and d dt^2 / 2 on the positions (nothing else moves: the model's
    position and velocity feed back into nothing but the rays' and heats' rates, which d moves
    through the positions only)."""
    from sandbox.control.nmpc import NMPCSettings
    from sandbox.control.ocp import nmpc_ocp
    from sandbox.model.layout import ZetaLayout

    scenario = load_scenario("conglomerate")
    layout = ZetaLayout(n_d=len(PARAMS.sensors.angles_rad), n_xi=len(scenario.pois))
    ocp = nmpc_ocp(scenario.params, layout, NMPCSettings(known_acceleration=True))
    lay = ocp.model.params
    assert lay.accel.stop - lay.accel.start == 3 and lay.psi_ray == lay.size - 1
    rng = np.random.default_rng(4)
    x, (u,) = random_case(rng, 1)
    zeta = np.concatenate([x, np.full(layout.n_d, 5.0), np.full(layout.n_xi, 0.3)])
    q = np.zeros(lay.size)
    q[lay.poi] = lay.pack_poi(scenario.poi_gains())
    d = np.array([0.4, -0.3, 0.2])
    q_d = q.copy()
    q_d[lay.accel] = d
    z0 = np.asarray(ocp.model.F(zeta, u, q)).ravel()
    z1 = np.asarray(ocp.model.F(zeta, u, q_d)).ravel()
    dt = ocp.model.dt_s
    np.testing.assert_allclose(z1[S.VX : S.VZ + 1] - z0[S.VX : S.VZ + 1], d * dt, atol=1e-9)
    np.testing.assert_allclose(z1[S.X : S.Z + 1] - z0[S.X : S.Z + 1], 0.5 * d * dt**2, atol=1e-9)
    np.testing.assert_allclose(z1[S.PHI : S.PSI + 1], z0[S.PHI : S.PSI + 1], atol=1e-12)
    np.testing.assert_allclose(z1[S.PHI_DOT : S.PSI_DOT + 1], z0[S.PHI_DOT : S.PSI_DOT + 1], atol=1e-12)


def test_bias_init_first_takes_the_first_innovation_whole():
    """bias_init "first": after one period the estimate is the bias the plant showed under the
    hover thrust m g (mass x 1.2: g (1/1.2 - 1)) to 0.5%; "zero" takes bias_gain (0.3) of it."""
    g = PARAMS.drone.gravity_m_s2
    plant = QuadrotorModel(dataclasses.replace(PARAMS.drone, mass_kg=PARAMS.drone.mass_kg * 1.2))
    for init, share in (("first", 1.0), ("zero", 0.3)):
        comp = LatencyCompensation(Constant(), CompensationSettings(bias_observer=True, bias_init=init))
        comp.reset(load_scenario("conglomerate"))
        x = MODEL.hover_state((5.0, 5.0, 2.0))
        for step in range(2):
            u = comp.act(Observation(step * DT, x, np.zeros(4), np.zeros(1)))
            for _ in range(4):
                x = plant.step_rk4(x, u, DT / 4)
        assert comp.bias_m_s2 == pytest.approx(share * g * (1 / 1.2 - 1), rel=0.005)


def fly_case(name: str, overrides: dict, settings: dict, seconds: float):
    scenario = load_scenario("conglomerate", overrides)
    controller = make_controller(name, {**scenario_settings(scenario.controller, name), **settings})
    return run(scenario, controller, duration_s=seconds), controller, scenario.params.bounds


#: the remedies of docs/robustness.md's matrix (k = 0)
REMEDIES = {"bias_observer": True, "horizontal_observer": True, "speed_backoff_m_s": 0.05, "bias_gain": 0.6}


@pytest.mark.slow
def test_the_horizontal_estimate_and_back_off_hold_the_speed_bound_in_the_wind():
    """The issue's wind (2 m/s + 1 m/s gusts) on conglomerate, 8 s, seed 0: the layered NMPC
    passes its planar speed bound (1.026 m/s in these 8 s; 1.04 m/s over 120 s, docs/robustness.md); with the
    estimate in its model and the 0.05 m/s back-off it stays below the bound itself, and the
    estimate at the end is the drag / m the plant logged (its mean over the last 0.25 s, within
    0.1 m/s^2 of about 0.47)."""
    from sandbox.robustness import case_overrides

    data, _, b = fly_case("safe-nmpc", case_overrides("wind"), {}, 8.0)
    # broken as the verdict counts it: by more than 1% of the bound's span, 2 vxy
    assert np.abs(data.state[:, [S.VX, S.VY]]).max() > 1.02 * b.vxy_m_s
    data, controller, b = fly_case(
        "comp-safe-nmpc", case_overrides("wind"), {"compensation": {**PLAIN, **REMEDIES}}, 8.0
    )
    assert np.abs(data.state[:, [S.VX, S.VY]]).max() <= b.vxy_m_s
    assert int(data.contact.sum()) == 0 and int(data.fallback.sum()) == 0
    last = data.t_s[:-1] >= 7.75
    drag = data.extras["dist_wind_force_n"][:-1][last, 0] / PARAMS.drone.mass_kg
    assert abs(controller.horizontal_bias_m_s2[0] - float(np.mean(drag))) < 0.1


@pytest.mark.slow
def test_the_first_innovation_removes_the_heavier_drones_start_up_sink():
    """Mass +20% on conglomerate, 2 s: the NMPC's start dives to -0.598 m/s without an observer,
    -0.522 m/s with the observer starting at 0 (bias_init "zero", bias_gain 0.3) against the
    0.5 m/s bound; starting from the first measured bias it stays within the bound."""
    over = {"disturbances.mismatch.mass_scale": 1.2}
    bound = PARAMS.bounds.vz_m_s
    data, _, _ = fly_case(
        "comp-safe-nmpc", over, {"compensation": {**PLAIN, "bias_observer": True, "bias_init": "zero"}}, 2.0
    )
    assert data.state[:, S.VZ].min() < -1.03 * bound
    data, _, _ = fly_case("comp-safe-nmpc", over, {"compensation": {**PLAIN, "bias_observer": True}}, 2.0)
    assert data.state[:, S.VZ].min() >= -bound


# -- latency_steps = "auto": the delay identified from the flight ----------------------------------


class TiltTracker:
    """An attitude PD tracking a seeded tilt target (roll, pitch within +-0.25 rad, a new one
    every 0.5 s from the start, as a tour's waypoints change) and holding the height: the torque
    steps are the excitation the identification needs."""

    name = "tilt-tracker"

    def __init__(self, seed: int):
        self.targets = np.random.default_rng(seed).uniform(-0.25, 0.25, (200, 2))
        self.info = ControllerInfo()

    def reset(self, scenario) -> None:
        pass

    def act(self, obs: Observation) -> np.ndarray:
        x, t = obs.state, obs.t_s
        target = self.targets[int(t / 0.5)]
        inertia = np.array(PARAMS.drone.inertia_kg_m2)
        e = np.array([target[0] - x[S.PHI], target[1] - x[S.THETA], -x[S.PSI]])
        tau = inertia * (12.0 * e - 5.0 * x[EULER_RATE])
        tilt = max(np.cos(x[S.PHI]) * np.cos(x[S.THETA]), 0.5)
        fz = PARAMS.drone.mass_kg * (9.81 + 2.0 * (2.0 - x[S.Z]) - 2.0 * x[S.VZ]) / tilt
        return np.array([fz, *tau])


def fly_delayed_model(comp, k: int, seed: int, periods: int, mass_scale: float = 1.0, lag_s: float = 0.0):
    """The shared model as the plant (mass x mass_scale), the input applied k periods late (hover
    until then) through a first-order rotor lag of lag_s (per 1/4-period substep), observed with
    the matrix's noise (2 cm, 1 deg; seeded). Returns the identified k after each period."""
    rng = np.random.default_rng(100 + seed)
    plant = QuadrotorModel(dataclasses.replace(PARAMS.drone, mass_kg=PARAMS.drone.mass_kg * mass_scale))
    x = MODEL.hover_state((5.0, 5.0, 2.0))
    queue = [MODEL.hover_input()] * k
    applied = MODEL.hover_input()
    alpha = 1.0 - np.exp(-DT / 4 / lag_s) if lag_s > 0 else 1.0
    std = np.zeros(12)
    std[:3], std[3:6] = 0.02, np.radians(1.0)
    ks = []
    for step in range(periods):
        y = x + std * rng.standard_normal(12)
        queue.append(comp.act(Observation(step * DT, y, np.zeros(4), np.zeros(1))))
        command = queue.pop(0)
        for _ in range(4):
            applied = applied + alpha * (command - applied)
            x = plant.step_rk4(x, applied, DT / 4)
        ks.append(comp.predictor.k)
    return np.array(ks)


@pytest.mark.parametrize("k", [0, 1, 2, 3])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_auto_latency_finds_the_plants_delay_and_never_leaves_it(k, seed):
    """The shared model with a k-period delay, mass +20%, the matrix's observation noise and a
    10 ms rotor lag, flown by the tilt-tracking PD through the wrapper with latency_steps = "auto"
    (seeded targets): the identified k equals the true k from period 11 + k to the end of 30 s,
    without a switch once there; on the undelayed plant it never switches. (Period 11 + k is the
    one after the second target's torque lands, at 0.5 s + k dt: the first target's torque step
    alone can fall short of the evidence threshold, |G delta tau| / sigma < z = 6 in one period,
    and the next periods add little, since the tracking error changes little while the delayed
    input lands.)"""
    comp = LatencyCompensation(TiltTracker(seed), CompensationSettings(latency_steps="auto", estimator="kalman"))
    comp.reset(load_scenario("conglomerate"))
    ks = fly_delayed_model(comp, k, seed, periods=600, mass_scale=1.2, lag_s=0.01)
    assert np.all(ks[11 + k :] == k), (np.flatnonzero(ks != k)[-5:], comp.identifier.switches)
    switches = comp.identifier.switches
    assert (switches[-1][2] if switches else 0) == k and all(to != k for _, _, to in switches[:-1])
    assert all(frm < to for _, frm, to in switches)  # only up: never back down through a wrong k


def test_auto_latency_keeps_zero_for_an_input_between_two_delays():
    """A first-order rotor lag of 30 ms on the undelayed plant gives an input about halfway
    between u_t and u_{t-1} (the period-mean of the lag's step response is 0.51 of the step):
    neither candidate explains the rates decisively better, so the margin keeps k = 0 (seeds 0-2,
    30 s); the residual energy ratio stays above the margin."""
    for seed in range(3):
        comp = LatencyCompensation(TiltTracker(seed), CompensationSettings(latency_steps="auto", estimator="kalman"))
        comp.reset(load_scenario("conglomerate"))
        ks = fly_delayed_model(comp, 0, seed, periods=600, lag_s=0.03)
        assert np.all(ks == 0), comp.identifier.switches
        assert comp.identifier.energy[1] > comp.identifier.settings.margin * comp.identifier.energy[0]


def test_auto_latency_never_switches_without_excitation():
    """A hover with the matrix's noise (the candidates' inputs coincide): no evidence accrues."""
    comp = LatencyCompensation(Constant(), CompensationSettings(latency_steps="auto", estimator="kalman"))
    comp.reset(load_scenario("conglomerate"))
    ks = fly_delayed_model(comp, 1, 0, periods=400)
    assert np.all(ks == 0) and np.abs(np.diff(comp.identifier.energy)).max() < 1e-9


def test_the_evidence_threshold_is_the_normal_quantile_squared():
    """z^2 with z = Phi^-1(1 - p): 36.0 at p = 1e-9 (z = 6.0), 9.0 at p = 1.35e-3 (z = 3)."""
    from sandbox.control.estimation import LatencyIdentificationSettings

    assert LatencyIdentificationSettings().evidence_threshold == pytest.approx(35.9, abs=0.1)
    assert LatencyIdentificationSettings(false_alarm_per_period=1.3499e-3).evidence_threshold == pytest.approx(
        9.0, rel=1e-3
    )


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"latency_steps": "automatic"}, r'latency_steps must be an integer >= 0 or "auto"'),
        ({"latency_steps": "auto"}, r'latency_steps = "auto" weighs the Kalman filter'),
        ({"latency_identification": {"max_step": 2}}, r"unknown latency identification setting 'max_step'"),
        ({"latency_identification": {"max_steps": 0}}, r"max_steps must be an integer >= 1"),
        ({"latency_identification": {"margin": 1.0}}, r"margin must be a number in \(0, 1\)"),
        ({"latency_identification": {"false_alarm_per_period": 0.0}}, r"false_alarm_per_period must be a number"),
        ({"latency_identification": {"memory_s": -1}}, r"memory_s must be a finite number > 0"),
        ({"latency_identification": {"persistence": True}}, r"persistence must be an integer >= 1"),
    ],
)
def test_auto_latency_settings_refuse_bad_values_naming_the_field(table, message):
    with pytest.raises(ValueError, match=message):
        CompensationSettings.from_dict(table)


def test_every_latency_identification_setting_refuses_a_string():
    """python-control's meta-test: each field refuses a string."""
    from sandbox.control.estimation import LatencyIdentificationSettings

    for f in dataclasses.fields(LatencyIdentificationSettings):
        with pytest.raises(ValueError, match=f"LatencyIdentificationSettings.{f.name}"):
            LatencyIdentificationSettings(**{f.name: "1"})


def _k_by_period(switches: list[tuple[int, int, int]], periods: int) -> np.ndarray:
    """The identified k after each period from the identifier's (period, from, to) switches."""
    ks = np.zeros(periods, dtype=int)
    for period, _, to in switches:
        ks[period - 1 :] = to
    return ks


@pytest.mark.slow
@pytest.mark.parametrize("world", ["conglomerate", "wall", "arena", "corridor-1", "pillars-2"])
def test_auto_latency_on_the_plant_finds_the_delay_with_the_other_disturbances_on(world, tmp_path):
    """The default controller (comp-safe-nmpc, latency_steps = "auto") on the PyBullet plant with
    the matrix's wind (2 m/s + 1 m/s gusts), mass +20%, observation noise (2 cm, 1 deg) and a
    10 ms rotor lag, and a delay of k = 0, 1, 2 periods, 6 s, seeds 0 and 1, on three paper
    scenarios and two generated worlds: the identified k equals k from period k on (the NMPC's
    first torques are evidence enough, docs/robustness.md), and on the undelayed plant it never
    switches."""
    from sandbox import worldgen
    from sandbox.robustness import case_overrides

    if "-" in world:
        kind, seed = world.split("-")
        world = str(worldgen.write_world(worldgen.layout(kind, int(seed), "conglomerate"), tmp_path))
    for k in (0, 1, 2):
        overrides = {
            **case_overrides("all"),
            "disturbances.latency.periods": k,
            "disturbances.actuators.rotor_lag_s": 0.01,
        }
        for seed in (0, 1):
            scenario = load_scenario(world, overrides)
            name = "comp-safe-nmpc"
            controller = make_controller(name, scenario_settings(scenario.controller, name))
            data = run(scenario, controller, duration_s=6.0, seed=seed)
            ks = _k_by_period(controller.identifier.switches, len(data.t_s) - 1)
            assert np.all(ks[k:] == k), (world, k, seed, controller.identifier.switches)


def test_the_default_controller_is_the_measured_compensation_with_the_delay_identified():
    """A scenario naming the NMPC flies comp-safe-nmpc, built as CompensationSettings.measured("auto")
    around the layered NMPC; a table's keys override it one by one; other comp- names start from
    CompensationSettings' own defaults (their controllers have no known-acceleration hook)."""
    from sandbox.control.registry import default_controller_name
    from sandbox.control.safety import SafetyLayer

    name = default_controller_name(load_scenario("conglomerate").controller)
    assert name == "comp-safe-nmpc"
    c = make_controller(name)
    assert c.settings == CompensationSettings.measured("auto") and isinstance(c.inner, SafetyLayer)
    told = make_controller(name, {"compensation": {"latency_steps": 1}}).settings
    assert told == dataclasses.replace(CompensationSettings.measured("auto"), latency_steps=1)
    assert make_controller("comp-baseline").settings == CompensationSettings()
    assert default_controller_name({"name": "baseline"}) == "safe-baseline"


@dataclasses.dataclass(frozen=True)
class _HookSettings:
    known_acceleration: bool = False


class ModelHover:
    """An inner controller with the NMPC's known-acceleration hook: it returns the thrust that
    holds its own model (the nominal drone plus the known acceleration a) level, m (g - a_z),
    as an NMPC asked to hover plans it."""

    name = "model-hover"

    def __init__(self):
        self.settings = _HookSettings()
        self.known_acceleration_m_s2 = np.zeros(3)
        self.info = ControllerInfo()

    def reset(self, scenario) -> None:
        self.known_acceleration_m_s2 = np.zeros(3)

    def act(self, obs: Observation) -> np.ndarray:
        g = PARAMS.drone.gravity_m_s2
        return np.array([PARAMS.drone.mass_kg * (g - self.known_acceleration_m_s2[2]), 0.0, 0.0, 0.0])


@pytest.mark.parametrize("estimator", ["observer", "kalman"])
@pytest.mark.parametrize("scale", [0.8, 1.2])
@pytest.mark.parametrize("k", [0, 1])
def test_vertical_bias_in_the_model_makes_the_planned_hover_thrust_s_times_m_g(scale, k, estimator):
    """vertical_bias = "model": the plant is the shared model with mass x s (and a k-period
    delay); the estimate goes to the inner controller's model, which then plans the hover thrust
    the plant needs, s m g (within 0.5%), and the wrapper sends it unchanged (no offset): the plant
    stops sinking. With "thrust" the inner controller keeps planning m g and the offset adds the
    rest, so the sent thrust is the same s m g (the two are the same at hover)."""
    plant = QuadrotorModel(dataclasses.replace(PARAMS.drone, mass_kg=PARAMS.drone.mass_kg * scale))
    sent_by_mode = {}
    for mode in ("model", "thrust"):
        inner = ModelHover()
        settings = CompensationSettings(latency_steps=k, bias_observer=True, vertical_bias=mode, estimator=estimator)
        comp = LatencyCompensation(inner, settings)
        comp.reset(load_scenario("conglomerate"))
        x = MODEL.hover_state((5.0, 5.0, 2.0))
        queue = [MODEL.hover_input()] * k
        vz, planned = [], []
        for step in range(100):  # 5 s
            u = comp.act(Observation(step * DT, x, np.zeros(4), np.zeros(1)))
            planned.append(inner.act(Observation(step * DT, x, np.zeros(4), np.zeros(1)))[0])
            queue.append(u)
            for _ in range(4):
                x = plant.step_rk4(x, queue[0], DT / 4)
            queue.pop(0)
            vz.append(x[S.VZ])
        assert abs(vz[-1] - vz[-21]) < 0.005  # no vertical acceleration left over the last second
        sent_by_mode[mode] = u[0]
        if mode == "model":
            assert planned[-1] == pytest.approx(scale * MG, rel=0.005)
            assert u[0] == planned[-1]  # no thrust offset
        else:
            assert planned[-1] == pytest.approx(MG, rel=1e-9)  # the hook's z stays 0
    assert sent_by_mode["model"] == pytest.approx(sent_by_mode["thrust"], rel=0.005)
    assert sent_by_mode["model"] == pytest.approx(scale * MG, rel=0.005)


@pytest.mark.parametrize("estimator", ["observer", "kalman"])
@pytest.mark.parametrize("scale", [0.8, 1.2])
@pytest.mark.parametrize("k", [0, 1])
def test_vertical_bias_as_a_mass_scale_scales_the_thrust_by_s(scale, k, estimator):
    """vertical_bias = "mass": the plant is the shared model with mass x s (and a k-period delay).
    The bias d_z measured with the thrust f flown is f_z (1/s - 1) / m, so s_hat = f_z / (f_z +
    m d_z) converges to s (within 0.5%); the inner controller keeps planning the nominal m g (the
    hook's z is 0, and so are its x, y: at level hover the mass error has no planar part) and the
    plant gets s_hat m g, which holds it."""
    plant = QuadrotorModel(dataclasses.replace(PARAMS.drone, mass_kg=PARAMS.drone.mass_kg * scale))
    inner = ModelHover()
    settings = CompensationSettings(
        latency_steps=k, bias_observer=True, horizontal_observer=True, vertical_bias="mass", estimator=estimator
    )
    comp = LatencyCompensation(inner, settings)
    comp.reset(load_scenario("conglomerate"))
    x = MODEL.hover_state((5.0, 5.0, 2.0))
    queue = [MODEL.hover_input()] * k
    vz = []
    for step in range(100):  # 5 s
        u = comp.act(Observation(step * DT, x, np.zeros(4), np.zeros(1)))
        queue.append(u)
        for _ in range(4):
            x = plant.step_rk4(x, queue[0], DT / 4)
        queue.pop(0)
        vz.append(x[S.VZ])
    assert abs(vz[-1] - vz[-21]) < 0.005
    assert comp.thrust_scale == pytest.approx(scale, rel=0.005)
    assert comp.info.extra["comp_thrust_scale"] == comp.thrust_scale
    np.testing.assert_allclose(inner.known_acceleration_m_s2, 0.0, atol=0.01 * 9.81)
    assert u[0] == pytest.approx(scale * MG, rel=0.005)


def test_vertical_bias_refuses_unknown_values_listing_the_allowed_ones():
    with pytest.raises(ValueError, match=r"vertical_bias.*'thrust'.*'model'.*'mass'"):
        CompensationSettings.from_dict({"vertical_bias": "input"})
    with pytest.raises(ValueError, match=r"vertical_bias"):
        CompensationSettings.from_dict({"vertical_bias": True})


def test_vertical_bias_in_the_model_needs_the_hook():
    comp = LatencyCompensation(Constant(), CompensationSettings(bias_observer=True, vertical_bias="model"))
    with pytest.raises(ValueError, match='vertical_bias = "model" needs a controller with a known-acceleration hook'):
        comp.reset(load_scenario("conglomerate"))


@pytest.mark.slow
@pytest.mark.parametrize("scale", [0.8, 1.2])
def test_the_default_reads_the_plants_mass_scale_in_flight(scale):
    """The default controller (the measured configuration, vertical_bias = "mass") flying its tour
    on conglomerate with the plant's mass x s, 4 s: from 1 s on, while the NMPC's thrust and tilt
    change, s_hat stays within 0.5% of s (measured: within 0.14%), as f_z / (f_z + m d_z) is exact
    for a mass error at any thrust; the start holds the vertical speed bound."""
    scenario = load_scenario("conglomerate", {"disturbances.mismatch.mass_scale": scale})
    controller = make_controller("comp-safe-nmpc", scenario_settings(scenario.controller, "comp-safe-nmpc"))
    assert controller.settings.vertical_bias == "mass"
    scales: list[float] = []
    act = controller.act

    def recording_act(obs):
        u = act(obs)
        scales.append(controller.thrust_scale)
        return u

    controller.act = recording_act
    data = run(scenario, controller, duration_s=4.0)
    after_1_s = np.array(scales[int(1.0 / DT) :])
    np.testing.assert_allclose(after_1_s, scale, rtol=0.005)
    assert np.abs(data.state[:, S.VZ]).max() <= 1.01 * PARAMS.bounds.vz_m_s
