"""The safety layer (sandbox/control/safety.py): settings, filter, recovery, and closed loops on the plant."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from sandbox.control.base import ControllerInfo, Observation
from sandbox.control.lqr import HoverLQR
from sandbox.control.registry import CONTROLLERS, default_controller_name, make_controller, scenario_settings
from sandbox.control.safety import CBFQP, HitMemory, SafetyLayer, SafetySettings
from sandbox.loop import run
from sandbox.model.layout import S, make_state
from sandbox.model.quadrotor import QuadrotorModel
from sandbox.scenario import WORLDS_DIR, load_scenario
from sandbox.verdict import verdict

DT = 0.05


# ------------------------------------------------------------------------------------------------
# Helpers: controllers that misbehave on purpose, a world with one box, a recorder of modes
# ------------------------------------------------------------------------------------------------
class Fixed:
    """Returns `u` every step (None: hover thrust times `scale`) and reports `fallback`."""

    name = "fixed"

    def __init__(self, u=None, fallback=False, scale=1.0, raises=False):
        self.u, self.fallback, self.scale, self.raises = u, fallback, scale, raises
        self.resets = 0

    def reset(self, scenario):
        self.resets += 1
        self.hover = np.array([scenario.params.drone.hover_thrust_n, 0, 0, 0]) * self.scale
        self.info = ControllerInfo(fallback=self.fallback)

    def act(self, obs):
        if self.raises:
            raise RuntimeError("solver exploded")
        self.info = ControllerInfo(fallback=self.fallback, status="fb" if self.fallback else "ok")
        return self.hover.copy() if self.u is None else np.array(self.u, dtype=float)


class Rammer:
    """Flies at `speed_m_s` along `heading_rad` with the hover LQR, whatever is in the way."""

    name = "rammer"

    def __init__(self, heading_rad=0.0, speed_m_s=0.8):
        self.heading, self.speed = heading_rad, speed_m_s

    def reset(self, scenario):
        self.lqr = HoverLQR(scenario.params)
        self.z = scenario.start_xyz_m[2]
        self.info = ControllerInfo()

    def act(self, obs):
        x = obs.state
        e = np.array([math.cos(self.heading), math.sin(self.heading)])
        carrot = x[[S.X, S.Y]] + 0.3 * e
        v = self.speed * e
        return self.lqr.command(x, make_state((carrot[0], carrot[1], self.z), (0, 0, 0), (v[0], v[1], 0.0)))


def box_world(tmp_path: Path, box_xy=(5.0, 5.0), start=(2.0, 5.0), rays=4) -> Path:
    """A 10 x 10 m map with worlds/box.urdf (2 x 2 x 3 m) at box_xy and one POI far from it."""
    angles = ", ".join(str(2 * math.pi * i / rays) for i in range(rays))
    text = f"""
name = "box_test"
duration_s = 20.0
[map]
size_m = [10.0, 10.0]
floor = "{WORLDS_DIR / "floor_10x10.urdf"}"
[start]
xyz_m = [{start[0]}, {start[1]}, 1.8]
[[obstacles]]
urdf = "{WORLDS_DIR / "box.urdf"}"
position_m = [{box_xy[0]}, {box_xy[1]}, 0.0]
[[pois]]
name = "P1"
xy_m = [1.0, 1.0]
[params.sensors]
angles_rad = [{angles}]
"""
    path = tmp_path / "box_test.toml"
    path.write_text(text)
    return path


def fly(scenario, controller, duration_s, initial_state=None):
    """run() plus the layer's mode at every step."""
    modes = []
    data = run(
        scenario,
        controller,
        duration_s,
        initial_state=initial_state,
        progress=lambda k, n, row: modes.append(controller.info.extra.get("shield_mode")),
    )
    return data, modes


def obs_at(x, d, t=0.0, n_poi=5):
    return Observation(t, np.asarray(x, float), np.asarray(d, float), np.zeros(n_poi))


@pytest.fixture(scope="module")
def wall():
    return load_scenario("wall")


# ------------------------------------------------------------------------------------------------
# Settings: refused values (the python-control meta-test)
# ------------------------------------------------------------------------------------------------
STRING_OPTIONS = {
    "filter": ("cbf-qp", "none"),
    "qp_solver": ("CLARABEL",),
    "handback_reset": ("auto", "reset", "none"),
    "recovery_attitude": ("rate-limited", "lqr"),
    "filter_attitude": ("rate-limited", "lqr"),
}


@pytest.mark.parametrize("name", list(STRING_OPTIONS))
def test_every_string_option_accepts_its_values_and_refuses_others(name):
    for value in STRING_OPTIONS[name]:
        assert getattr(SafetySettings(**{name: value}), name) == value
    for bad in ("", "nope", STRING_OPTIONS[name][0].upper() + "x", 1, None):
        with pytest.raises(ValueError, match=f"SafetySettings.{name} must be one of"):
            SafetySettings(**{name: bad})


def test_every_option_is_covered_by_the_meta_test():
    """A new field must be added to a refusal check below (string or number)."""
    numeric = {f.name for f in dataclasses.fields(SafetySettings)} - set(STRING_OPTIONS) - {"recovery_weights"}
    for name in numeric:
        for bad in (math.nan, math.inf, "1.0", True):
            with pytest.raises(ValueError, match=f"SafetySettings.{name}"):
                SafetySettings(**{name: bad})
        if name != "distance_margin_m":  # the only one that may be negative
            with pytest.raises(ValueError, match=f"SafetySettings.{name}"):
                SafetySettings(**{name: -1.0})
    for name in ("memory_max_points", "max_constraints", "fallback_steps"):
        with pytest.raises(ValueError, match="integer"):
            SafetySettings(**{name: 2.5})
    with pytest.raises(ValueError, match="handback_fraction"):
        SafetySettings(handback_fraction=1.0)
    with pytest.raises(ValueError, match="recovery_weights"):
        SafetySettings(recovery_weights={"pos": 1.0})


def test_settings_are_frozen_and_from_dict_names_unknown_keys():
    with pytest.raises(dataclasses.FrozenInstanceError):
        SafetySettings().filter = "none"
    with pytest.raises(ValueError, match=r"unknown safety setting 'cbf_rate'.*did you mean 'cbf_rate_1_s'"):
        SafetySettings.from_dict({"cbf_rate": 2.0})
    assert SafetySettings.from_dict({"recovery_weights": {"pos": 3.0}}).recovery_weights.pos == 3.0


def test_registry_puts_any_controller_behind_the_layer():
    for name in CONTROLLERS:
        if name in ("nmpc", "scp_mpc", "linear_mpc"):
            continue  # heavy to build; the prefix path is the same
        c = make_controller(f"safe-{name}")
        assert isinstance(c, SafetyLayer) and c.name == f"safe-{c.inner.name}"
    c = make_controller("safe-greedy", {"hysteresis": 0.2, "safety": {"cbf_rate_1_s": 5.0}})
    assert c.inner.hysteresis == 0.2 and c.settings.cbf_rate_1_s == 5.0
    assert not isinstance(make_controller("greedy"), SafetyLayer)  # not the default
    assert isinstance(make_controller("greedy", safety=True), SafetyLayer)
    with pytest.raises(ValueError, match="unknown safety setting"):
        make_controller("safe-tsp", {"safety": {"nope": 1}})
    with pytest.raises(ValueError, match="safe-nmpc"):
        make_controller("safe-nothing")


# ------------------------------------------------------------------------------------------------
# The pieces, without the plant
# ------------------------------------------------------------------------------------------------
def test_hit_points_land_on_the_obstacle_in_the_world_frame_and_are_forgotten():
    s = SafetySettings(memory_s=1.0)
    mem = HitMemory(s, (0.0, math.pi / 2, math.pi, 3 * math.pi / 2), 12.0)
    x = make_state((3.0, 4.0, 1.8), (0.0, 0.0, 0.5))  # yawed 0.5 rad
    new = mem.update(0.0, x, [1.0, 12.0, 2.0, 12.0])  # front and back rays hit
    assert np.allclose(new, [[3 + math.cos(0.5), 4 + math.sin(0.5)], [3 - 2 * math.cos(0.5), 4 - 2 * math.sin(0.5)]])
    mem.update(0.5, x, [1.0 + 1e-3, 12.0, 12.0, 12.0])  # the same cell: merged, not doubled
    assert len(mem.points) == 2
    mem.update(1.2, x, [12.0] * 4)  # the back hit (t = 0) is forgotten, the front one (t = 0.5) kept
    assert len(mem.points) == 1 and np.allclose(mem.nearest(x[:2], 5, 3.0), new[:1], atol=1e-3)


@pytest.mark.parametrize("where", [math.nan, math.inf, 1e300])
def test_a_diverged_estimate_leaves_the_hit_memory_as_it_was(where):
    """A tumbling drone's estimate (NaN, inf, 1e300 m) places its hits nowhere: nothing is
    remembered from it, nothing warns (the grid cell of such a point is no whole number), and the
    points seen before stay."""
    import warnings

    s = SafetySettings(memory_s=5.0)
    mem = HitMemory(s, (0.0, math.pi), 12.0)
    mem.update(0.0, make_state((3.0, 4.0, 1.8)), [1.0, 12.0])
    before = mem.points.copy()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        new = mem.update(0.05, make_state((where, 4.0, 1.8)), [1.0, 2.0])
    assert new.shape == (0, 2) and np.array_equal(mem.points, before)


def test_cbf_rows_match_the_barrier_derivatives_numerically(wall):
    layer = SafetyLayer(Fixed(), SafetySettings(latency_s=0.0))
    layer.reset(wall)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(3, 7, 2)
        p, v, a = q + rng.uniform(-1.5, 1.5, 2), rng.uniform(-1, 1, 2), rng.uniform(-3, 3, 2)
        layer.memory.points, layer.memory.times = q[None, :], np.zeros(1)
        x = make_state((p[0], p[1], 1.8), vel_m_s=(v[0], v[1], 0.0))
        N, b = layer.cbf_rows(x, np.zeros(2))

        def h(t, p=p, v=v, a=a, q=q):  # this sample bound at definition, not looked up later
            return np.linalg.norm(p + v * t + 0.5 * a * t * t - q) - layer.d_safe

        eps = 1e-4
        h_dot = (h(eps) - h(-eps)) / (2 * eps)
        h_ddot = (h(eps) - 2 * h(0) + h(-eps)) / eps**2
        k = layer.settings.cbf_rate_1_s
        # n.a >= b  <=>  h_ddot + 2 k h_dot + k^2 h >= 0
        assert N[0] @ a - b[0] == pytest.approx(h_ddot + 2 * k * h_dot + k * k * h(0), abs=1e-4)


def test_qp_keeps_a_safe_acceleration_and_changes_nothing_else():
    qp = CBFQP(4, 1e4, "CLARABEL")
    N = np.array([[-1.0, 0.0]])
    a, s = qp.solve(N, np.array([1.0]), np.array([0.5, 2.0]), 5.0)  # wants +0.5 along x, needs <= -1
    assert a == pytest.approx([-1.0, 2.0], abs=1e-5) and s == pytest.approx(0.0, abs=1e-6)
    a, s = qp.solve(N, np.array([-1.0]), np.array([0.5, 2.0]), 5.0)  # already safe: unchanged
    assert a == pytest.approx([0.5, 2.0], abs=1e-5)
    a, s = qp.solve(N, np.array([9.0]), np.array([0.0, 0.0]), 5.0)  # beyond a_max: brake at a_max
    assert a[0] == pytest.approx(-5.0, abs=1e-4) and s == pytest.approx(4.0, abs=1e-3)


@pytest.mark.parametrize(
    "bad", ["a_des nan", "a_des inf", "row nan", "rhs inf", "a_max inf"], ids=lambda b: b.replace(" ", "-")
)
def test_qp_reports_failure_on_data_that_are_not_finite(bad):
    """A tumbling drone's state can overflow the rows; CVXPY refuses a non-finite parameter with
    a ValueError (seen once in a robustness run, which then ended with an error): the QP says it
    failed instead, so the layer takes its own failure path (brake along the worst normal)."""
    qp = CBFQP(4, 1e4, "CLARABEL")
    N, b, a_des, a_max = np.array([[-1.0, 0.0]]), np.array([1.0]), np.array([0.5, 2.0]), 5.0
    what, value = bad.split()
    v = {"nan": np.nan, "inf": np.inf}[value]
    if what == "a_des":
        a_des = np.array([v, 2.0])
    elif what == "row":
        N = np.array([[v, 0.0]])
    elif what == "rhs":
        b = np.array([v])
    else:
        a_max = v
    a, s = qp.solve(N, b, a_des, a_max)
    assert a is None and math.isnan(s)
    a, s = qp.solve(np.array([[-1.0, 0.0]]), np.array([1.0]), np.array([0.5, 2.0]), 5.0)  # and it still solves
    assert a == pytest.approx([-1.0, 2.0], abs=1e-5)


def test_without_obstacles_or_trouble_the_inner_input_goes_through_bit_for_bit(wall):
    inner = Fixed(u=[12.0, 0.01, -0.02, 0.0])
    layer = SafetyLayer(inner)
    layer.reset(wall)
    u = layer.act(obs_at(make_state((1, 1, 1.8)), [12.0] * 4))
    assert np.array_equal(u, [12.0, 0.01, -0.02, 0.0])
    assert layer.info.extra["shield_mode"] == "inner" and not layer.info.fallback


def test_the_realised_acceleration_points_where_the_filter_asks(wall):
    """realise(x, a): on the shared model, the drone accelerates along a within a few periods."""
    layer = SafetyLayer(Fixed())
    layer.reset(wall)
    model = QuadrotorModel(wall.params.drone)
    for a_cmd in (np.array([-3.0, 0.0]), np.array([0.0, 2.0]), np.array([2.0, -2.0])):
        x = make_state((3, 5, 1.8), vel_m_s=(1.0, 0.0, 0.0))
        for _ in range(6):
            x = model.step_rk4(x, layer.realise(x, a_cmd), DT)
        a_now = model.f(x, layer.realise(x, a_cmd))[[S.VX, S.VY]]
        assert a_now @ a_cmd / (np.linalg.norm(a_now) * np.linalg.norm(a_cmd)) > 0.95
        assert 0.5 < np.linalg.norm(a_now) / np.linalg.norm(a_cmd) < 1.5
        assert abs(x[S.Z] - 1.8) < 0.05


@pytest.mark.parametrize(
    "inner, trigger", [(Fixed(u=[np.nan, 0, 0, 0]), "nonfinite"), (Fixed(raises=True), "exception")]
)
def test_a_bad_input_starts_a_recovery_at_once(wall, inner, trigger):
    layer = SafetyLayer(inner)
    layer.reset(wall)
    u = layer.act(obs_at(make_state((1, 1, 1.8)), [12.0] * 4))
    assert np.all(np.isfinite(u)) and layer.info.extra["shield_mode"] == "recovery"
    assert layer.info.extra["shield_trigger"] == trigger and layer.info.fallback
    assert layer.info.extra[f"shield_trigger_{trigger}"] == 1


def test_fallbacks_start_a_recovery_after_fallback_steps_in_a_row(wall):
    layer = SafetyLayer(Fixed(fallback=True), SafetySettings(fallback_steps=3))
    layer.reset(wall)
    modes = []
    for k in range(4):
        layer.act(obs_at(make_state((1, 1, 1.8)), [12.0] * 4, t=k * DT))
        modes.append(layer.info.extra["shield_mode"])
    assert modes == ["inner", "inner", "recovery", "recovery"]


def test_a_fallback_outside_the_bounds_starts_the_recovery_at_once(wall):
    """Roll 0.55 rad: past bounds.tilt_rad (0.524) but inside the tilt trigger (0.624 rad), so the
    inner controller is asked; its first fallback there starts the recovery (no 3 in a row)."""
    for roll, expected in ((0.55, ["recovery", "recovery"]), (0.45, ["inner", "inner"])):
        layer = SafetyLayer(Fixed(fallback=True), SafetySettings(fallback_steps=3))
        layer.reset(wall)
        modes = []
        for k in range(2):
            layer.act(obs_at(make_state((1, 1, 1.8), (roll, 0, 0)), [12.0] * 4, t=k * DT))
            modes.append(layer.info.extra["shield_mode"])
        assert modes == expected, roll
        assert layer.info.extra["shield_trigger"] == ("fallback" if roll > 0.524 else "")


@pytest.mark.parametrize("attitude", ["rate-limited", "lqr"])
def test_the_rate_limited_recovery_levels_a_roll_of_0p6_within_the_rate_and_speed_bounds(wall, attitude):
    """On the model, from roll +-0.6 rad at rest: the rate-limited recovery keeps |Euler rates| at
    the bound (2 rad/s) and |v_xy| below 1 m/s, |v_z| below 0.5 m/s; the LQR given the target
    attitude at once levels at more than twice the rate bound."""
    b = wall.params.bounds
    model = QuadrotorModel(wall.params.drone)
    for sign in (-1.0, 1.0):
        layer = SafetyLayer(Fixed(u=[np.nan] * 4), SafetySettings(recovery_attitude=attitude))
        layer.reset(wall)
        x = make_state((3, 3, 1.8), (sign * 0.6, 0.0, 0.0))
        peak = np.zeros(3)
        for k in range(80):
            x = model.step_rk4(x, layer.act(obs_at(x, [12.0] * 4, t=k * DT)), DT)
            peak = np.maximum(peak, np.abs([x[S.PHI_DOT], np.hypot(x[S.VX], x[S.VY]), x[S.VZ]]))
        assert np.linalg.norm(x[[S.VX, S.VY, S.VZ]]) < 0.05 and abs(x[S.PHI]) < 0.02  # a hover at 4 s
        if attitude == "rate-limited":
            assert peak[0] <= b.euler_rate_rad_s + 1e-6, peak
            assert peak[1] < b.vxy_m_s and peak[2] < b.vz_m_s, peak
        else:
            assert peak[0] > 2 * b.euler_rate_rad_s, peak


@pytest.mark.parametrize(
    "x, trigger",
    [
        (make_state((1, 1, 1.8), (0.8, 0, 0)), "tilt"),
        (make_state((1, 1, 1.8), vel_m_s=(0, -1.5, 0)), "speed"),
        (make_state((1, 1, 1.2)), "altitude"),
        (make_state((1, 1, 1.8), euler_rate_rad_s=(0, 3.0, 0)), "rate"),
        (make_state((-0.5, 1, 1.8)), "map"),
    ],
)
def test_leaving_the_feasible_set_starts_a_recovery_without_asking_the_inner(wall, x, trigger):
    inner = Fixed()
    inner.act = lambda obs: pytest.fail("the inner controller was asked outside the feasible set")
    layer = SafetyLayer(inner)
    layer.reset(wall)
    layer.act(obs_at(x, [12.0] * 4))
    assert layer.info.extra["shield_mode"] == "recovery" and layer.info.extra["shield_trigger"] == trigger


def test_the_recovery_point_is_pushed_off_the_obstacle_and_into_the_band(wall):
    layer = SafetyLayer(Fixed(u=[np.nan] * 4))
    layer.reset(wall)
    x = make_state((4.6, 5.0, 2.9), vel_m_s=(0.8, 0, 0))  # 0.3 m from the wall, above the band
    layer.act(obs_at(x, [0.3, 12.0, 12.0, 12.0]))
    ref = layer._rec_ref
    assert 4.9 - ref[S.X] >= layer.d_safe + layer.settings.recovery_clearance_m - 1e-9
    assert wall.params.bounds.z_m[0] < ref[S.Z] < wall.params.bounds.z_m[1]


def test_lqr_recovery_from_roll_0p6_is_stabilising_on_the_model(wall):
    """The tilt bound (pi/6) is below 0.6 rad: the recovery must work from outside it."""
    layer = SafetyLayer(Fixed(u=[np.nan] * 4))
    layer.reset(wall)
    model = QuadrotorModel(wall.params.drone)
    rng = np.random.default_rng(0)
    for _ in range(6):
        phi, theta = rng.choice([-1, 1]) * 0.6, rng.uniform(-0.6, 0.6)
        x = make_state((3, 3, 1.8), (phi, theta, rng.uniform(-1, 1)))
        for k in range(60):
            u = layer.act(obs_at(x, [12.0] * 4, t=k * DT))
            x = model.step_rk4(x, u, DT)
        assert np.linalg.norm(x[[S.VX, S.VY, S.VZ]]) < 0.05 and max(abs(x[S.PHI]), abs(x[S.THETA])) < 0.02


# ------------------------------------------------------------------------------------------------
# Closed loops on the PyBullet plant
# ------------------------------------------------------------------------------------------------
def first_handback_s(modes):
    for k in range(1, len(modes)):
        if modes[k - 1] == "recovery" and modes[k] != "recovery":
            return k * DT
    return math.inf


def extreme_starts(seed: int, n: int):
    """Seeded extreme starts on the `wall` map (wall face at x = 4.9): (label, state)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        y = rng.uniform(3.0, 7.0)
        roll_axis = rng.integers(2)
        euler = [0.0, 0.0, 0.0]
        euler[roll_axis] = rng.choice([-1.0, 1.0]) * 0.6
        out.append((f"tilt 0.6 rad #{i}", make_state((rng.uniform(1.5, 3.5), y, 1.8), tuple(euler))))
        # 2 m/s towards the wall from 1 m (centre to face), up to 20 deg off the normal
        a = rng.uniform(-0.35, 0.35)
        out.append((f"2 m/s at 1 m #{i}", make_state((3.9, y, 1.8), (0, 0, 0), (2 * math.cos(a), 2 * math.sin(a), 0))))
        # the rotor tips 0.2 m from the wall (centre 0.575 m: a centre 0.2 m away is inside the wall)
        out.append((f"tips 0.2 m #{i}", make_state((4.9 - 0.575, y, 1.8))))
        # the centre inside d_min (0.39 m, the tips 15 mm off the wall), at rest
        out.append((f"inside d_min #{i}", make_state((4.9 - 0.39, y, 1.8))))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("which", ["safe-nmpc", "default"])
@pytest.mark.parametrize("label, x0", extreme_starts(seed=10, n=2))
def test_extreme_starts_recover_to_a_hover_without_contact_then_the_patrol_resumes(wall, label, x0, which):
    """The layer alone and the scenario's default controller (the layer inside the compensation
    and its Kalman filter, what `recon run wall` flies)."""
    name = default_controller_name(wall.controller) if which == "default" else which
    layer = make_controller(name, scenario_settings(wall.controller, name))
    data, modes = fly(wall, layer, 20.0, initial_state=x0)
    assert data.contact.sum() == 0, f"{label}: {data.contact.sum()} contact steps"
    assert data.state[:, S.Z].min() > wall.params.bounds.z_m[0] - 0.15
    handback = first_handback_s(modes)
    if "recovery" in modes:  # the hover reached (the hand-back needs it for 0.5 s) within 3 s
        assert handback <= 3.0, f"{label}: handed back at {handback} s"
    else:
        handback = 0.0
    after = data.state[round(handback / DT) :]
    assert modes[-1] in ("inner", "filter")  # the NMPC is flying again at the end
    # the verdict: a bound the start broke is its own category, recovered from within 3 s; every
    # bound holds from then on (a bound broken after the state was back inside would fail it)
    v = verdict(data)
    assert v.ok, f"{label}: {v.line()}"
    if v.start is not None:
        assert v.start["inside_s"] is not None and v.start["inside_s"] <= 3.0, f"{label}: {v.line()}"
        assert "start outside bounds" in v.line()
    pois = np.array([p.xy_m for p in wall.pois])
    gap = np.linalg.norm(after[:, None, :2] - pois[None], axis=2).min()
    assert gap < 0.5, f"{label}: closest POI approach after the hand-back {gap:.2f} m"


@pytest.mark.slow
@pytest.mark.parametrize(
    "inner",
    [Fixed(u=[np.nan] * 4), Fixed(fallback=True, scale=1.03), Fixed(raises=True)],
    ids=["nan", "fallback", "raises"],
)
def test_a_broken_inner_controller_leaves_the_drone_hovering(wall, inner):
    layer = SafetyLayer(inner)
    data, modes = fly(wall, layer, 15.0)
    st = data.state
    start = np.array(wall.start_xyz_m)
    assert data.contact.sum() == 0
    assert np.abs(st[:, :3] - start).max() < 0.3  # it holds its place (hover x 1.03 alone climbs away)
    assert np.abs(st[:, [S.PHI, S.THETA]]).max() < 0.1
    assert modes.count("recovery") > 0.6 * len(modes)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_filter_stops_a_controller_flying_straight_at_a_box(tmp_path, seed):
    rng = np.random.default_rng(seed)
    y0 = rng.uniform(4.2, 5.8)  # inside the face's span: the front ray sees the box
    scenario = load_scenario(box_world(tmp_path, start=(rng.uniform(1.5, 2.5), y0)))
    bare, _ = fly(scenario, Rammer(speed_m_s=rng.uniform(0.6, 1.0)), 12.0)
    assert bare.contact.sum() > 0  # the case is real: alone it hits the box
    data, modes = fly(scenario, SafetyLayer(Rammer(speed_m_s=rng.uniform(0.6, 1.0))), 12.0)
    assert data.contact.sum() == 0
    assert data.state[:, S.X].max() < 4.0 - 0.375  # the box face is at x = 4
    assert "filter" in modes
    assert data.state[:, S.Z].min() > scenario.params.bounds.z_m[0] - 0.15


@pytest.mark.slow
def test_lqr_recovery_from_roll_0p6_is_stabilising_on_the_plant(wall):
    layer = SafetyLayer(Fixed(u=[np.nan] * 4))
    data, _modes = fly(wall, layer, 4.0, initial_state=make_state((2, 2, 1.8), (0.6, 0, 0)))
    end = data.state[-1]
    assert np.linalg.norm(end[[S.VX, S.VY, S.VZ]]) < 0.1 and abs(end[S.PHI]) < 0.05
    assert np.abs(data.state[:, [S.X, S.Y]] - [2, 2]).max() < 0.6 and data.state[:, S.Z].min() > 1.5


def test_a_drone_turned_over_is_levelled_on_the_model(wall):
    """After a contact the drone may be upside down, where the hover LQR does not hold."""
    layer = SafetyLayer(Fixed(u=[np.nan] * 4))
    layer.reset(wall)
    model = QuadrotorModel(wall.params.drone)
    rng = np.random.default_rng(1)
    for _ in range(4):
        layer.reset(wall)
        x = make_state(
            (5, 5, 2.2),
            (rng.uniform(1.2, 3.0) * rng.choice([-1, 1]), rng.uniform(-1.2, 1.2), 0.3),
            euler_rate_rad_s=tuple(rng.uniform(-3, 3, 3)),
        )
        for k in range(100):
            x = model.step_rk4(x, layer.act(obs_at(x, [12.0] * 4, t=k * DT)), DT)
        # level, not drifting, and climbing back to the band (no floor in the model: it fell first)
        assert max(abs(x[S.PHI]), abs(x[S.THETA])) < 0.05 and np.linalg.norm(x[[S.VX, S.VY]]) < 0.1
        assert x[S.VZ] > 0.0 or abs(x[S.Z] - layer._rec_ref[S.Z]) < 0.05


@pytest.mark.slow
def test_the_blind_corner_of_four_rays_does_not_bring_the_drone_down():
    """`obstacle` with the paper's four rays: the NMPC flies diagonally into the box's corner,
    which no ray sees (docs/safety.md). The layer cannot see it either; it keeps the drone up."""
    scenario = load_scenario("obstacle", {"sensors.angles_rad": [0.0, math.pi / 2, math.pi, 3 * math.pi / 2]})
    # the old default: the paper's ray bounds, the straight-line heat, no cost-to-go, the printed
    # cooling (docs/safety.md, NMPC section)
    old = {"obstacles": "paper-rays", "heat_distance": "euclidean", "cost_to_go": "none", "heat_cold": "paper"}
    layer = make_controller("safe-nmpc", old)  # the figure
    data, modes = fly(scenario, layer, 25.0)
    assert data.state[:, S.Z].min() > scenario.params.bounds.z_m[0] - 0.15
    assert np.abs(data.state[:, [S.PHI, S.THETA]]).max() < 1.0
    assert 0 < data.contact.sum() < 20  # the corner is hit (unseen), briefly
    assert first_handback_s(modes) < 25.0 and modes[-1] in ("inner", "filter")


@pytest.mark.slow
@pytest.mark.parametrize("name", ["baseline", "tsp", "greedy", "linear_mpc", "scp_mpc", "nmpc"])
def test_where_nothing_is_wrong_the_layer_changes_nothing(name):
    """Any registered controller runs behind the layer; in an open world it flies the same inputs."""
    scenario = load_scenario("distributed")
    bare = run(scenario, make_controller(name), 8.0)
    layer = make_controller(f"safe-{name}")
    safe, modes = fly(scenario, layer, 8.0)
    assert set(modes) == {"inner"}
    np.testing.assert_array_equal(safe.u_cmd, bare.u_cmd)


def test_safe_prefix_keeps_the_scenarios_own_settings_of_the_inner_controller():
    """`recon run obstacle --controller safe-nmpc` flies the NMPC with obstacle's [controller.nmpc]
    table (its d_backoff_m), updated by a [controller.safe-nmpc] table where there is one."""
    from sandbox.control.registry import make_controller, scenario_settings
    from sandbox.scenario import load_scenario

    tables = {**load_scenario("obstacle").controller, "nmpc": {"d_backoff_m": 0.2}}
    assert scenario_settings(tables, "safe-nmpc") == scenario_settings(tables, "nmpc")
    merged = scenario_settings({**tables, "safe-nmpc": {"safety": {"latency_s": 0.2}}}, "safe-nmpc")
    assert merged["d_backoff_m"] == 0.2 and merged["safety"] == {"latency_s": 0.2}
    layer = make_controller("safe-nmpc", scenario_settings(tables, "safe-nmpc"))
    assert layer.inner.settings.d_backoff_m == 0.2


# ------------------------------------------------------------------------------------------------
# The run log records the layer's mode and time per step (sandbox/log.py, sandbox/loop.py)
# ------------------------------------------------------------------------------------------------
def test_the_log_records_the_layer_mode_and_time_of_every_step(wall, tmp_path):
    import csv

    from sandbox.log import SHIELD_MODES, load_run, save_run
    from sandbox.verdict import verdict

    # an inner controller that returns NaN for 0.5 s, then hover thrust: recovery from the first
    # step, then (calm, after min_recovery_s and handback_hold_s) the hand-back and pass-through
    class NanThenHover(Fixed):
        def act(self, obs):
            u = super().act(obs)
            return u if obs.t_s >= 0.5 - 1e-9 else np.full(4, np.nan)

    layer = SafetyLayer(NanThenHover())
    data, modes = fly(wall, layer, 2.0)
    codes = [SHIELD_MODES[m] for m in modes]
    np.testing.assert_array_equal(data.shield_mode[:-1], codes)  # the log's codes are the layer's modes
    assert data.shield_mode[-1] == SHIELD_MODES["none"]  # the final row has no step
    assert data.shield_mode[0] == SHIELD_MODES["recovery"] and data.shield_mode[-2] == SHIELD_MODES["inner"]
    n_rec = int(np.count_nonzero(data.shield_mode == SHIELD_MODES["recovery"]))
    assert n_rec == layer.counts["recovery_steps"] and 10 <= n_rec < 40  # >= 0.5 s, handed back before 2 s
    assert layer.counts["handbacks"] == 1
    np.testing.assert_array_equal(data.fallback[:-1], data.shield_mode[:-1] == SHIELD_MODES["recovery"])
    t_layer = data.shield_time_s[:-1]
    assert np.all(np.isfinite(t_layer)) and np.all(t_layer > 0) and np.all(t_layer <= data.solve_time_s[:-1])
    assert verdict(data).shield["recovery"] == n_rec and verdict(data).shield["recoveries"] == 1
    # the round trip: npz and csv
    back = load_run(save_run(data, tmp_path / "run"))
    np.testing.assert_array_equal(back.shield_mode, data.shield_mode)
    np.testing.assert_array_equal(back.shield_time_s, data.shield_time_s)
    with open(tmp_path / "run" / "trajectory.csv") as fh:
        rows = list(csv.reader(fh))
    col = rows[0].index("shield_mode")
    assert [int(float(r[col])) for r in rows[1:]] == data.shield_mode.tolist()


def test_a_bare_run_logs_no_layer_and_old_logs_load_as_bare(wall, tmp_path):
    from sandbox.log import RunData, load_run, save_run

    data = run(wall, Fixed(), 0.5)
    assert np.all(data.shield_mode == -1) and np.all(np.isnan(data.shield_time_s))
    out = save_run(data, tmp_path / "run")
    with np.load(out / "trajectory.npz") as npz:  # a log written before the shield columns existed
        old = {k: npz[k] for k in RunData.ARRAYS}
    np.savez_compressed(out / "trajectory.npz", **old)
    back = load_run(out)
    assert np.all(back.shield_mode == -1) and back.shield_mode.shape == data.t_s.shape


def test_the_shield_figure_draws_when_the_layer_acted(wall):
    from sandbox.plots.run import run_figures
    from sandbox.plots.safety import shield_figure

    data, modes = fly(wall, SafetyLayer(Fixed(u=[np.nan] * 4)), 1.0)
    fig = shield_figure(data)
    (band,) = [c for c in fig.axes[0].collections if "recovery" in c.get_label()]
    assert band.get_label() == f"recovery ({len(modes)} steps, {len(modes) * DT:.2f} s)"
    import matplotlib.pyplot as plt

    plt.close(fig)
    figs = run_figures(data)
    assert "shield" in figs
    plt.close("all")
    bare = run(wall, Fixed(), 0.2)
    figs = run_figures(bare)
    assert "shield" not in figs
    plt.close("all")
    with pytest.raises(ValueError, match="without the safety layer"):
        shield_figure(bare)


# ------------------------------------------------------------------------------------------------
# The default: a scenario's own controller flies behind the layer; a named one flies bare
# ------------------------------------------------------------------------------------------------
def test_the_scenarios_default_controller_is_behind_the_layer():
    from sandbox.control.registry import default_controller_name

    assert default_controller_name({"name": "nmpc"}) == "comp-safe-nmpc"  # the NMPC: also compensated
    assert default_controller_name({"name": "safe-tsp"}) == "safe-tsp"  # not twice
    assert default_controller_name({"name": "my_pkg.ctrl:Mine"}) == "my_pkg.ctrl:Mine"  # a spec: as given
    assert default_controller_name({}) == "safe-baseline"
    for name in load_scenario("wall").controller["name"], load_scenario("obstacle").controller["name"]:
        controller = make_controller(default_controller_name({"name": name}))
        assert isinstance(getattr(controller, "inner", controller), SafetyLayer)


def test_recon_run_flies_the_default_behind_the_layer_and_a_named_controller_bare(tmp_path, capsys):
    import json

    from sandbox.cli import main

    path = box_world(tmp_path)
    path.write_text(path.read_text() + '\n[controller]\nname = "hover"\n')
    assert main(["run", str(path), "--duration", "0.5", "--out", str(tmp_path / "a"), "--quiet", "--no-figures"]) == 0
    printed = capsys.readouterr().out
    meta = json.loads((tmp_path / "a" / "meta.json").read_text())
    assert meta["controller"].startswith("safe-")
    assert meta["verdict"]["shield"]["inner"] == 10 and meta["verdict"]["shield"]["recovery"] == 0
    assert "VERDICT: OK (safety layer: 0 filter steps, 0 recovery steps in 0 recoveries)" in printed
    cmd = ["run", str(path), "--controller", "hover", "--duration", "0.5", "--out", str(tmp_path / "b"), "--quiet"]
    assert main([*cmd, "--no-figures"]) == 0
    meta = json.loads((tmp_path / "b" / "meta.json").read_text())
    assert not meta["controller"].startswith("safe-") and "shield" not in meta["verdict"]
    assert "\nVERDICT: OK\n" in capsys.readouterr().out  # no note without the layer
