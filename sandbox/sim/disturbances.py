"""Disturbances and model mismatch: what the plant does that the controllers' model does not.

A scenario's `[disturbances]` table (or `--set disturbances.<kind>.<field>=value`) fills a
`DisturbanceSettings`; every field is off by default, and with the table absent nothing in the
plant or the loop changes (the trajectory is bit-identical to a run without this module).
The controllers always keep the scenario's nominal `Params`: only the plant is changed.

Kinds, and where `Simulation` (sandbox/sim/simulation.py) applies them:

- `wind` (plant, each physics step): a world-frame wind velocity w = mean + gust, held over a
  control period; the gust is a first-order Gauss-Markov process per axis,

      g_{k+1} = a g_k + s sqrt(1 - a^2) n_k,   a = exp(-dt / tau),  n_k ~ N(0, I),

  stationary with std s (gust_std_m_s) and correlation time tau (gust_time_constant_s), started
  from its stationary distribution. The body feels a linear drag force through PyBullet,
  F = c (w - v) (c = drone.drag_coefficient_n_s_m, v the body's world velocity), only while wind
  is enabled: the undisturbed plant stays drag-free like the paper's model.
- `mismatch` (plant construction): the plant's mass, inertia, arm length and rotor thrust limit
  are the nominal ones times a scale. The flight computer's mixer keeps the nominal arm (the
  rotor thrusts are computed with the nominal allocation, then clipped to the plant's rotor
  limit and applied through the plant's arm), so an arm scale s scales the roll and pitch
  torques the drone feels by s.
- `actuators` (plant, each physics step): a first-order lag of each rotor thrust towards its
  commanded value, f += (1 - exp(-dt / tau)) (f_cmd - f), exact for a held command; and
  Gaussian noise of std thrust_noise_std_n on each rotor's command, drawn once per control
  period, before the clip to [0, rotor limit].
- `estimation` (between plant and controller): the state the controller observes is the true
  state plus white Gaussian noise (std per group) plus a constant bias; the log keeps the true
  state and records observed - true.
- `latency` (between controller and plant): the plant receives the command of k control periods
  earlier (the nominal hover input [m g, 0, 0, 0] until k commands exist); with solve_time on,
  the previous plant input is also held for the measured solve time (rounded up to physics
  steps) at the start of each period. The measured solve time is wall-clock, so a run with
  solve_time on is not bit-for-bit reproducible; everything else is.

Seeds: one numpy Generator per random kind, from SeedSequence([run seed, stream]) with a fixed
stream per kind (STREAMS), so turning one disturbance on does not change another's draws, and
the ray sensors' generator (seeded with the run seed alone) is untouched.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sandbox.model.layout import EULER, EULER_RATE, N_INPUT, N_STATE, POS, VEL, S, U
from sandbox.options import settings_class
from sandbox.params import InvalidParameter, Params, replace_fields

#: SeedSequence stream of each random disturbance (never renumber: it would change the draws).
STREAMS = {"wind": 1, "actuators": 2, "estimation": 3}

Vector3 = tuple[float, float, float]
_ZERO3: Vector3 = (0.0, 0.0, 0.0)


def _check_nonnegative(section: str, obj: Any, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value >= 0:
            raise InvalidParameter(f"disturbances.{section}.{name} must be >= 0, got {value}")


def _check_positive(section: str, obj: Any, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value > 0:
            raise InvalidParameter(f"disturbances.{section}.{name} must be positive, got {value}")


@settings_class
@dataclass(frozen=True)
class WindSettings:
    """Mean wind plus Gauss-Markov gusts, applied as linear drag on the body."""

    mean_m_s: Vector3 = _ZERO3  # mean wind velocity, world frame (x, y, z), m/s
    gust_std_m_s: float = 0.0  # stationary std of each gust component (x, y, z), m/s
    gust_time_constant_s: float = 1.0  # correlation time tau of the gusts, s

    @property
    def active(self) -> bool:
        return any(v != 0.0 for v in self.mean_m_s) or self.gust_std_m_s > 0.0

    def validate(self) -> None:
        _check_nonnegative("wind", self, ("gust_std_m_s",))
        _check_positive("wind", self, ("gust_time_constant_s",))


@settings_class
@dataclass(frozen=True)
class MismatchSettings:
    """Plant parameters as multiples of the nominal ones the controllers assume (1 = nominal)."""

    mass_scale: float = 1.0  # plant mass / nominal drone.mass_kg
    inertia_scale: float = 1.0  # plant inertia / nominal drone.inertia_kg_m2 (all three axes)
    arm_scale: float = 1.0  # plant arm length / nominal drone.arm_m
    rotor_max_scale: float = 1.0  # plant rotor thrust limit / nominal drone.rotor_max_n()

    @property
    def active(self) -> bool:
        return any(getattr(self, f.name) != 1.0 for f in dataclasses.fields(self))

    def validate(self) -> None:
        _check_positive("mismatch", self, tuple(f.name for f in dataclasses.fields(self)))


@settings_class
@dataclass(frozen=True)
class ActuatorSettings:
    """Rotor dynamics the controllers do not model."""

    rotor_lag_s: float = 0.0  # first-order time constant of each rotor's thrust, s (0: instant)
    thrust_noise_std_n: float = 0.0  # std of the noise on each rotor's thrust command, N

    @property
    def active(self) -> bool:
        return self.rotor_lag_s > 0.0 or self.thrust_noise_std_n > 0.0

    def validate(self) -> None:
        _check_nonnegative("actuators", self, ("rotor_lag_s", "thrust_noise_std_n"))


@settings_class
@dataclass(frozen=True)
class EstimationSettings:
    """Noise and bias on the state the controller observes (layout S groups)."""

    position_std_m: float = 0.0  # std of the noise on x, y, z, m
    attitude_std_rad: float = 0.0  # std on phi, theta, psi, rad
    velocity_std_m_s: float = 0.0  # std on vx, vy, vz, m/s
    euler_rate_std_rad_s: float = 0.0  # std on the Euler-angle rates, rad/s
    position_bias_m: Vector3 = _ZERO3  # constant offset on x, y, z, m
    attitude_bias_rad: Vector3 = _ZERO3  # constant offset on phi, theta, psi, rad
    velocity_bias_m_s: Vector3 = _ZERO3  # constant offset on vx, vy, vz, m/s
    euler_rate_bias_rad_s: Vector3 = _ZERO3  # constant offset on the Euler-angle rates, rad/s

    STD_FIELDS = ("position_std_m", "attitude_std_rad", "velocity_std_m_s", "euler_rate_std_rad_s")
    BIAS_FIELDS = ("position_bias_m", "attitude_bias_rad", "velocity_bias_m_s", "euler_rate_bias_rad_s")

    @property
    def active(self) -> bool:
        return any(getattr(self, n) > 0 for n in self.STD_FIELDS) or any(
            v != 0.0 for n in self.BIAS_FIELDS for v in getattr(self, n)
        )

    def std(self) -> np.ndarray:
        """The noise std of each state entry (N_STATE,), layout S."""
        out = np.zeros(N_STATE)
        for block, name in zip((POS, EULER, VEL, EULER_RATE), self.STD_FIELDS, strict=True):
            out[block] = getattr(self, name)
        return out

    def bias(self) -> np.ndarray:
        """The bias of each state entry (N_STATE,), layout S."""
        out = np.zeros(N_STATE)
        for block, name in zip((POS, EULER, VEL, EULER_RATE), self.BIAS_FIELDS, strict=True):
            out[block] = getattr(self, name)
        return out

    def validate(self) -> None:
        _check_nonnegative("estimation", self, self.STD_FIELDS)


@settings_class
@dataclass(frozen=True)
class LatencySettings:
    """Delay between the controller's command and the plant."""

    periods: int = 0  # the plant gets the command of this many control periods earlier
    solve_time: bool = False  # also hold the previous input for the measured solve time

    @property
    def active(self) -> bool:
        return self.periods > 0 or self.solve_time

    def validate(self) -> None:
        if self.periods < 0:
            raise InvalidParameter(f"disturbances.latency.periods must be >= 0, got {self.periods}")


@settings_class
@dataclass(frozen=True)
class DisturbanceSettings:
    """Every disturbance of a run, by kind (`[disturbances.<kind>]` tables); all off by default."""

    wind: WindSettings = field(default_factory=WindSettings)
    mismatch: MismatchSettings = field(default_factory=MismatchSettings)
    actuators: ActuatorSettings = field(default_factory=ActuatorSettings)
    estimation: EstimationSettings = field(default_factory=EstimationSettings)
    latency: LatencySettings = field(default_factory=LatencySettings)

    @property
    def active(self) -> bool:
        """True when any kind is on (else the plant and the loop run exactly as without it)."""
        return any(getattr(self, kind).active for kind in KINDS)

    def validate(self) -> DisturbanceSettings:
        for kind in KINDS:
            getattr(self, kind).validate()
        return self

    def to_dict(self) -> dict[str, Any]:
        """Every setting as nested plain dicts by kind (stored in a run's meta.json)."""
        return dataclasses.asdict(self)


KINDS = tuple(f.name for f in dataclasses.fields(DisturbanceSettings))


def keys() -> list[str]:
    """Every settable key, as 'kind.field' (the TOML table [disturbances.kind] field = ...)."""
    base = DisturbanceSettings()
    return [f"{kind}.{f.name}" for kind in KINDS for f in dataclasses.fields(getattr(base, kind))]


def override(settings: DisturbanceSettings, changes: dict[str, Any]) -> DisturbanceSettings:
    """A copy of `settings` with 'kind.field' keys replaced, type-checked and validated.

    Raises
    ------
    KeyError
        For an unknown key (the scenario loader turns it into a did-you-mean message).
    TypeError
        For a value of the wrong type or length.
    InvalidParameter
        (a ValueError) For a value out of range: a negative std, a scale <= 0, ...
    """
    return replace_fields(settings, changes, "disturbance", keys(), prefix="disturbances.").validate()


def plant_params(nominal: Params, settings: DisturbanceSettings) -> Params:
    """The parameters the plant is built with: `nominal` with the mismatch scales applied.

    The rotor limit is set explicitly (nominal limit x rotor_max_scale), so a mass scale does not
    move it (by default it is a quarter of 2 m g of the *nominal* mass).
    """
    m = settings.mismatch
    if not m.active:
        return nominal
    drone = nominal.drone
    plant_drone = dataclasses.replace(
        drone,
        mass_kg=drone.mass_kg * m.mass_scale,
        inertia_kg_m2=(
            drone.inertia_kg_m2[0] * m.inertia_scale,
            drone.inertia_kg_m2[1] * m.inertia_scale,
            drone.inertia_kg_m2[2] * m.inertia_scale,
        ),
        arm_m=drone.arm_m * m.arm_scale,
        rotor_thrust_max_n=drone.rotor_max_n() * m.rotor_max_scale,
    )
    return dataclasses.replace(nominal, drone=plant_drone)


#: Per-step arrays a disturbed run adds to its log (RunData.extras), with their widths.
LOG_ARRAYS = {
    "dist_wind_m_s": 3,  # wind velocity held over the period, world frame, m/s
    "dist_wind_force_n": 3,  # mean drag force over the period, world frame, N
    "dist_observed_minus_true": N_STATE,  # what the controller saw minus the true state, layout S
    "dist_u_plant": N_INPUT,  # the command reaching the plant after the delay (before the mixer)
}


class Disturbances:
    """The random processes of one run, seeded from the run seed; built by `Simulation.reset`.

    Parameters
    ----------
    settings : DisturbanceSettings
        What to apply (validated).
    nominal : Params
        The controllers' parameters: the clock and the hover input for the latency's start.
    seed : int
        The run seed; each random kind draws from its own stream (`STREAMS`).
    """

    def __init__(self, settings: DisturbanceSettings, nominal: Params, seed: int):
        self.settings = settings.validate()
        self.dt_s = nominal.sim.control_period_s
        self.physics_dt_s = nominal.sim.physics_dt_s
        self.rng = {kind: np.random.default_rng(np.random.SeedSequence([int(seed), s])) for kind, s in STREAMS.items()}
        wind = settings.wind
        self._gust = self.rng["wind"].standard_normal(3) * wind.gust_std_m_s
        self._gust_a = math.exp(-self.dt_s / wind.gust_time_constant_s)
        hover = np.zeros(N_INPUT)
        hover[U.FZ] = nominal.drone.hover_thrust_n
        self._pending: deque[np.ndarray] = deque([hover] * settings.latency.periods)
        self._last_plant_input = hover
        self._std, self._bias = settings.estimation.std(), settings.estimation.bias()

    # -- named points of the step ---------------------------------------------------------------
    def wind_m_s(self) -> np.ndarray | None:
        """The wind velocity for the coming period (advances the gusts), or None when off."""
        wind = self.settings.wind
        if not wind.active:
            return None
        w = np.asarray(wind.mean_m_s, dtype=float) + self._gust
        a = self._gust_a
        self._gust = a * self._gust + wind.gust_std_m_s * math.sqrt(1.0 - a * a) * self.rng["wind"].standard_normal(3)
        return w

    def thrust_noise_n(self, n_rotors: int) -> np.ndarray | None:
        """Noise on each rotor's command for the coming period, N, or None when off."""
        std = self.settings.actuators.thrust_noise_std_n
        return self.rng["actuators"].standard_normal(n_rotors) * std if std > 0 else None

    def delay(self, u: np.ndarray, solve_time_s: float | None) -> tuple[np.ndarray, np.ndarray, int]:
        """(previous plant input, plant input for this period, physics steps the previous one is
        held first): the command of `latency.periods` periods earlier, after the solve time."""
        latency = self.settings.latency
        self._pending.append(np.array(u, dtype=float))
        u_plant = self._pending.popleft()
        held = 0
        if latency.solve_time and solve_time_s is not None and solve_time_s > 0:
            held = math.ceil(solve_time_s / self.physics_dt_s - 1e-9)
        previous, self._last_plant_input = self._last_plant_input, u_plant
        return previous, u_plant, held

    def observe(self, x_true: np.ndarray) -> np.ndarray:
        """The state the controller sees: true + bias + noise (yaw wrapped to (-pi, pi])."""
        if not self.settings.estimation.active:
            return x_true
        x = x_true + self._bias + self._std * self.rng["estimation"].standard_normal(N_STATE)
        x[S.PSI] = -math.remainder(-x[S.PSI], 2 * math.pi)  # (-pi, pi], as the plant reports yaw
        return x


__all__ = [
    "KINDS",
    "LOG_ARRAYS",
    "STREAMS",
    "ActuatorSettings",
    "DisturbanceSettings",
    "Disturbances",
    "EstimationSettings",
    "LatencySettings",
    "MismatchSettings",
    "WindSettings",
    "keys",
    "override",
    "plant_params",
]
