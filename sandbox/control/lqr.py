"""The baseline: an LQR about hover that tracks a position (and velocity) reference.

The model is the one of equation (1), linearised at hover and discretised with a zero-order
hold over the control period dt:

    x_{k+1} - x* = Ad (x_k - x*) + Bd (u_k - u*),     u* = [m g, 0, 0, 0]
    u_k = u* - K (x_k - x_ref),   K = dlqr(Ad, Bd, Q, R)

The reference x_ref holds a position, a velocity and a yaw; everything else is zero. To keep
large steps inside the paper's bounds the position error is clipped to `max_pos_error_m`
(a step of 2 m is flown as a moving carrot), and the command is clipped to the input bounds.

`WaypointTracker` flies a list of waypoints in order at a cruise speed, one after the other
(the demo's controller until the NMPC exists): it moves a carrot along the straight segment with
a trapezoidal speed profile (accelerate and brake at `accel_m_s2`, cruise at `speed_m_s`:
speed = min(v_cruise, v_prev + a dt, sqrt(2 a d)) at distance d from the waypoint; the next
waypoint is taken once the carrot is on the current one and the drone within `tolerance_m`) and hands the
carrot's position, velocity and feed-forward attitude (theta = a_x / g, phi = -a_y / g at yaw 0)
to the LQR.

For controllers built on it (sandbox/control/baselines.py): `loop_start` makes the loop wrap to
that waypoint index (a lead-in flown once, then a cycle); `_update_target(obs)` is the hook that
chooses the target each period (a subclass may override it, as greedy does); `set_waypoints`
replaces the list in flight; `carrot_at_target()` says whether the carrot has stopped on the
current waypoint. The defaults keep the behaviour above.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from sandbox.control.base import ControllerInfo, Observation
from sandbox.model.layout import N_STATE, POS, S, make_state
from sandbox.model.quadrotor import QuadrotorModel
from sandbox.options import SettingError, as_points, check_range, settings_class
from sandbox.params import Params
from sandbox.scenario import Scenario

#: The range of every LQR weight (`LQRWeights`): its ratios at most 1e8.
WEIGHT_RANGE = (1e-4, 1e4)


@settings_class
@dataclass(frozen=True)
class LQRWeights:
    """Diagonal weights of the discrete LQR (units: per squared state / input unit).

    Every weight is a finite number in [WEIGHT_RANGE[0], WEIGHT_RANGE[1]] = [1e-4, 1e4]. Positive:
    R > 0 makes the gain unique, and a zero weight on pos, z or yaw leaves an integrator that no
    other weighted state observes, so the Riccati equation has no stabilising solution. (A zero on
    vel, vz, tilt or rates would still have one, those states being seen through the position and
    the yaw; the one rule refuses it too: 1e-4 weighs it 1e8 below the largest.) Bounded: the gain
    depends only on the weights' ratios, and scipy's Riccati solver (double precision) stops
    converging at ratios far beyond the range's 1e8 (docs/model.md, "Parameter ranges").
    """

    pos: float = 20.0  # x, y, per m^2
    vel: float = 8.0  # vx, vy, per (m/s)^2
    z: float = 40.0  # per m^2
    vz: float = 8.0  # per (m/s)^2
    tilt: float = 2.0  # phi, theta, per rad^2
    yaw: float = 2.0  # psi, per rad^2
    rates: float = 0.2  # Euler rates, per (rad/s)^2
    thrust: float = 0.5  # f_z, per N^2
    torque: float = 50.0  # each torque, per (N m)^2

    def __post_init__(self) -> None:
        low, high = WEIGHT_RANGE
        for f in dataclasses.fields(self):
            value = check_range(getattr(self, f.name), f"LQRWeights.{f.name}", 0.0, strict=True)
            if not low <= value <= high:
                raise ValueError(
                    f"LQRWeights.{f.name} must be in [{low:g}, {high:g}] (only the weights' ratios matter, "
                    f"and the Riccati solver needs them below 1e8), got {value!r}"
                )


def _check_weights(weights: object, what: str) -> None:
    """SettingError unless `weights` is None or an LQRWeights."""
    if weights is not None and not isinstance(weights, LQRWeights):
        raise SettingError(f"{what} must be an LQRWeights or None, got {weights!r}")


def dlqr(Ad: np.ndarray, Bd: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Gain K of the infinite-horizon discrete LQR (u = -K x)."""
    P = scipy.linalg.solve_discrete_are(Ad, Bd, Q, R)
    return np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)


class HoverLQR:
    """Track a reference x_ref (12-state) with an LQR designed once at hover."""

    name = "lqr"

    def __init__(self, params: Params, weights: LQRWeights | None = None, max_pos_error_m: float = 0.5):
        _check_weights(weights, "HoverLQR.weights")
        check_range(max_pos_error_m, "HoverLQR.max_pos_error_m", 0.0, strict=True)
        self.params = params
        self.model = QuadrotorModel(params.drone)
        self.weights = w = weights or LQRWeights()
        self.max_pos_error_m = max_pos_error_m
        dt = params.sim.control_period_s
        A, B = self.model.linearize(self.model.hover_state(), self.model.hover_input())
        Ad, Bd = self.model.discretize(A, B, dt, "zoh")
        q = np.zeros(N_STATE)
        q[[S.X, S.Y]] = w.pos
        q[S.Z] = w.z
        q[[S.VX, S.VY]] = w.vel
        q[S.VZ] = w.vz
        q[[S.PHI, S.THETA]] = w.tilt
        q[S.PSI] = w.yaw
        q[[S.PHI_DOT, S.THETA_DOT, S.PSI_DOT]] = w.rates
        r = np.array([w.thrust, w.torque, w.torque, w.torque])
        self.K = dlqr(Ad, Bd, np.diag(q), np.diag(r))
        self.u_hover = self.model.hover_input()
        self.u_lo, self.u_hi = params.u_lower(), params.u_upper()
        self.info = ControllerInfo()

    def command(self, x: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
        """u = u* - K (x - x_ref) with the position error clipped and u clipped to its bounds.

        K is designed at yaw 0, where a pitch moves the drone along x; the error is taken in the
        frame turned by the reference's yaw (positions, velocities and yaw; the dynamics are
        invariant under a rotation about z), so the gain is right at any heading. Fed the world
        frame, a tour started at yaw 1.5 rad pushed sideways and fell (docs/safety.md,
        "User-style worlds"); at reference yaw 0 the frame is the world's."""
        x, x_ref = np.asarray(x, dtype=float), np.asarray(x_ref, dtype=float)
        psi0 = float(x_ref[S.PSI])
        if psi0 != 0.0:
            c, sn = np.cos(psi0), np.sin(psi0)
            turn = np.array([[c, sn], [-sn, c]])  # world -> heading frame
            x, x_ref = x.copy(), x_ref.copy()
            for v in (x, x_ref):
                v[[S.X, S.Y]] = turn @ v[[S.X, S.Y]]
                v[[S.VX, S.VY]] = turn @ v[[S.VX, S.VY]]
                v[S.PSI] -= psi0
        err = x - x_ref
        norm = np.linalg.norm(err[POS])
        if norm > self.max_pos_error_m:
            err[POS] *= self.max_pos_error_m / norm
        err[S.PSI] = (err[S.PSI] + np.pi) % (2 * np.pi) - np.pi  # shortest way round in yaw
        return np.clip(self.u_hover - self.K @ err, self.u_lo, self.u_hi)


class WaypointTracker:
    """Fly waypoints in order (looping) with a moving carrot and the hover LQR.

    Controller interface: reset(scenario), act(obs) -> u. By default the waypoints are the
    scenario's POIs at the start altitude, in file order.
    """

    name = "baseline"

    def __init__(
        self,
        waypoints_m=None,
        speed_m_s: float | None = None,
        tolerance_m: float = 0.15,
        loop: bool = True,
        weights: LQRWeights | None = None,
        accel_m_s2: float = 0.5,
        loop_start: int = 0,
    ):
        owner = type(self).__name__
        self._waypoints_arg = None if waypoints_m is None else as_points(waypoints_m, 3, f"{owner}.waypoints_m")
        check_range(speed_m_s, f"{owner}.speed_m_s", 0.0, strict=True, optional=True)
        check_range(tolerance_m, f"{owner}.tolerance_m", 0.0, strict=True)
        check_range(accel_m_s2, f"{owner}.accel_m_s2", 0.0, strict=True)
        if not isinstance(loop, bool):
            raise SettingError(f"{owner}.loop must be true or false, got {loop!r}")
        if isinstance(loop_start, bool) or not isinstance(loop_start, (int, np.integer)) or loop_start < 0:
            raise SettingError(f"{owner}.loop_start must be a waypoint index, an integer >= 0, got {loop_start!r}")
        _check_weights(weights, f"{owner}.weights")
        self._speed_arg = speed_m_s
        self.tolerance_m = tolerance_m
        self.loop = loop
        self.loop_start = loop_start
        self.weights = weights
        self.accel_m_s2 = accel_m_s2
        self.info = ControllerInfo()

    def reset(self, scenario: Scenario) -> None:
        params = scenario.params
        self.lqr = HoverLQR(params, self.weights)
        self.waypoints = self._waypoints_arg if self._waypoints_arg is not None else scenario.poi_waypoints_m()
        if len(self.waypoints) == 0:
            raise ValueError("WaypointTracker: no waypoints (the scenario has no POIs; pass waypoints_m)")
        # cruise below the speed bound, so the carrot's lead does not push the drone past it
        self.speed_m_s = self._speed_arg or 0.7 * params.bounds.vxy_m_s
        self.dt = params.sim.control_period_s
        self.yaw = scenario.start_yaw_rad
        self.carrot = np.asarray(scenario.start_xyz_m, dtype=float)
        self.carrot_vel = np.zeros(3)
        self.target = 0
        self.info = ControllerInfo(extra={"target": 0})

    def set_waypoints(self, waypoints_m, target: int = 0, loop: bool | None = None) -> None:
        """Replace the waypoint list in flight; the carrot keeps its position and velocity."""
        waypoints = as_points(waypoints_m, 3, f"{type(self).__name__}.set_waypoints: waypoints_m")
        if isinstance(target, bool) or not isinstance(target, (int, np.integer)) or not 0 <= target < len(waypoints):
            raise ValueError(
                f"{type(self).__name__}.set_waypoints: target must be a waypoint index in [0, {len(waypoints) - 1}], "
                f"got {target!r}"
            )
        self.waypoints, self.target = waypoints, int(target)
        if loop is not None:
            self.loop = loop

    def carrot_at_target(self) -> bool:
        """True once the carrot has stopped on the current waypoint."""
        return bool(np.array_equal(self.carrot, self.waypoints[self.target]))

    def _update_target(self, obs: Observation) -> None:
        """Choose the waypoint to fly to; called at the start of every `act`.

        Default: the next waypoint once the carrot is on the current one and the drone within
        tolerance_m of it; after the last, wrap to loop_start when looping, else stay.
        """
        goal = self.waypoints[self.target]
        if self.carrot_at_target() and np.linalg.norm(obs.state[POS] - goal) < self.tolerance_m:
            if self.target + 1 < len(self.waypoints):
                self.target += 1
            elif self.loop:
                self.target = self.loop_start if 0 <= self.loop_start < len(self.waypoints) else 0

    def _advance_carrot(self) -> tuple[np.ndarray, np.ndarray]:
        """Move the carrot towards the current waypoint; returns its velocity and acceleration."""
        goal = self.waypoints[self.target]
        gap = goal - self.carrot
        dist = np.linalg.norm(gap)
        if dist < 1e-4:
            self.carrot, vel = goal.copy(), np.zeros(3)
        else:
            direction = gap / dist
            # trapezoidal profile: speed up and brake at accel_m_s2, cruise at speed_m_s; only the
            # part of the current velocity along the new direction carries over a corner
            v_along = max(0.0, float(self.carrot_vel @ direction))
            speed = min(self.speed_m_s, v_along + self.accel_m_s2 * self.dt, np.sqrt(2.0 * self.accel_m_s2 * dist))
            if dist <= speed * self.dt:
                self.carrot, vel = goal.copy(), np.zeros(3)
            else:
                self.carrot = self.carrot + direction * speed * self.dt
                vel = direction * speed
        acc = (vel - self.carrot_vel) / self.dt
        self.carrot_vel = vel
        return vel, acc

    def act(self, obs: Observation) -> np.ndarray:
        x = obs.state
        self._update_target(obs)
        vel, acc = self._advance_carrot()
        # feed-forward attitude of the carrot's acceleration (small angles: a_x = g theta, a_y = -g phi)
        g, c, s = self.lqr.model.drone.gravity_m_s2, np.cos(self.yaw), np.sin(self.yaw)
        theta_ref = (c * acc[0] + s * acc[1]) / g
        phi_ref = (s * acc[0] - c * acc[1]) / g
        x_ref = make_state(self.carrot, (phi_ref, theta_ref, self.yaw), vel)
        self.info.extra["target"] = self.target
        return self.lqr.command(x, x_ref)


class HoldPosition(WaypointTracker):
    """Hold the scenario's start pose (a single waypoint, no loop)."""

    name = "hover"

    def reset(self, scenario: Scenario) -> None:
        self._waypoints_arg = np.asarray(scenario.start_xyz_m, dtype=float).reshape(1, 3)
        self.loop = False
        super().reset(scenario)
