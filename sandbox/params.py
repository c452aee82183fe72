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
    """A parameter's value is refused on its own: not a number, not finite, not whole, or outside
    its physical range. The message names the key (``drone.mass_kg``), the value and the allowed
    range; docs/model.md "Parameter ranges" gives the reasons (`ParameterConflict` for values
    wrong only together)."""


class ParameterConflict(ValueError):
    """Parameters that cannot fly together (each may be fine alone): the message names every key
    involved and the range one of them must keep given the others. A scenario's [params] checks
    these once all its changes apply, unlike `InvalidParameter`, which is refused key by key."""


#: Largest rotation, in rad, that the rotors may give the drone in one physics step from rest at
#: full differential thrust. Bullet integrates the attitude with one first-order step per
#: physics step (sandbox/sim/plant.py); past a tenth of a radian per step the step itself is a
#: coarse jump of the attitude, and the controllers' models (equation (1), integrated finely)
#: no longer describe the plant. (The default drone's figure: docs/model.md, "Parameter ranges".)
MAX_STEP_ROTATION_RAD = 0.1

#: Sea-level air, kg/m^3: the densest air the momentum-theory bound on the rotor drag torque
#: (`DroneParams.validate`) assumes. Thinner air (Mars, 0.02 kg/m^3) raises the true bound, so
#: the check is a necessary condition there too.
AIR_DENSITY_KG_M3 = 1.225

#: Speed of sound in air, m/s: no rotor blade's tip turns faster (the bound on the rotor torque).
SPEED_OF_SOUND_M_S = 343.0

#: The extent of classic RK4's stability region along the negative real axis: |lambda| dt must
#: stay below it for a decaying mode x_dot = lambda x not to grow under one RK4 step.
RK4_STABILITY_LIMIT = 2.785293563405282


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

    @property
    def radius_m(self) -> float:
        """Footprint radius arm + rotor, in m: all of the drone lies within it of its centre."""
        return self.arm_m + self.rotor_radius_m

    def min_yaw_moment_per_thrust_m(self) -> float:
        """Momentum theory's least rotor drag torque per newton at hover, in m (see `validate`)."""
        thrust_n = self.hover_thrust_n / 4.0
        return math.sqrt(thrust_n / (2.0 * math.pi * AIR_DENSITY_KG_M3)) / SPEED_OF_SOUND_M_S

    def validate(self) -> None:
        """Check the drone is a rigid body that its rotors can hold in the air.

        The ranges, and why (docs/model.md, "Parameter ranges"):

        - mass, gravity, arm, rotor radius, rotor torque ratio and inertias positive; drag >= 0.
        - The principal inertias obey the triangle inequality J_x <= J_y + J_z (and cyclic): every
          rigid body's do (J_x + J_y - J_z = 2 sum m z^2 >= 0, ...).
        - J_x + J_y + J_z <= 2 m (arm + rotor)^2: the sum is 2 sum m r^2, and no part of the drone
          is farther than arm + rotor from its centre. This is what refuses a drone far too
          light for its inertia (e.g. 1e-308 kg; the least mass for the default inertia is in
          docs/model.md) and an inertia far too large for its mass.
        - arm_m >= rotor_radius_m: diagonal rotors sit 2 arm apart; a shorter arm puts each
          propeller disc across the centre and its diagonal neighbour's disc.
        - yaw_moment_per_thrust_m >= sqrt(T / (2 pi rho)) / c at the hover thrust T = m g / 4
          per rotor: the shaft power making thrust T is at least T v_i (momentum theory, v_i =
          sqrt(T / (2 rho A))), the torque is that power over the rotor speed, and the blade tip
          (rotor speed times radius) stays below the speed of sound c; the radius cancels.
          Below it, the mixer's yaw row vanishes (the default drone's bound: docs/model.md).
        - rotor_thrust_max_n, when set, positive (that four rotors lift m g is
          `Params.validate`'s: an overloaded plant is real, and falls).

        Raises
        ------
        InvalidParameter
            (a ValueError) Naming the first field out of range on its own, its value and the range.
        ParameterConflict
            (a ValueError) For fields out of range together (mass and inertia, arm and rotor, the
            rotor torque against the weight), naming each and the range.
        """
        for name in ("mass_kg", "gravity_m_s2", "arm_m", "rotor_radius_m", "yaw_moment_per_thrust_m"):
            if getattr(self, name) <= 0:
                raise InvalidParameter(f"drone.{name} must be positive, got {getattr(self, name)}")
        if min(self.inertia_kg_m2) <= 0:
            raise InvalidParameter(f"drone.inertia_kg_m2 must be positive, got {self.inertia_kg_m2}")
        if not self.drag_coefficient_n_s_m >= 0:
            raise InvalidParameter(f"drone.drag_coefficient_n_s_m must be >= 0, got {self.drag_coefficient_n_s_m}")
        j = self.inertia_kg_m2
        for i, axis in enumerate("xyz"):
            others = j[(i + 1) % 3] + j[(i + 2) % 3]
            if not j[i] <= others * (1 + 1e-9):
                raise InvalidParameter(
                    f"drone.inertia_kg_m2 = {j} is no rigid body's: J_{axis} = {j[i]:g} kg m^2 must not "
                    f"exceed the sum of the other two, {others:g} (the triangle inequality of principal inertias)"
                )
        r2 = self.radius_m * self.radius_m  # products, not **: a float ** overflow raises, x * x is inf
        most = 2.0 * self.mass_kg * r2
        if not sum(j) <= most * (1 + 1e-9):
            raise ParameterConflict(
                f"drone.mass_kg = {self.mass_kg:g} kg cannot have drone.inertia_kg_m2 = {j} within "
                f"drone.arm_m + drone.rotor_radius_m = {self.radius_m:g} m: J_x + J_y + J_z = {sum(j):g} "
                f"must be at most 2 m (arm + rotor)^2 = {most:g} kg m^2, so drone.mass_kg must be at least "
                f"{sum(j) / (2.0 * r2):.3g} kg for this inertia (or scale the inertia with the mass)"
            )
        if not self.arm_m >= self.rotor_radius_m:
            raise ParameterConflict(
                f"drone.arm_m = {self.arm_m:g} m must be at least drone.rotor_radius_m = "
                f"{self.rotor_radius_m:g} m: a shorter arm puts each propeller across the centre of the drone"
            )
        least = self.min_yaw_moment_per_thrust_m()
        if not self.yaw_moment_per_thrust_m >= least:
            raise ParameterConflict(
                f"drone.yaw_moment_per_thrust_m must be at least {least:.3g} m for drone.mass_kg = {self.mass_kg:g} "
                f"kg at drone.gravity_m_s2 = {self.gravity_m_s2:g} (momentum theory with the blade tips below "
                f"the speed of sound), got {self.yaw_moment_per_thrust_m!r}"
            )
        # whether four rotors lift m g is `Params.validate`'s (flyable): a real, overloaded plant falls
        if self.rotor_thrust_max_n is not None and not self.rotor_thrust_max_n > 0:
            raise InvalidParameter(f"drone.rotor_thrust_max_n must be positive or None, got {self.rotor_thrust_max_n}")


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
        """Check each interval is ordered and each limit in its range.

        The ranges, and why (docs/model.md, "Parameter ranges"):

        - every interval non-empty (lower < upper); every speed, rate and torque limit positive.
        - 0 < tilt_rad < pi/2: equation (1) is written in ZYX Euler angles, whose rate map T(eta)
          is singular at theta = +-pi/2 (sandbox/model/quadrotor.py divides by cos theta), and a
          rotor thrust tilted by pi/2 holds nothing up.
        - d_min_m >= 0: a distance.
        - 0 <= thrust_min_n < thrust_max_n: rotors only push (the mixer clips each at 0).

        The bounds against the drone, the sensors and the clock are `Params.validate`'s.

        Raises
        ------
        InvalidParameter
            (a ValueError) Naming the bound that is empty or out of range.
        ParameterConflict
            (a ValueError) For a thrust_max_n not above thrust_min_n.
        """
        for name in ("x_m", "y_m", "z_m", "xi"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise InvalidParameter(f"bounds.{name} needs lower < upper, got ({lo}, {hi})")
        for name in ("tilt_rad", "psi_rad", "vxy_m_s", "vz_m_s", "euler_rate_rad_s", "torque_n_m"):
            if getattr(self, name) <= 0:
                raise InvalidParameter(f"bounds.{name} must be positive, got {getattr(self, name)}")
        _interval(
            "bounds.tilt_rad",
            self.tilt_rad,
            0.0,
            math.pi / 2,
            " rad (the Euler angles are singular at pi/2)",
            high_open=True,
        )
        if self.d_min_m < 0:
            raise InvalidParameter(f"bounds.d_min_m must be >= 0 m (a distance), got {self.d_min_m}")
        if self.thrust_min_n < 0:
            raise InvalidParameter(f"bounds.thrust_min_n must be >= 0 N (rotors only push), got {self.thrust_min_n}")
        if self.thrust_max_n is not None and self.thrust_max_n <= self.thrust_min_n:
            raise ParameterConflict(f"bounds.thrust_max_n ({self.thrust_max_n}) must exceed bounds.thrust_min_n")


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

        The rate factor's upper bound (the heat law's stability at the control period) and
        sigma_max_m's (the map) are `Params.validate`'s: they need the clock and the map.

        Raises
        ------
        ValueError
            Naming the offending fields and their values.
        """
        if self.sigma_min_m <= 0 or self.sigma_max_m <= 0:
            raise InvalidParameter(
                f"heat.sigma_min_m and heat.sigma_max_m must be positive, got {self.sigma_min_m}, {self.sigma_max_m}"
            )
        if self.sigma_min_m > self.sigma_max_m:
            raise ParameterConflict(
                f"heat.sigma_min_m ({self.sigma_min_m}) must not exceed heat.sigma_max_m ({self.sigma_max_m})"
            )
        for name in ("xi_max", "rate_factor"):
            if getattr(self, name) <= 0:
                raise InvalidParameter(f"heat.{name} must be positive, got {getattr(self, name)}")

    def peak_cooling_rate(self) -> float:
        """The well's height at a POI's centre at its narrowest (xi = 0, sigma = sigma_min), per
        unit heat: 1, or 1 / (2 pi sigma_min^2) for the printed law (`gaussian_normalised`). Times
        the rate factor it is -d xi_dot / d xi there for a POI with K_dec = 0 (1/s)."""
        return 1.0 / (2.0 * math.pi * self.sigma_min_m * self.sigma_min_m) if self.gaussian_normalised else 1.0


@dataclass(frozen=True)
class SensorParams:
    """The N_d horizontal distance rays (paper: front, left, back, right)."""

    angles_rad: tuple[float, ...] = (0.0, math.pi / 2, math.pi, 3 * math.pi / 2)  # body frame
    max_range_m: float = 12.0  # returned when nothing is hit (the 10 m map's diagonal is 14.1 m)
    noise_std_m: float = 0.0  # Gaussian noise on each reading (seeded)
    dropout_prob: float = 0.0  # chance a reading is lost and reported as max_range_m

    def validate(self) -> None:
        """Check there is at least one ray, a positive range and valid noise settings (the range
        against bounds.d_min_m is `Params.validate`'s).

        Raises
        ------
        ValueError
            Saying which sensor setting is out of range.
        """
        if len(self.angles_rad) == 0:
            raise InvalidParameter("sensors.angles_rad needs at least one ray")
        if self.max_range_m <= 0:
            raise InvalidParameter(f"sensors.max_range_m must be positive, got {self.max_range_m}")
        if self.noise_std_m < 0:
            raise InvalidParameter(f"sensors.noise_std_m must be >= 0 m, got {self.noise_std_m}")
        # 1 would lose every reading: the rays would report max_range_m for ever
        _interval(
            "sensors.dropout_prob",
            self.dropout_prob,
            0.0,
            1.0,
            " (a probability; 1 loses every reading)",
            low_open=False,
            high_open=True,
        )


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
            raise InvalidParameter(f"sim.physics_hz must be in [240, {MAX_PHYSICS_HZ:g}] Hz, got {self.physics_hz}")
        if not self.control_period_s > 0:
            raise InvalidParameter(f"sim.control_period_s must be positive, got {self.control_period_s}")
        steps = self.control_period_s * self.physics_hz
        if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
            # two keys: a scenario that sets both is checked once both apply (ParameterConflict)
            raise ParameterConflict(
                f"sim.control_period_s ({self.control_period_s}) must be a positive "
                f"multiple of the physics step 1/sim.physics_hz = 1/{self.physics_hz} s"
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
        """Check the horizon is positive, the weight vectors have one entry per state or input,
        the weights are >= 0 (a cost), R and the slack weight > 0.

        Raises
        ------
        ValueError
            Saying which setting is out of range or of the wrong length.
        """
        if self.horizon_s <= 0 or self.steps < 1:
            raise InvalidParameter("mpc.horizon_s must be positive and mpc.steps at least 1")
        if self.horizon_s > MAX_HORIZON_S:
            raise InvalidParameter(f"mpc.horizon_s must be at most {MAX_HORIZON_S:g} s, got {self.horizon_s}")
        if self.steps > MAX_MPC_STEPS:
            raise InvalidParameter(
                f"mpc.steps must be at most {MAX_MPC_STEPS} (the OCP's size grows with it), got {self.steps}"
            )
        if len(self.q_iota) != N_STATE or len(self.qf_iota) != N_STATE or len(self.r_u) != N_INPUT:
            raise InvalidParameter(f"mpc.q_iota and mpc.qf_iota need {N_STATE} entries, mpc.r_u {N_INPUT}")
        # a negative weight rewards the error it weighs: the cost is no longer convex in it and
        # the QP of every MPC unbounded; R must be positive for the input to be determined
        for name in ("q_iota", "q_d", "q_xi", "qf_iota", "qf_d", "qf_xi"):
            value = getattr(self, name)
            if min(value if isinstance(value, tuple) else (value,)) < 0:
                raise InvalidParameter(f"mpc.{name} must be >= 0 (a weight of the cost), got {value}")
        if min(self.r_u) <= 0:
            raise InvalidParameter(f"mpc.r_u must be positive (the input weight R > 0), got {self.r_u}")
        if self.slack_weight <= 0:
            raise InvalidParameter(
                f"mpc.slack_weight must be positive (the exact penalty of the soft bounds), got {self.slack_weight}"
            )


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

    def validate(self, flyable: bool = True) -> Params:
        """Validate every section, then the sections against each other.

        Parameters
        ----------
        flyable : bool
            True (the default, what `override` and every controller's model use): also refuse a
            drone its rotors cannot hold up and speed bounds it cannot stop from inside its
            position bounds (`_FLYABLE`). False keeps only what makes the model meaningless
            (`_CONSISTENT`): for a plant that may differ from the model (a mismatch study's
            overloaded drone is real, and falls; the verdict reports it).

        Returns
        -------
        Params
            `self`, so that ``Params(...).validate()`` can be returned directly.

        Raises
        ------
        InvalidParameter, ParameterConflict
            (ValueErrors) From the first section or rule whose settings are out of range.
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
        for rule in _CONSISTENT + (_FLYABLE if flyable else ()):
            rule(self)
        return self

    def thrust_range_n(self) -> tuple[float, float]:
        """(least, most) collective thrust in N the drone can be given: the thrust bounds, the
        upper one capped by what the four rotors can make."""
        most = min(float(self.u_upper()[0]), 4.0 * self.drone.rotor_max_n())
        return self.bounds.thrust_min_n, most

    def braking_m_s2(self) -> tuple[float, float]:
        """(vertical, horizontal) deceleration in m/s^2 at the thrust and tilt bounds, level flight
        for the horizontal one: min(f_max / m - g, g - f_min / m) and
        sqrt(min(f_max / m, g / cos tilt)^2 - g^2) = g tan(tilt) when the thrust allows it."""
        d = self.drone
        f_min, f_max = self.thrust_range_n()
        vertical = min(f_max / d.mass_kg - d.gravity_m_s2, d.gravity_m_s2 - f_min / d.mass_kg)
        # in units of g, so that no square overflows: the thrust over the weight, capped by the tilt
        ratio = min(f_max / self.drone.hover_thrust_n, 1.0 / math.cos(self.bounds.tilt_rad))
        return vertical, d.gravity_m_s2 * math.sqrt(max(ratio * ratio - 1.0, 0.0))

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
        (a ValueError) For a value refused on its own: NaN or infinite, a fraction for a
        whole-number field such as mpc.steps, or outside its physical range (a tilt bound past
        pi/2, a negative distance).
    ParameterConflict
        (a ValueError) When values cannot fly together (sigma_min > sigma_max, a drone too light
        for its inertia, a speed bound it cannot stop from inside the z band). Every message
        names the keys and the range; docs/model.md "Parameter ranges" has the reasons.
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


def _interval(key: str, value: float, low: float, high: float, unit: str, *, low_open=True, high_open=False) -> None:
    """InvalidParameter unless `value` lies in the interval, naming `key` and the interval."""
    above = value > low if low_open else value >= low
    below = value < high if high_open else value <= high
    if not (above and below):
        lo, hi = ("(" if low_open else "["), (")" if high_open else "]")
        raise InvalidParameter(f"{key} must be in {lo}{low:g}, {high:g}{hi}{unit}, got {value!r}")


def _named(params: Params, *keys: str) -> str:
    """'key = value, ...' for the keys a rule involves (each message names every one of them)."""
    parts = []
    for key in keys:
        sec, _, name = key.partition(".")
        value = getattr(getattr(params, sec), name)
        parts.append(f"{key} = {value:g}" if _is_number(value) else f"{key} = {value}")
    return ", ".join(parts)


def _hover_reachable(p: Params) -> None:
    """The thrust range holds m g inside it: the drone can hover, climb and descend."""
    f_min, f_max = p.thrust_range_n()
    weight = p.drone.hover_thrust_n
    if not f_max > weight:
        binding = "bounds.thrust_max_n" if f_max == float(p.u_upper()[0]) else "drone.rotor_thrust_max_n"
        raise ParameterConflict(
            f"{binding} leaves at most {f_max:.4g} N of thrust, which cannot hold up m g = {weight:.4g} N "
            f"({_named(p, 'drone.mass_kg', 'drone.gravity_m_s2')}, bounds.thrust_max_n = {p.bounds.thrust_max_n}, "
            f"drone.rotor_thrust_max_n = {p.drone.rotor_thrust_max_n} per rotor): it must exceed {weight:.4g} N"
        )
    if not f_min < weight:
        raise ParameterConflict(
            f"bounds.thrust_min_n = {f_min:g} N must be below m g = {weight:.4g} N "
            f"({_named(p, 'drone.mass_kg', 'drone.gravity_m_s2')}): the drone could not descend"
        )


_BRAKING_KEYS = ("drone.mass_kg", "drone.gravity_m_s2", "bounds.tilt_rad", "bounds.thrust_min_n")


def _stops_within(p: Params, speed_key: str, speed: float, brake: float, room_m: float, room: str) -> None:
    """At `speed` the drone needs one control period to react and speed^2 / (2 brake) to stop:
    more than `room_m` and the bound on the position cannot hold once the speed bound is used."""
    dt = p.sim.control_period_s
    need = speed * dt + speed * speed / (2.0 * brake) if brake > 0 else math.inf
    if not need <= room_m:  # NaN refuses too
        # the speed v with v dt + v^2 / (2 brake) = room, in the form that cannot overflow
        fastest = 2.0 * room_m / (dt + math.sqrt(dt * dt + 2.0 * room_m / brake)) if brake > 0 else 0.0
        raise ParameterConflict(
            f"{speed_key} = {speed:g} m/s cannot be stopped within {room}: with one control period "
            f"(sim.control_period_s = {dt:g} s) to react and {brake:.3g} m/s^2 of braking "
            f"({_named(p, *_BRAKING_KEYS)}, bounds.thrust_max_n = {p.bounds.thrust_max_n}, "
            f"drone.rotor_thrust_max_n = {p.drone.rotor_thrust_max_n}; "
            f"the thrust bounds) the drone needs {need:.3g} m; {speed_key} must be at most {fastest:.3g} m/s "
            "here (or widen the bound, allow more thrust or tilt, shorten the control period)"
        )


def _stoppable(p: Params) -> None:
    """The speed bounds are speeds the drone can stop from inside the position bounds: the z band
    from bounds.vz_m_s, the map's shorter side from bounds.vxy_m_s (a thin z band, a tiny
    gravity or tilt bound, a thrust bound just above m g, a long control period fail here)."""
    b = p.bounds
    vertical, horizontal = p.braking_m_s2()
    band = b.z_m[1] - b.z_m[0]
    _stops_within(p, "bounds.vz_m_s", b.vz_m_s, vertical, band, f"bounds.z_m = {b.z_m}, {band:.3g} m thick")
    side = min(b.x_m[1] - b.x_m[0], b.y_m[1] - b.y_m[0])
    _stops_within(
        p,
        "bounds.vxy_m_s",
        b.vxy_m_s,
        horizontal,
        side,
        f"the map's shorter side (bounds.x_m, bounds.y_m), {side:.3g} m",
    )


def _rays_reach_d_min(p: Params) -> None:
    """A ray reports max_range_m when it hits nothing: at or below d_min_m, free space itself
    would break the distance bound."""
    if not p.sensors.max_range_m > p.bounds.d_min_m:
        raise ParameterConflict(
            f"sensors.max_range_m = {p.sensors.max_range_m:g} m must exceed bounds.d_min_m = {p.bounds.d_min_m:g} m "
            "(a ray that hits nothing reports max_range_m, which would break the distance bound in free space)"
        )


_HEAT_STEP_KEYS = ("sim.control_period_s", "mpc.horizon_s", "mpc.steps", "heat.sigma_min_m")


def _heat_step_stable(p: Params) -> None:
    """The plant's heat (sandbox/sim/heatfield.py) and the predictors integrate (5) with one RK4
    step per control period and per prediction step. At a POI's centre, at xi = 0 and K_dec = 0,
    d xi_dot / d xi = -rate_factor w0 (w0: `HeatParams.peak_cooling_rate`): RK4 is stable only
    for rate_factor w0 dt below RK4_STABILITY_LIMIT, whatever the POI gains."""
    w0 = p.heat.peak_cooling_rate()
    dt = max(p.sim.control_period_s, p.mpc.dt_s)
    most = RK4_STABILITY_LIMIT / (w0 * dt)
    if not p.heat.rate_factor <= most:
        raise ParameterConflict(
            f"heat.rate_factor must be at most {most:.4g} (1/s per unit gain) for the heat law's RK4 step to be "
            f"stable at {dt:g} s ({_named(p, *_HEAT_STEP_KEYS)}, "
            f"heat.gaussian_normalised = {p.heat.gaussian_normalised}), got {p.heat.rate_factor!r}"
        )


def _well_within_map(p: Params) -> None:
    """A cooling well wider than the map's diagonal is flat on the map (exp(-l^2 / 2 sigma^2) >
    0.6 everywhere): where the drone flies no longer decides what cools."""
    b = p.bounds
    diagonal = math.hypot(b.x_m[1] - b.x_m[0], b.y_m[1] - b.y_m[0])
    if not p.heat.sigma_max_m <= diagonal:
        raise ParameterConflict(
            f"heat.sigma_max_m must be at most the map's diagonal, {diagonal:.3g} m (bounds.x_m, bounds.y_m): a wider "
            f"cooling well is flat on the map, got {p.heat.sigma_max_m!r}"
        )


_TORQUE_KEYS = ("drone.mass_kg", "drone.gravity_m_s2", "drone.arm_m", "drone.yaw_moment_per_thrust_m")


def _attitude_resolved(p: Params) -> None:
    """At full differential thrust from rest, one physics step turns the drone by
    tau dt^2 / (2 J) about each axis (tau = 2 a f_max in roll and pitch, a = arm / sqrt(2);
    2 c_q f_max in yaw, sandbox/sim/mixer.py): at most MAX_STEP_ROTATION_RAD."""
    d = p.drone
    f_rotor = d.rotor_max_n()
    torques = (2.0 * d.arm_m / math.sqrt(2.0) * f_rotor,) * 2 + (2.0 * d.yaw_moment_per_thrust_m * f_rotor,)
    dt = p.sim.physics_dt_s
    for axis, tau, j in zip("xyz", torques, d.inertia_kg_m2, strict=True):
        least = tau * dt * dt / (2.0 * MAX_STEP_ROTATION_RAD)
        if not j >= least:
            raise ParameterConflict(
                f"drone.inertia_kg_m2's J_{axis} = {j:g} kg m^2 must be at least {least:.3g} kg m^2: the rotors' "
                f"{tau:.3g} N m would turn the drone by more than {MAX_STEP_ROTATION_RAD:g} rad in one physics "
                f"step ({_named(p, *_TORQUE_KEYS)}, "
                f"drone.rotor_thrust_max_n = {d.rotor_thrust_max_n}, {_named(p, 'sim.physics_hz')})"
            )


def _horizon_covers_the_hold(p: Params) -> None:
    """Every MPC holds its first input for one control period: a horizon shorter than that does
    not predict the period its own command acts for (and at 1e-300 s the OCP divides by zero)."""
    if not p.mpc.horizon_s >= p.sim.control_period_s:
        raise ParameterConflict(
            f"mpc.horizon_s must be at least one control period, sim.control_period_s = "
            f"{p.sim.control_period_s:g} s, got {p.mpc.horizon_s!r}"
        )


def _drag_step_stable(p: Params) -> None:
    """Bullet applies the drag c (w - v) explicitly, once per physics step: the relative velocity
    decays by c dt / m per step, stably and without overshoot only for c dt / m <= 1."""
    d = p.drone
    most = d.mass_kg / p.sim.physics_dt_s
    if not d.drag_coefficient_n_s_m <= most:
        raise ParameterConflict(
            f"drone.drag_coefficient_n_s_m must be at most m / dt = {most:.4g} N s/m "
            f"({_named(p, 'drone.mass_kg', 'sim.physics_hz')}), got {d.drag_coefficient_n_s_m!r}"
        )


#: The checks across sections without which the model means nothing, in this order (each
#: docstring says why): `Params.validate`.
_CONSISTENT = (
    _rays_reach_d_min,
    _heat_step_stable,
    _well_within_map,
    _attitude_resolved,
    _horizon_covers_the_hold,
    _drag_step_stable,
)

#: The checks that the drone can fly its bounds: `Params.validate(flyable=True)`, the default.
_FLYABLE = (_hover_reachable, _stoppable)
