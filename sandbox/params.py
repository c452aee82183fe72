"""Every number of the paper's Section IV, with units, and the project's documented defaults.

`paper()` returns the default preset. Each field says where its number comes from:
"paper" (Section IV as printed) or "default N" (item N of the deviations list in
docs/deviations.md, which follows docs/paper.md#defaults).

Presets are frozen dataclasses; change one with `override(params, {"heat.rate_factor": 0.1})`,
which is what a scenario's `[params]` table and `recon run --set key=value` use.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sandbox.model.layout import N_INPUT, N_STATE, S, ZetaLayout

GRAVITY_M_S2 = 9.81


class InvalidParameter(ValueError):
    """One parameter's value is refused on its own (not a number, not finite, not whole): the
    message names the key and the value."""


#: The paper's printed thrust bound. It cannot hold 1.282 kg up (m g = 12.58 N): see default 1.
PAPER_THRUST_MAX_N = 10.0


@dataclass(frozen=True)
class DroneParams:
    """The simulated quadrotor (paper: 55 cm motor to motor, 1.282 kg)."""

    mass_kg: float = 1.282  # paper
    gravity_m_s2: float = GRAVITY_M_S2
    inertia_kg_m2: tuple[float, float, float] = (0.0139, 0.0139, 0.0256)  # default 11
    arm_m: float = 0.275  # centre to motor; paper's 55 cm motor to motor (default 11)
    rotor_radius_m: float = 0.10  # 8-inch propellers: sizes the collision shape (default 11)
    yaw_moment_per_thrust_m: float = 0.016  # rotor drag torque per newton of thrust
    rotor_thrust_max_n: float | None = None  # None: a quarter of the collective bound, 2 m g / 4
    # Linear drag F = c (w - v) on the body, N s/m, applied only while [disturbances.wind] is on
    # (the undisturbed plant is drag-free, like every controller's model). 0.3 N s/m is the order
    # of the rotor-drag coefficients reported for 1-2 kg quadrotors (docs/robustness.md).
    drag_coefficient_n_s_m: float = 0.3

    @property
    def hover_thrust_n(self) -> float:
        """Thrust that holds the drone level in the air, m g, in N."""
        return self.mass_kg * self.gravity_m_s2

    @property
    def inertia_matrix(self) -> np.ndarray:
        """Diagonal body inertia J = diag(J_x, J_y, J_z), shape (3, 3), in kg m^2."""
        return np.diag(self.inertia_kg_m2)

    def rotor_max_n(self) -> float:
        """Per-rotor thrust limit in N: by default a quarter of 2 m g."""
        if self.rotor_thrust_max_n is not None:
            return self.rotor_thrust_max_n
        return 2.0 * self.hover_thrust_n / 4.0

    def validate(self) -> None:
        """Check every length, mass and inertia is positive.

        Raises
        ------
        ValueError
            Naming the first field that is not positive and its value.
        """
        for name in ("mass_kg", "gravity_m_s2", "arm_m", "rotor_radius_m", "yaw_moment_per_thrust_m"):
            if getattr(self, name) <= 0:
                raise ValueError(f"drone.{name} must be positive, got {getattr(self, name)}")
        if min(self.inertia_kg_m2) <= 0:
            raise ValueError(f"drone.inertia_kg_m2 must be positive, got {self.inertia_kg_m2}")
        if not self.drag_coefficient_n_s_m >= 0:
            raise ValueError(f"drone.drag_coefficient_n_s_m must be >= 0, got {self.drag_coefficient_n_s_m}")


@dataclass(frozen=True)
class Bounds:
    """State and input bounds of Section IV (default 1: thrust up to 2 m g, not the paper's 10 N)."""

    x_m: tuple[float, float] = (0.0, 10.0)  # paper; a scenario's map overrides it
    y_m: tuple[float, float] = (0.0, 10.0)
    z_m: tuple[float, float] = (1.5, 2.8)
    tilt_rad: float = math.pi / 6  # |phi|, |theta|
    psi_rad: float = math.pi
    vxy_m_s: float = 1.0  # |vx|, |vy| (0.6 in the arena experiment)
    vz_m_s: float = 0.5
    euler_rate_rad_s: float = 2.0
    d_min_m: float = 0.40
    xi: tuple[float, float] = (0.0, 1.0)  # default 3: holds for every POI
    thrust_min_n: float = 0.0  # paper
    thrust_max_n: float | None = None  # default 1: None means 2 m g (the paper prints 10 N)
    torque_n_m: float = 1.2  # default 2: the paper's "N/m" is N m

    def state_lower(self) -> np.ndarray:
        """Lower bound of the 12-state, indexed by `S` (m, rad, m/s, rad/s).

        Returns
        -------
        numpy.ndarray
            Shape (N_STATE,): the map's lower corner and z_m[0] for the position, minus the
            tilt, yaw, speed and Euler-rate limits for the rest.
        """
        lo = np.empty(N_STATE)
        lo[[S.X, S.Y, S.Z]] = self.x_m[0], self.y_m[0], self.z_m[0]
        lo[[S.PHI, S.THETA, S.PSI]] = -self.tilt_rad, -self.tilt_rad, -self.psi_rad
        lo[[S.VX, S.VY, S.VZ]] = -self.vxy_m_s, -self.vxy_m_s, -self.vz_m_s
        lo[[S.PHI_DOT, S.THETA_DOT, S.PSI_DOT]] = -self.euler_rate_rad_s
        return lo

    def state_upper(self) -> np.ndarray:
        """Upper bound of the 12-state, indexed by `S`: the mirror of `state_lower`.

        Returns
        -------
        numpy.ndarray
            Shape (N_STATE,): the map's upper corner and z_m[1] for the position, the
            positive limits for the rest.
        """
        hi = -self.state_lower()
        hi[[S.X, S.Y, S.Z]] = self.x_m[1], self.y_m[1], self.z_m[1]
        return hi

    def input_lower(self) -> np.ndarray:
        """Lower input bound [f_z, tau_phi, tau_theta, tau_psi] in N and N m."""
        return np.array([self.thrust_min_n] + [-self.torque_n_m] * 3)

    def input_upper(self, hover_thrust_n: float) -> np.ndarray:
        """Upper input bound; the thrust bound defaults to twice the hover thrust m g."""
        fz_max = 2.0 * hover_thrust_n if self.thrust_max_n is None else self.thrust_max_n
        return np.array([fz_max] + [self.torque_n_m] * 3)

    def validate(self) -> None:
        """Check each interval is ordered and each limit positive.

        Raises
        ------
        ValueError
            Naming the bound that is empty or not positive.
        """
        for name in ("x_m", "y_m", "z_m", "xi"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"bounds.{name} needs lower < upper, got ({lo}, {hi})")
        for name in ("tilt_rad", "psi_rad", "vxy_m_s", "vz_m_s", "euler_rate_rad_s", "torque_n_m"):
            if getattr(self, name) <= 0:
                raise ValueError(f"bounds.{name} must be positive, got {getattr(self, name)}")
        if self.thrust_max_n is not None and self.thrust_max_n <= self.thrust_min_n:
            raise ValueError(f"bounds.thrust_max_n ({self.thrust_max_n}) must exceed bounds.thrust_min_n")


@dataclass(frozen=True)
class HeatParams:
    """Shared settings of the heat law (5)-(7); per-POI gains live in the scenario's POIs."""

    sigma_min_m: float = 0.5  # default 6
    sigma_max_m: float = 2.0  # default 6
    xi_max: float = 1.0  # paper
    # default 5: multiplies xi_dot in the plant and in every predictor; 0.02 is the NMPC's
    # calibrated value (docs/calibration.md). 1.0 is the paper as printed.
    rate_factor: float = 0.02
    # (7) divides the cooling well by 2 pi sigma^2 in the paper. The calibrated default drops
    # that factor (docs/paper.md#the-printed-formulation-stalls: with it, every controller that minimises the summed
    # heat stalls near the POIs' centroid). True is the printed law, the `paper-literal` preset.
    gaussian_normalised: bool = False

    def validate(self) -> None:
        """Check 0 < sigma_min_m <= sigma_max_m and that xi_max and rate_factor are positive.

        Raises
        ------
        ValueError
            Naming the offending fields and their values.
        """
        if self.sigma_min_m <= 0 or self.sigma_max_m <= 0:
            raise ValueError(
                f"heat.sigma_min_m and heat.sigma_max_m must be positive, got {self.sigma_min_m}, {self.sigma_max_m}"
            )
        if self.sigma_min_m > self.sigma_max_m:
            raise ValueError(
                f"heat.sigma_min_m ({self.sigma_min_m}) must not exceed heat.sigma_max_m ({self.sigma_max_m})"
            )
        if self.xi_max <= 0 or self.rate_factor <= 0:
            raise ValueError("heat.xi_max and heat.rate_factor must be positive")


@dataclass(frozen=True)
class SensorParams:
    """The N_d horizontal distance rays (paper: front, left, back, right)."""

    angles_rad: tuple[float, ...] = (0.0, math.pi / 2, math.pi, 3 * math.pi / 2)  # body frame
    max_range_m: float = 12.0  # returned when nothing is hit (the 10 m map's diagonal is 14.1 m)
    noise_std_m: float = 0.0  # Gaussian noise on each reading (seeded)
    dropout_prob: float = 0.0  # chance a reading is lost and reported as max_range_m

    def validate(self) -> None:
        """Check there is at least one ray, a positive range and valid noise settings.

        Raises
        ------
        ValueError
            Saying which sensor setting is out of range.
        """
        if len(self.angles_rad) == 0:
            raise ValueError("sensors.angles_rad needs at least one ray")
        if self.max_range_m <= 0 or self.noise_std_m < 0 or not 0 <= self.dropout_prob < 1:
            raise ValueError("sensors: max_range_m > 0, noise_std_m >= 0 and 0 <= dropout_prob < 1")


#: The plant steps PyBullet once per physics step: far above this a flight only seems to hang
#: (1e308 Hz asks for 5e306 steps per control period; docs/cli.md).
MAX_PHYSICS_HZ = 10_000.0

#: The OCP's size grows with its steps: 1e8 steps had the NMPC killed for memory. The paper's own
#: horizon has 1500 (1 ms steps); a few times that is the most anyone needs.
MAX_MPC_STEPS = 5000

#: A horizon longer than this is no receding horizon of a flight (the worlds fly 60-120 s).
MAX_HORIZON_S = 600.0


@dataclass(frozen=True)
class SimParams:
    """The plant's clock."""

    physics_hz: float = 240.0  # PyBullet's fixed step, at least 240 Hz
    control_period_s: float = 0.05  # zero-order hold of each controller command

    def validate(self) -> None:
        """Check the physics rate (at least 240 Hz) and that the control period is a whole number of steps.

        Raises
        ------
        ValueError
            Naming the rate or the period and what it must be.
        """
        if not 240 <= self.physics_hz <= MAX_PHYSICS_HZ:
            raise ValueError(f"sim.physics_hz must be in [240, {MAX_PHYSICS_HZ:g}] Hz, got {self.physics_hz}")
        steps = self.control_period_s * self.physics_hz
        if self.control_period_s <= 0 or abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
            raise ValueError(
                f"sim.control_period_s ({self.control_period_s}) must be a positive "
                f"multiple of the physics step 1/{self.physics_hz} s"
            )

    @property
    def physics_dt_s(self) -> float:
        """PyBullet's fixed time step, 1 / physics_hz, in s."""
        return 1.0 / self.physics_hz

    @property
    def substeps(self) -> int:
        """Physics steps per control period (a whole number, checked by `validate`)."""
        return round(self.control_period_s * self.physics_hz)


@dataclass(frozen=True)
class MPCParams:
    """Horizon and the weights of cost (3): Q, Q_f, R of Section IV, stored per block."""

    horizon_s: float = 1.5  # paper: 1500 steps of 1 ms
    steps: int = 30  # default 9: 30 steps of 50 ms, RK4, stage weights scaled by the step
    q_iota: tuple[float, ...] = (5, 5, 500, 5, 5, 100, 2, 2, 20, 10, 10, 10)  # paper
    q_d: float = 0.0  # paper
    q_xi: float = 5000.0  # paper
    qf_iota: tuple[float, ...] = (2.5, 2.5, 100, 1, 1, 20, 0.5, 0.5, 20, 0.5, 0.5, 10)  # paper
    qf_d: float = 0.0  # paper
    qf_xi: float = 10.0  # paper
    r_u: tuple[float, ...] = (50, 500, 500, 500)  # paper
    slack_weight: float = 1e4  # default 10: exact-penalty weight of the xi and d slacks

    @property
    def dt_s(self) -> float:
        """Prediction step of the horizon, horizon_s / steps, in s."""
        return self.horizon_s / self.steps

    def q(self, layout: ZetaLayout) -> np.ndarray:
        """Stage weight diag(Q) for zeta of this layout (paper's numbers, unscaled)."""
        return np.concatenate([self.q_iota, [self.q_d] * layout.n_d, [self.q_xi] * layout.n_xi])

    def qf(self, layout: ZetaLayout) -> np.ndarray:
        """Terminal weight diag(Q_f) for zeta of this layout (paper's numbers, unscaled)."""
        return np.concatenate([self.qf_iota, [self.qf_d] * layout.n_d, [self.qf_xi] * layout.n_xi])

    def r(self) -> np.ndarray:
        """Input weight diag(R) over [f_z, tau_phi, tau_theta, tau_psi]."""
        return np.asarray(self.r_u, dtype=float)

    def validate(self) -> None:
        """Check the horizon is positive and the weight vectors have one entry per state or input.

        Raises
        ------
        ValueError
            Saying which setting is out of range or of the wrong length.
        """
        if self.horizon_s <= 0 or self.steps < 1:
            raise ValueError("mpc.horizon_s must be positive and mpc.steps at least 1")
        if self.horizon_s > MAX_HORIZON_S:
            raise ValueError(f"mpc.horizon_s must be at most {MAX_HORIZON_S:g} s, got {self.horizon_s}")
        if self.steps > MAX_MPC_STEPS:
            raise ValueError(
                f"mpc.steps must be at most {MAX_MPC_STEPS} (the OCP's size grows with it), got {self.steps}"
            )
        if len(self.q_iota) != N_STATE or len(self.qf_iota) != N_STATE or len(self.r_u) != N_INPUT:
            raise ValueError(f"mpc.q_iota and mpc.qf_iota need {N_STATE} entries, mpc.r_u {N_INPUT}")


@dataclass(frozen=True)
class Params:
    """One bundle of every setting, passed whole to the plant, the controllers and the log."""

    drone: DroneParams = field(default_factory=DroneParams)
    bounds: Bounds = field(default_factory=Bounds)
    heat: HeatParams = field(default_factory=HeatParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    sim: SimParams = field(default_factory=SimParams)
    mpc: MPCParams = field(default_factory=MPCParams)

    def u_lower(self) -> np.ndarray:
        """Input lower bound [f_z, tau_phi, tau_theta, tau_psi] in N and N m."""
        return self.bounds.input_lower()

    def u_upper(self) -> np.ndarray:
        """Input upper bound; f_z <= 2 m g unless bounds.thrust_max_n is set."""
        return self.bounds.input_upper(self.drone.hover_thrust_n)

    def validate(self) -> Params:
        """Validate every section.

        Returns
        -------
        Params
            `self`, so that ``Params(...).validate()`` can be returned directly.

        Raises
        ------
        ValueError
            From the first section whose settings are out of range.
        """
        for sec in dataclasses.fields(self):  # NaN passes every `<=` test below: refuse it first
            part = getattr(self, sec.name)
            for f in dataclasses.fields(part):
                value = getattr(part, f.name)
                numbers = value if isinstance(value, tuple) else (value,)
                if any(_is_number(v) and not math.isfinite(v) for v in numbers):
                    raise InvalidParameter(f"{sec.name}.{f.name} must be finite, got {value}")
        for part in (self.drone, self.bounds, self.heat, self.sensors, self.sim, self.mpc):
            part.validate()
        return self

    def to_dict(self) -> dict[str, Any]:
        """Every setting as nested plain dicts by section (what a run's meta.json stores)."""
        return dataclasses.asdict(self)


def paper() -> Params:
    """The default preset: the paper's Section IV plus the documented defaults."""
    return Params().validate()


def keys(params: Params | None = None) -> list[str]:
    """Every settable key, as 'section.field' (for error messages and `recon run --set`)."""
    params = params or Params()
    return [
        f"{sec.name}.{f.name}"
        for sec in dataclasses.fields(params)
        for f in dataclasses.fields(getattr(params, sec.name))
    ]


def override(params: Params, changes: dict[str, Any]) -> Params:
    """Return a copy of `params` with 'section.field' keys replaced, type-checked and validated.

    Parameters
    ----------
    params : Params
        The preset to start from (not modified: presets are frozen).
    changes : dict
        'section.field' -> value, e.g. ``{"heat.rate_factor": 0.1, "bounds.z_m": [1.0, 3.0]}``.
        An int is accepted for a float field, a list of numbers for a tuple field.

    Returns
    -------
    Params
        The validated copy.

    Raises
    ------
    KeyError
        Naming the unknown key and listing the valid ones.
    TypeError
        For a value of the wrong type or length.
    InvalidParameter
        (a ValueError) For a value refused on its own: NaN or infinite, or a fraction for a
        whole-number field such as mpc.steps.
    ValueError
        When the result breaks a bound (for instance sigma_min > sigma_max).
    """
    return replace_fields(params, changes, "parameter", keys(params)).validate()


def replace_fields(bundle: Any, changes: dict[str, Any], what: str, valid: list[str], prefix: str = "") -> Any:
    """A copy of a dataclass of dataclasses (`Params`, the disturbances) with 'section.field'
    keys replaced, each value coerced to its field's type (not validated: the caller does).

    Raises KeyError "unknown {what} 'key'; valid keys: ..." for a key not in `valid`; `prefix` is
    put before a key in the coercion's messages (e.g. "disturbances.")."""
    sections: dict[str, dict[str, Any]] = {}
    for key, value in changes.items():
        if key not in valid:
            raise KeyError(f"unknown {what} '{key}'; valid keys: {', '.join(valid)}")
        sec, _, name = key.partition(".")
        sections.setdefault(sec, {})[name] = _coerce(f"{prefix}{key}", getattr(getattr(bundle, sec), name), value)
    return dataclasses.replace(
        bundle, **{sec: dataclasses.replace(getattr(bundle, sec), **vals) for sec, vals in sections.items()}
    )


def _is_number(value: Any) -> bool:
    """An int or a float, not a bool (bool is an int subclass)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _coerce(key: str, current: Any, value: Any) -> Any:
    """Match `value` to the type of the field's current value (ints accepted for floats); numbers
    must be finite and an int field takes whole numbers only."""
    numbers = value if isinstance(value, (list, tuple)) else (value,)
    if any(_is_number(v) and not math.isfinite(v) for v in numbers):
        raise InvalidParameter(f"parameter '{key}' must be finite, got {value!r}")
    if isinstance(current, bool):
        if isinstance(value, bool):
            return value
    elif _is_number(current):
        if _is_number(value):
            if isinstance(current, float):
                return float(value)
            if not float(value).is_integer():
                raise InvalidParameter(f"parameter '{key}' needs a whole number like {current!r}, got {value!r}")
            return int(value)
    elif isinstance(current, tuple):
        if isinstance(value, (list, tuple)) and all(_is_number(v) for v in value):
            if len(current) and len(value) != len(current) and key not in ("sensors.angles_rad",):
                raise TypeError(f"parameter '{key}' needs {len(current)} numbers, got {len(value)}")
            return tuple(float(v) for v in value)
    elif current is None:
        if _is_number(value):
            return float(value)
    raise TypeError(f"parameter '{key}' needs a value like {current!r}, got {value!r}")
