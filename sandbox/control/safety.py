"""A safety layer that wraps any controller: an obstacle filter on the ray readings and a recovery.

    obs --> [ inner controller ] --u_inner--> [ recovery switch ] --u_nom--> [ CBF filter ] --u--> plant
                                                 |  LQR hover at a                 |  CBF-QP on the
                                                 |  recovery point                 |  planar acceleration

`SafetyLayer(inner, settings)` implements the Controller protocol (sandbox/control/base.py) and
does not depend on the inner optimiser succeeding (docs/safety.md has the derivation, the
assumptions and the measured costs).

Recovery. The hover LQR of sandbox/control/lqr.py takes over when
- the inner controller returns a non-finite input or raises;
- it reports `info.fallback` for `fallback_steps` control periods in a row;
- the state leaves its feasible set: |phi|, |theta|, an Euler rate, |vx|, |vy| or |vz| past its
  bound (params.bounds) by a margin, the altitude outside bounds.z_m by a margin, the position
  off the map, or a ray closer than d_min - distance_margin_m.
It flies to a hover at a recovery point (where the drone was, led by its velocity, clipped into
the altitude band and the map, and pushed away from the obstacle points seen) and hands back
once the drone hovers well inside the set (hysteresis: every quantity below a fraction of its
bound, for `handback_hold_s`). At hand-back the inner controller is told to drop its warm start
(`handback_reset`). The recovery is never an open-loop input: it is a state feedback, for as
long as it is needed.

Filter. Every ray that hits gives an obstacle point in the world (p + d (cos(alpha + psi),
sin(alpha + psi))); the layer remembers the points it saw for `memory_s` (the four rays see
little at once; a remembered point covers the corner a ray has just swept past). For each of
the nearest points q the barrier is h = |p - q| - d_safe on the planar double integrator, with
the second-order (exponential) CBF condition

    h_ddot + 2 k h_dot + k^2 h >= 0,   h_dot = n.v,   h_ddot = n.a + (|v|^2 - (n.v)^2) / |p - q|,

n = (p - q) / |p - q|, evaluated at the state predicted `latency_s` ahead (the attitude loop
realises an acceleration with a lag). The planar acceleration the inner input commands is
estimated through the shared model (one RK4 step of sandbox/model/quadrotor.py, then the thrust
direction extrapolated by the attitude rate over `latency_s`). When it satisfies every
condition, the inner input goes through untouched; otherwise the QP

    min |a - a_des|^2 + rho s   s.t.  n_j.a >= b_j - s (each point),  |a_x|, |a_y| <= a_max,  s >= 0

(CVXPY, Clarabel) gives the closest safe acceleration, which the hover LQR realises (attitude
feed-forward theta = a_x / g, phi = -a_y / g in the heading frame, altitude held).

Actuator limits (`actuator_limits = "yaw-last"`). Whatever goes to the plant last (the inner
input, the filter's or the recovery's) is made one the four rotors can deliver: when a rotor
would leave [0, f_max], the roll and pitch torques are kept (the thrust gives way by the least
that fits them; they are scaled only when they alone exceed the rotors' spread), then the yaw
torque is scaled by the largest factor that fits with them (`desaturate`). The plant's own
per-rotor clip otherwise turns a large yaw torque into lost roll and pitch authority: a start
heading 1.5 rad away from the NMPC's yaw reference asked for 0.5 N m of yaw (the rotors give
about 0.2 N m at hover thrust), the plant flew zero roll and pitch torque and the drone turned
over in 1.2 s (docs/safety.md, "User-style worlds"). An input within the limits goes through
unchanged.

Rate guard (`rate_guard = "one-step"`). Outside the recovery, torques the model says take an
Euler rate past bounds.euler_rate_rad_s within one control period are changed by the least that
keeps it on the bound (`guard_rates`): the bound is the verdict's, whichever controller flies.

Everything the layer does is counted in `info.extra` ("shield_mode": "inner" | "filter" |
"recovery", and the "shield_*" counters); it never prints.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields
from typing import Any, Literal

import numpy as np

from sandbox.control.base import ControllerInfo, Observation
from sandbox.control.lqr import HoverLQR, LQRWeights
from sandbox.model.layout import EULER_RATE, N_INPUT, S, U, make_state
from sandbox.model.quadrotor import QuadrotorModel
from sandbox.model.rotations import euler_rate_matrix, rotation_zyx
from sandbox.options import check_choice, settings_class
from sandbox.scenario import Scenario
from sandbox.sim.mixer import N_ROTORS, Mixer

FilterKind = Literal["cbf-qp", "none"]
RecoveryAttitude = Literal["rate-limited", "lqr"]
HandbackReset = Literal["auto", "reset", "none"]
QPSolver = Literal["CLARABEL"]
ActuatorLimits = Literal["yaw-last", "none"]
RateGuard = Literal["one-step", "none"]
#: SafetySettings fields that must be > 0 (the other numbers, but distance_margin_m, are >= 0).
_POSITIVE_FIELDS = (
    "cbf_rate_1_s",
    "d_safe_m",
    "accel_max_m_s2",
    "slack_weight",
    "memory_cell_m",
    "influence_m",
    "hover_speed_m_s",
    "recovery_bandwidth_rad_s",
    "level_tilt_rad",
    "recovery_rate_rad_s",
    "attitude_bandwidth_rad_s",
)

#: The layer's modes, as logged in info.extra["shield_mode"].
MODES = ("inner", "filter", "recovery")
#: The recovery's LQR weights: cheaper torque (10 instead of 50), more tilt and velocity weight than
#: lqr.LQRWeights(), so the attitude reaches a braking tilt sooner (docs/safety.md: measured).
RECOVERY_WEIGHTS = LQRWeights(torque=10.0, tilt=5.0, rates=0.5, vel=20.0)

#: Why a recovery started (info.extra["shield_trigger"]).
TRIGGERS = ("nonfinite", "exception", "fallback", "tilt", "rate", "speed", "altitude", "map", "distance")


# ================================================================================================
# Settings
# ================================================================================================
@settings_class
@dataclass(frozen=True)
class SafetySettings:
    """Settings of the safety layer; every field is checked when the object is built.

    Attributes
    ----------
    filter : {"cbf-qp", "none"}
        The obstacle filter: the CBF quadratic program on the planar acceleration, or none
        (recovery only).
    qp_solver : {"CLARABEL"}
        The CVXPY solver of the filter's QP.
    d_safe_m : float or None
        Distance (m, drone centre to an obstacle point) the filter keeps: h = d - d_safe.
        None: params.bounds.d_min_m.
    cbf_rate_1_s : float
        k (1/s) of the second-order CBF condition h_ddot + 2 k h_dot + k^2 h >= 0: larger lets
        the drone approach faster and brake later.
    latency_s : float
        How far ahead (s) the condition is evaluated and the commanded tilt extrapolated: the lag
        between an input and the acceleration it produces.
    accel_max_m_s2 : float or None
        Bound on each planar acceleration component the filter may ask for (m/s^2).
        None: g tan(bounds.tilt_rad + tilt_margin_rad), the tilt at which the recovery would
        take over (at 2 m/s 1 m from a wall, g tan(bounds.tilt_rad) brakes too late: docs/safety.md).
    slack_weight : float
        rho of the QP's slack on the CBF rows, an exact (L1) penalty (the box on a stays hard, so
        the QP is always feasible: when braking within a_max cannot satisfy the condition, it brakes at a_max).
    memory_s : float
        How long (s) an obstacle point seen by a ray is remembered.
    memory_cell_m : float
        Remembered points closer than this (m) are merged (the latest kept).
    memory_max_points : int
        At most this many points are remembered (the oldest dropped).
    influence_m : float
        Points farther (m) than this from the drone are ignored by the filter.
    max_constraints : int
        The QP takes the nearest this many points (a fixed size: CVXPY builds the problem once).
    fallback_steps : int
        Consecutive control periods with `info.fallback` from the inner controller that start a
        recovery (its shifted previous plan is an open-loop input: a few periods only).
    tilt_margin_rad, rate_margin_rad_s, speed_margin_m_s, vz_margin_m_s, altitude_margin_m, map_margin_m : float
        How far past its bound (rad, rad/s, m/s, m/s, m, m) a state may go before the recovery
        takes over.
    distance_margin_m : float
        A ray closer than bounds.d_min_m - distance_margin_m (m) starts a recovery.
    recovery_weights : LQRWeights or None
        Weights of the recovery's (and the filter's) hover LQR. None: RECOVERY_WEIGHTS (a
        stiffer attitude loop than lqr.LQRWeights(): it brakes sooner, docs/safety.md).
    recovery_bandwidth_rad_s : float
        omega (rad/s) of the recovery's planar loop: a = omega^2 (p_rec - p) - 2 omega v
        (critically damped), realised through the LQR's attitude.
    recovery_attitude : {"lqr", "rate-limited"}
        How the recovery's planar acceleration becomes an input (default "lqr": the rate-limited
        one lost the drone on an unseen corner, docs/safety.md). "rate-limited": the LQR tracks
        an Euler-rate set-point clip(attitude_bandwidth_rad_s (eta_target - eta),
        +-recovery_rate_rad_s) from the current attitude (a reference governor: the attitude
        moves at most at the rate bound), and the thrust is the desired acceleration projected
        on the body z axis, f = m (a_des + g e3) . R e3 (a tilted drone is not pushed sideways
        while it levels). "lqr": the LQR given the target attitude at once and the thrust
        divided by cos(phi) cos(theta) (faster, past the rate bound: docs/safety.md). The
        filter's own acceleration: `filter_attitude`.
    filter_attitude : {"rate-limited", "lqr"}
        How the filter's safe acceleration becomes an input. "rate-limited" (default): the
        reference governor of the rate-limited recovery while |vx| and |vy| are within their
        bound plus speed_margin_m_s (normal flight: the Euler rates stay within theirs; at full
        authority the filter's turns broke the roll-rate bound in generated worlds, docs/safety.md),
        "lqr" beyond it (a drone flying past its speed bound at a wall brakes at once), and while
        the recovery flies (the filter's acceleration is then realised as the recovery's own,
        `recovery_attitude`: a bound is already broken and the governor delayed the escape from
        an unseen corner, docs/safety.md). "lqr": always as the recovery's "lqr", at once.
    recovery_rate_rad_s : float or None
        The rate-limited recovery's bound on its Euler-rate set-points (rad/s). None:
        bounds.euler_rate_rad_s.
    attitude_bandwidth_rad_s : float
        Gain (1/s) from attitude error to Euler-rate set-point in the rate-limited recovery.
    level_tilt_rad : float
        Past this tilt (rad) the recovery first levels the drone with a geometric (SO(3))
        attitude controller: the Euler-angle LQR about hover is not valid that far from hover.
    recovery_lead_s : float
        The recovery point leads the drone's position by velocity times this (s): a drone caught
        at speed stops ahead and need not turn back.
    recovery_clearance_m : float
        The recovery point is pushed to at least d_safe + this (m) from every remembered
        obstacle point; the hand-back needs every ray at least that far too.
    altitude_inset_m : float
        The recovery point's altitude is clipped into bounds.z_m shrunk by this (m).
    handback_fraction : float
        Hand back once |phi|, |theta|, the rates and the speeds are below this fraction of their
        bounds, the speed below `hover_speed_m_s`, for `handback_hold_s`.
    hover_speed_m_s : float
        Speed (m/s) below which the drone counts as hovering.
    handback_hold_s : float
        How long (s) the hand-back conditions must hold.
    min_recovery_s : float
        A recovery lasts at least this (s).
    handback_reset : {"auto", "reset", "none"}
        What the inner controller is told at hand-back: "auto" calls its `drop_warm_start()`
        when it has one (nothing otherwise); "reset" calls `reset(scenario)` (today the NMPC's
        only public way to drop its warm start; for the baselines it restarts the tour, for the
        CVXPY MPCs it rebuilds the problem); "none" tells it nothing.
    rate_guard : {"one-step", "none"}
        "one-step" (default): outside the recovery, torques that the model says take an Euler
        rate past bounds.euler_rate_rad_s by the end of the control period are changed by the
        least that keeps it at the bound (`guard_rates`; an input that keeps every rate inside
        goes through unchanged). The recovery is exempt (it may have to break a rate bound to
        stop short of a wall: docs/safety.md). "none": no guard.
    actuator_limits : {"yaw-last", "none"}
        "yaw-last" (default): an input (the inner controller's, the filter's or the recovery's)
        that would take a rotor outside [0, f_max] is replaced by the one `desaturate` gives
        (roll and pitch torques first, the thrust giving way, the yaw torque last); an input within
        the limits goes through unchanged. "none": the input goes to the plant as it is, and the
        plant clips each rotor (a large yaw torque then costs the roll and pitch torques).
    """

    filter: str = "cbf-qp"
    qp_solver: str = "CLARABEL"
    d_safe_m: float | None = None
    cbf_rate_1_s: float = 3.0
    latency_s: float = 0.1
    accel_max_m_s2: float | None = None
    slack_weight: float = 1e4
    memory_s: float = 10.0
    memory_cell_m: float = 0.05
    memory_max_points: int = 400
    influence_m: float = 3.0
    max_constraints: int = 12
    fallback_steps: int = 3
    tilt_margin_rad: float = 0.1
    rate_margin_rad_s: float = 0.5
    speed_margin_m_s: float = 0.2
    vz_margin_m_s: float = 0.2
    altitude_margin_m: float = 0.1
    map_margin_m: float = 0.1
    distance_margin_m: float = 0.0
    recovery_weights: LQRWeights | None = None
    recovery_bandwidth_rad_s: float = 2.0
    recovery_attitude: str = "lqr"
    filter_attitude: str = "rate-limited"
    recovery_rate_rad_s: float | None = None
    attitude_bandwidth_rad_s: float = 8.0
    recovery_lead_s: float = 0.25
    level_tilt_rad: float = 1.0
    recovery_clearance_m: float = 0.3
    altitude_inset_m: float = 0.2
    handback_fraction: float = 0.5
    hover_speed_m_s: float = 0.15
    handback_hold_s: float = 0.5
    min_recovery_s: float = 0.5
    handback_reset: str = "auto"
    rate_guard: str = "one-step"
    actuator_limits: str = "yaw-last"

    def __post_init__(self):
        check_choice(self.filter, FilterKind, "SafetySettings.filter")
        check_choice(self.qp_solver, QPSolver, "SafetySettings.qp_solver")
        check_choice(self.handback_reset, HandbackReset, "SafetySettings.handback_reset")
        check_choice(self.recovery_attitude, RecoveryAttitude, "SafetySettings.recovery_attitude")
        check_choice(self.filter_attitude, RecoveryAttitude, "SafetySettings.filter_attitude")
        check_choice(self.actuator_limits, ActuatorLimits, "SafetySettings.actuator_limits")
        check_choice(self.rate_guard, RateGuard, "SafetySettings.rate_guard")
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in (
                "filter",
                "qp_solver",
                "handback_reset",
                "recovery_weights",
                "recovery_attitude",
                "filter_attitude",
                "actuator_limits",
                "rate_guard",
            ):
                continue
            if value is None and f.name in ("d_safe_m", "accel_max_m_s2", "recovery_rate_rad_s"):
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"SafetySettings.{f.name} must be a finite number, got {value!r}")
            if f.name in ("memory_max_points", "max_constraints", "fallback_steps"):
                if not isinstance(value, int) or value < 1:
                    raise ValueError(f"SafetySettings.{f.name} must be an integer >= 1, got {value!r}")
            elif f.name == "distance_margin_m":
                continue  # may be negative: recover only once past d_min by |margin|
            elif f.name == "handback_fraction":
                if not 0 < value < 1:
                    raise ValueError(f"SafetySettings.handback_fraction must be in (0, 1), got {value!r}")
            elif value < 0 or (value == 0 and f.name in _POSITIVE_FIELDS):
                kind = "positive" if f.name in _POSITIVE_FIELDS else "non-negative"
                raise ValueError(f"SafetySettings.{f.name} must be {kind}, got {value!r}")
        if self.recovery_weights is not None and not isinstance(self.recovery_weights, LQRWeights):
            raise ValueError(
                f"SafetySettings.recovery_weights must be an LQRWeights or None, "
                f"got {type(self.recovery_weights).__name__}"
            )

    @classmethod
    def from_dict(cls, table: dict[str, Any] | None) -> SafetySettings:
        """Build from a TOML-like table; unknown keys raise ValueError listing the known ones."""
        from sandbox.options import check_known_keys

        table = check_known_keys(table, (f.name for f in fields(cls)), "safety setting")
        if isinstance(table.get("recovery_weights"), dict):
            table["recovery_weights"] = LQRWeights(**table["recovery_weights"])
        return cls(**table)


#: The settings' trigger margins all zero: `SafetyLayer._outside_bounds` checks the bounds themselves.
_NO_MARGINS = SafetySettings(
    tilt_margin_rad=0.0,
    rate_margin_rad_s=0.0,
    speed_margin_m_s=0.0,
    vz_margin_m_s=0.0,
    altitude_margin_m=0.0,
    map_margin_m=0.0,
    distance_margin_m=0.0,
)


# ================================================================================================
# Obstacle points seen by the rays
# ================================================================================================
class HitMemory:
    """World-frame obstacle points from the ray hits, remembered for memory_s."""

    def __init__(self, settings: SafetySettings, angles_rad, max_range_m: float):
        self.s = settings
        self.angles = np.asarray(angles_rad, dtype=float)
        self.max_range_m = float(max_range_m)
        self.points = np.zeros((0, 2))
        self.directions = np.zeros((0, 2))  # unit ray direction (world) each point was seen along
        self.times = np.zeros(0)

    def update(self, t_s: float, state: np.ndarray, distances_m: np.ndarray) -> np.ndarray:
        """Add this step's hits (those shorter than the max range); return them (k, 2)."""
        d = np.asarray(distances_m, dtype=float)
        hit = np.isfinite(d) & (d < self.max_range_m - 1e-6)
        if not hit.any() and (not len(self.times) or self.times.min() >= t_s - self.s.memory_s):
            return np.zeros((0, 2))  # nothing seen and nothing expires: the memory stays as it is
        heading = self.angles[hit] + state[S.PSI]
        rays = np.stack([np.cos(heading), np.sin(heading)], axis=1)
        new = state[[S.X, S.Y]] + d[hit, None] * rays
        # a diverged estimate (a tumbling drone's) gives points that are no place: not remembered,
        # and their grid cells (int64 below) would not be whole numbers
        placed = np.all(np.abs(new) < self.s.memory_cell_m * 2.0**62, axis=1)
        if not placed.all():
            new, rays = new[placed], rays[placed]
        pts = np.concatenate([self.points, new])
        dirs = np.concatenate([self.directions, rays])
        times = np.concatenate([self.times, np.full(len(new), t_s)])
        keep = times >= t_s - self.s.memory_s
        pts, dirs, times = pts[keep], dirs[keep], times[keep]
        if len(pts):
            # merge points in the same cell, keeping the latest (np.unique keeps the first: reverse)
            cells = np.floor(pts[::-1] / self.s.memory_cell_m).astype(np.int64)
            _, first = np.unique(cells, axis=0, return_index=True)
            idx = np.sort(len(pts) - 1 - first)
            pts, dirs, times = pts[idx], dirs[idx], times[idx]
        n = self.s.memory_max_points
        self.points, self.directions, self.times = pts[-n:], dirs[-n:], times[-n:]
        return new

    def nearest(self, xy: np.ndarray, k: int, radius_m: float, with_directions: bool = False):
        """Up to k remembered points within radius_m of xy, nearest first (m, 2) (and their rays)."""
        if not len(self.points):
            return (self.points, self.directions) if with_directions else self.points
        dist = np.linalg.norm(self.points - xy, axis=1)
        order = np.argsort(dist)
        order = order[dist[order] <= radius_m][:k]
        return (self.points[order], self.directions[order]) if with_directions else self.points[order]


# ================================================================================================
# The CBF quadratic program
# ================================================================================================
class CBFQP:
    """min |a - a_des|^2 + rho s s.t. N a >= b - s, |a| <= a_max (box), s >= 0; built once."""

    def __init__(self, n_rows: int, slack_weight: float, solver: str):
        import cvxpy as cp

        self.cp = cp
        self.a = cp.Variable(2)
        self.s = cp.Variable(nonneg=True)
        self.N = cp.Parameter((n_rows, 2))
        self.b = cp.Parameter(n_rows)
        self.a_des = cp.Parameter(2)
        self.a_max = cp.Parameter(nonneg=True)
        # exact (L1) penalty: the rows hold exactly whenever the box allows it
        objective = cp.Minimize(cp.sum_squares(self.a - self.a_des) + slack_weight * self.s)
        constraints = [self.N @ self.a >= self.b - self.s, cp.abs(self.a) <= self.a_max]
        self.problem = cp.Problem(objective, constraints)
        self.solver = solver
        self.n_rows = n_rows

    def solve(self, N: np.ndarray, b: np.ndarray, a_des: np.ndarray, a_max: float) -> tuple[np.ndarray | None, float]:
        """The filtered acceleration and the slack; (None, nan) when the solver fails or the data
        are not finite (a tumbling drone's state overflows them; CVXPY refuses such a parameter
        with a ValueError, which would end the run instead of the filter's own failure path)."""
        if not (np.isfinite(N).all() and np.isfinite(b).all() and np.isfinite(a_des).all() and math.isfinite(a_max)):
            return None, math.nan
        rows = np.zeros((self.n_rows, 2))
        rhs = np.full(self.n_rows, -1.0)  # padding rows 0 . a >= -1: always satisfied
        rows[: len(N)], rhs[: len(b)] = N, b
        self.N.value, self.b.value = rows, rhs
        self.a_des.value, self.a_max.value = np.asarray(a_des, float), float(a_max)
        try:
            self.problem.solve(solver=self.solver, warm_start=True)
        except self.cp.error.SolverError:
            return None, math.nan
        a_value, s_value = self.a.value, self.s.value
        if self.problem.status not in ("optimal", "optimal_inaccurate") or a_value is None or s_value is None:
            return None, math.nan
        return np.asarray(a_value, float), float(s_value)


def to_heading_frame(x: np.ndarray, psi0_rad: float) -> np.ndarray:
    """x seen from the world frame turned by psi0 about z: positions, velocities and yaw rotated.

    The dynamics (1) do not change under a rotation of the world about z, and phi, theta and the
    Euler rates are the same in both frames (R' = Rz(-psi0) R). The hover LQR is linearised at
    yaw 0, where a pitch moves the drone along x: fed the state in the frame of its reference's
    yaw, it is right at any yaw (fed a world-frame state at yaw pi, it pushes the wrong way).
    """
    c, sn = math.cos(psi0_rad), math.sin(psi0_rad)
    rot = np.array([[c, sn], [-sn, c]])
    out = np.array(x, dtype=float)
    out[[S.X, S.Y]] = rot @ out[[S.X, S.Y]]
    out[[S.VX, S.VY]] = rot @ out[[S.VX, S.VY]]
    out[S.PSI] = out[S.PSI] - psi0_rad
    return out


# ================================================================================================
# The layer
# ================================================================================================
class SafetyLayer:
    """Run `inner` behind the obstacle filter and the recovery; a Controller itself.

    Parameters
    ----------
    inner
        Any controller (sandbox/control/base.py's protocol).
    settings
        A SafetySettings; None for the defaults.
    barrier
        Optional ``barrier(p_xy, v_xy, points, d_safe_m, k_1_s) -> (N, b)``: the CBF rows
        n_j . a >= b_j for the drone at planar position p_xy (m) and velocity v_xy (m/s) against
        obstacle points (m, 2); replaces the layer's own (lesson 9 flies the student's).
    project
        Optional ``project(a_des, N, b, a_max) -> a``: the filter's QP (the closest planar
        acceleration to a_des meeting N a >= b within |a_x|, |a_y| <= a_max); replaces the
        layer's CVXPY problem (lesson 9).
    """

    def __init__(self, inner, settings: SafetySettings | None = None, barrier=None, project=None):
        if settings is not None and not isinstance(settings, SafetySettings):
            raise ValueError(f"SafetyLayer: settings must be a SafetySettings, got {type(settings).__name__}")
        for label, fn in (("barrier", barrier), ("project", project)):
            if fn is not None and not callable(fn):
                raise ValueError(f"SafetyLayer: {label} must be a function or None, got {type(fn).__name__}")
        self.barrier, self.project = barrier, project
        self.inner = inner
        self.settings = settings or SafetySettings()
        self.name = f"safe-{getattr(inner, 'name', type(inner).__name__)}"
        self.info = ControllerInfo()
        self._qp: CBFQP | None = None

    # -------------------------------------------------------------------------------------------
    def reset(self, scenario: Scenario) -> None:
        s, params = self.settings, scenario.params
        self.scenario, self.params = scenario, params
        self.inner.reset(scenario)
        self.dt = params.sim.control_period_s
        self.model = QuadrotorModel(params.drone)
        self.lqr = HoverLQR(params, s.recovery_weights or RECOVERY_WEIGHTS)
        self.g = params.drone.gravity_m_s2
        self.mass = params.drone.mass_kg
        b = params.bounds
        self.bounds = b
        self.d_min = b.d_min_m
        self.d_safe = b.d_min_m if s.d_safe_m is None else s.d_safe_m
        self.a_max = (
            self.g * math.tan(min(b.tilt_rad + s.tilt_margin_rad, 1.2))
            if s.accel_max_m_s2 is None
            else s.accel_max_m_s2
        )
        self.rate_limit = b.euler_rate_rad_s if s.recovery_rate_rad_s is None else s.recovery_rate_rad_s
        self.memory = HitMemory(s, params.sensors.angles_rad, params.sensors.max_range_m)
        self.mixer = Mixer(params.drone)
        if s.filter == "cbf-qp" and (self._qp is None or self._qp.n_rows != s.max_constraints):
            self._qp = CBFQP(s.max_constraints, s.slack_weight, s.qp_solver)
        self.mode = "inner"
        self._fallback_run = 0
        self._recovery_since = -math.inf
        self._calm_since: float | None = None
        self._rec_ref: np.ndarray | None = None
        self._tumbled = False
        self.counts = {
            "filter_steps": 0,
            "recovery_steps": 0,
            "recoveries": 0,
            "handbacks": 0,
            "inner_fallbacks": 0,
            "nonfinite": 0,
            "exceptions": 0,
            "qp_failures": 0,
            "desaturated_steps": 0,
            "rate_guard_steps": 0,
        }
        self.trigger_counts = dict.fromkeys(TRIGGERS, 0)
        self.trigger = ""
        self.info = ControllerInfo(extra=self._extra({}))

    # -------------------------------------------------------------------------------------------
    def act(self, obs: Observation) -> np.ndarray:
        t0 = time.perf_counter()
        self._inner_s = 0.0  # wall time of the inner controller's act, this step
        x = np.asarray(obs.state, dtype=float)
        self.memory.update(obs.t_s, x, obs.distances_m)
        inner_extra: dict[str, Any] = {}
        inner_status, inner_fallback = "not called", False
        u_inner = None
        reason = self._state_violation(x, obs.distances_m)
        if self.mode != "recovery":
            if reason is None:
                u_inner, reason, inner_status, inner_fallback, inner_extra = self._call_inner(obs)
            if reason is not None:
                self._start_recovery(obs, x, reason)
        elif self._may_hand_back(obs, x):
            self._hand_back()
            u_inner, reason, inner_status, inner_fallback, inner_extra = self._call_inner(obs)
            if reason is not None:
                self._start_recovery(obs, x, reason)

        if self.mode == "recovery":
            u_nom = self.recovery_command(x)
            self.counts["recovery_steps"] += 1
        else:
            assert u_inner is not None  # the inner controller's None comes with a reason: recovery
            u_nom = u_inner
        u, filtered, qp_s, slack = self._filter(x, u_nom, obs.t_s)
        u = self._limit(x, u)
        if filtered and self.mode != "recovery":
            self.mode = "filter"
            self.counts["filter_steps"] += 1
        elif self.mode == "filter" and not filtered:
            self.mode = "inner"

        extra = dict(inner_extra)
        total_s = time.perf_counter() - t0
        extra.update(
            self._extra(
                {
                    "shield_qp_time_s": qp_s,
                    "shield_slack": slack,
                    "shield_inner_status": inner_status,
                    "shield_time_s": total_s - self._inner_s,
                }
            )
        )  # the layer's own cost
        in_recovery = self.mode == "recovery"
        self.info = ControllerInfo(
            solve_time_s=total_s,
            status=f"recovery:{self.trigger}"
            if in_recovery
            else (f"filter ({inner_status})" if filtered else inner_status),
            # a step under recovery is reported as a fallback: the planner is not flying the drone
            fallback=bool(in_recovery or inner_fallback),
            extra=extra,
        )
        return u

    def _limit(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The actuator limits and the rate guard on the input about to go to the plant.

        Order: the rotors' limits first (what the plant will fly), the rate guard on that, and
        the limits again if the guard's torques leave them: guarding the inner controller's torques
        before the desaturation cut the yaw torque let the yaw torque's coupling into the Euler
        rates break the bound (measured in docs/safety.md, "User-style worlds")."""
        s = self.settings
        desaturated = guarded = False
        if s.actuator_limits == "yaw-last":
            feasible = desaturate(u, self.mixer)
            desaturated, u = feasible is not u, feasible
        if s.rate_guard == "one-step" and self.mode != "recovery" and np.all(np.isfinite(x)):
            safe = guard_rates(x, u, self.params.drone.inertia_kg_m2, self.bounds.euler_rate_rad_s, self.dt)
            guarded, u = safe is not u, safe
            if guarded and s.actuator_limits == "yaw-last":
                feasible = desaturate(u, self.mixer)
                desaturated, u = desaturated or feasible is not u, feasible
        self.counts["desaturated_steps"] += int(desaturated)
        self.counts["rate_guard_steps"] += int(guarded)
        return u

    # -------------------------------------------------------------------------------------------
    def _extra(self, more: dict[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = {
            "shield_mode": self.mode,
            "shield_trigger": self.trigger if self.mode == "recovery" else "",
        }
        out.update({f"shield_{k}": v for k, v in self.counts.items()})
        out.update({f"shield_trigger_{k}": v for k, v in self.trigger_counts.items()})
        out["shield_memory_points"] = len(self.memory.points) if hasattr(self, "memory") else 0
        out.update(more)
        return out

    def _call_inner(self, obs: Observation) -> tuple[np.ndarray | None, str | None, str, bool, dict[str, Any]]:
        """(u, failure reason or None, status, fallback flag, extra) of one call to the inner controller."""
        t0 = time.perf_counter()
        try:
            u = np.asarray(self.inner.act(obs), dtype=float)
        except Exception as exc:  # noqa: BLE001 - a supervisor: an inner controller's bug must not down the drone
            self._inner_s += time.perf_counter() - t0
            self.counts["exceptions"] += 1
            return None, "exception", f"exception: {type(exc).__name__}: {exc}"[:200], True, {}
        self._inner_s += time.perf_counter() - t0
        info = getattr(self.inner, "info", None) or ControllerInfo()
        extra = dict(info.extra) if isinstance(info.extra, dict) else {}
        if u.shape != (N_INPUT,) or not np.all(np.isfinite(u)):
            self.counts["nonfinite"] += 1
            return None, "nonfinite", info.status, True, extra
        if info.fallback:
            self.counts["inner_fallbacks"] += 1
            self._fallback_run += 1
            # outside the bounds (no margin) the optimiser failed because its start is infeasible:
            # its replayed plan is open loop from a state it cannot handle, so recover at once
            # (roll 0.6 rad: two replayed steps of hover thrust gave 0.55 m/s sideways, docs/safety.md)
            if self._fallback_run >= self.settings.fallback_steps or self._outside_bounds(obs):
                return None, "fallback", info.status, True, extra
        else:
            self._fallback_run = 0
        return u, None, info.status, bool(info.fallback), extra

    def _outside_bounds(self, obs: Observation) -> bool:
        """True when the state breaks a bound of params.bounds itself (margins 0)."""
        return self._state_violation(np.asarray(obs.state, dtype=float), obs.distances_m, margins=False) is not None

    def _state_violation(self, x: np.ndarray, d: np.ndarray, margins: bool = True) -> str | None:
        """Which part of the feasible set the state has left (by more than its margin; by
        anything with margins=False), or None."""
        b = self.bounds
        s = self.settings if margins else _NO_MARGINS
        v = np.asarray(x, dtype=float).tolist()  # Python floats: this runs every step (docs/speed.md)
        if not all(math.isfinite(e) for e in v):
            return "nonfinite"
        if max(abs(v[S.PHI]), abs(v[S.THETA])) > b.tilt_rad + s.tilt_margin_rad:
            return "tilt"
        if max(abs(v[S.PHI_DOT]), abs(v[S.THETA_DOT]), abs(v[S.PSI_DOT])) > b.euler_rate_rad_s + s.rate_margin_rad_s:
            return "rate"
        if (
            max(abs(v[S.VX]), abs(v[S.VY])) > b.vxy_m_s + s.speed_margin_m_s
            or abs(v[S.VZ]) > b.vz_m_s + s.vz_margin_m_s
        ):
            return "speed"
        if not b.z_m[0] - s.altitude_margin_m <= v[S.Z] <= b.z_m[1] + s.altitude_margin_m:
            return "altitude"
        if not (
            b.x_m[0] - s.map_margin_m <= v[S.X] <= b.x_m[1] + s.map_margin_m
            and b.y_m[0] - s.map_margin_m <= v[S.Y] <= b.y_m[1] + s.map_margin_m
        ):
            return "map"
        seen = [e for e in np.asarray(d, dtype=float).ravel().tolist() if e == e]  # the readings nanmin takes
        if seen and min(seen) < self.d_min - s.distance_margin_m:
            return "distance"
        return None

    def _start_recovery(self, obs: Observation, x: np.ndarray, reason: str) -> None:
        s, b = self.settings, self.bounds
        self.mode, self.trigger = "recovery", reason
        self.counts["recoveries"] += 1
        self.trigger_counts[reason] += 1
        self._recovery_since = obs.t_s
        self._calm_since = None
        self._fallback_run = 0
        finite = np.where(np.isfinite(x), x, 0.0)
        p = finite[[S.X, S.Y]] + s.recovery_lead_s * finite[[S.VX, S.VY]]
        p = self._push_away(p, self.d_safe + s.recovery_clearance_m)
        inset = min(s.altitude_inset_m, 0.25 * (b.z_m[1] - b.z_m[0]))
        z = float(np.clip(finite[S.Z], b.z_m[0] + inset, b.z_m[1] - inset))
        psi = float(finite[S.PSI])
        self._rec_ref = make_state((p[0], p[1], z), (0.0, 0.0, psi))
        self._tumbled = False

    def _push_away(self, p: np.ndarray, clearance_m: float) -> np.ndarray:
        """Move p to at least clearance_m from the remembered points, into the map.

        A point closer than clearance_m pushes p back along the ray it was seen along (a ray
        hit is a sample of a surface facing that ray: pushing radially away from one sample of
        a wall slides p along the wall, not off it).
        """
        b, s = self.bounds, self.settings
        lo = np.array([b.x_m[0], b.y_m[0]]) + clearance_m
        hi = np.array([b.x_m[1], b.y_m[1]]) - clearance_m
        p = np.clip(p, np.minimum(lo, hi), np.maximum(lo, hi))
        pts, dirs = self.memory.nearest(p, 64, clearance_m + s.influence_m, with_directions=True)
        for _ in range(20):  # a few sweeps of projections: enough between a wall and a corner
            moved = False
            for q, e in zip(pts, dirs, strict=True):  # one ray direction per remembered point
                if np.linalg.norm(p - q) < clearance_m - 1e-9:
                    depth = float((q - p) @ e)  # how far q lies ahead of p along its ray
                    p = p - (clearance_m - depth) * e
                    moved = True
            if not moved:
                break
        return p

    def _may_hand_back(self, obs: Observation, x: np.ndarray) -> bool:
        """True once the drone has hovered well inside its set for handback_hold_s."""
        s, b = self.settings, self.bounds
        f = s.handback_fraction
        d = np.asarray(obs.distances_m, dtype=float)
        calm = (
            np.all(np.isfinite(x))
            and max(abs(x[S.PHI]), abs(x[S.THETA])) <= f * b.tilt_rad
            and np.max(np.abs(x[EULER_RATE])) <= f * b.euler_rate_rad_s
            and np.linalg.norm(x[[S.VX, S.VY, S.VZ]]) <= min(s.hover_speed_m_s, f * b.vxy_m_s)
            and b.z_m[0] <= x[S.Z] <= b.z_m[1]
            and (not d.size or np.nanmin(d) >= self.d_safe + s.recovery_clearance_m * f)
        )
        if not calm:
            self._calm_since = None
            return False
        if self._calm_since is None:
            self._calm_since = obs.t_s
        return (
            obs.t_s - self._calm_since >= s.handback_hold_s - 1e-9
            and obs.t_s - self._recovery_since >= s.min_recovery_s - 1e-9
        )

    def _hand_back(self) -> None:
        self.mode, self.trigger = "inner", ""
        self.counts["handbacks"] += 1
        self._fallback_run = 0
        how = self.settings.handback_reset
        drop = getattr(self.inner, "drop_warm_start", None)
        if how == "auto" and callable(drop):
            drop()
        elif how == "reset":
            self.inner.reset(self.scenario)

    # -------------------------------------------------------------------------------------------
    def lqr_command(self, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """The hover LQR's input towards ref, computed in the frame of ref's yaw (any yaw)."""
        psi0 = float(ref[S.PSI])
        return self.lqr.command(to_heading_frame(x, psi0), to_heading_frame(ref, psi0))

    def planar_accel(self, x: np.ndarray, u: np.ndarray, lookahead_s: float) -> np.ndarray:
        """Planar acceleration (m/s^2, world) that input u is heading to: one RK4 step of the
        shared model over the control period, then the tilt extrapolated by its rate."""
        x1 = self.model.step_rk4(x, u, self.dt)
        eta = x1[[S.PHI, S.THETA, S.PSI]] + lookahead_s * x1[[S.PHI_DOT, S.THETA_DOT, S.PSI_DOT]]
        R = rotation_zyx(eta[0], eta[1], eta[2])
        return (u[U.FZ] / self.mass) * R[:2, 2]

    def cbf_rows(self, x: np.ndarray, a_now: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows (n_j, b_j) of the CBF conditions n_j . a >= b_j at the state latency_s ahead."""
        s = self.settings
        tau = s.latency_s
        p = x[[S.X, S.Y]] + tau * x[[S.VX, S.VY]] + 0.5 * tau**2 * a_now
        v = x[[S.VX, S.VY]] + tau * a_now
        pts = self.memory.nearest(x[[S.X, S.Y]], s.max_constraints, s.influence_m)
        if not len(pts):
            return np.zeros((0, 2)), np.zeros(0)
        if self.barrier is not None:
            N, b = self.barrier(p, v, pts, self.d_safe, s.cbf_rate_1_s)
            return np.asarray(N, dtype=float).reshape(len(pts), 2), np.asarray(b, dtype=float).reshape(len(pts))
        r = p - pts
        dist = np.maximum(np.linalg.norm(r, axis=1), 1e-6)
        n = r / dist[:, None]
        h = dist - self.d_safe
        h_dot = n @ v
        curvature = np.maximum(v @ v - h_dot**2, 0.0) / dist
        k = s.cbf_rate_1_s
        return n, -2.0 * k * h_dot - k * k * h - curvature

    def _filter(self, x: np.ndarray, u_nom: np.ndarray, t_s: float):
        """(u, filtered?, QP time s, slack) of the CBF filter applied to u_nom."""
        if self.settings.filter == "none" or not np.all(np.isfinite(x)):
            return u_nom, False, 0.0, 0.0
        s = self.settings
        if not len(self.memory.nearest(x[[S.X, S.Y]], s.max_constraints, s.influence_m)):
            return u_nom, False, 0.0, 0.0  # no remembered point within reach: cbf_rows gives no row
        R_now = rotation_zyx(x[S.PHI], x[S.THETA], x[S.PSI])
        a_now = (u_nom[U.FZ] / self.mass) * R_now[:2, 2]
        N, b = self.cbf_rows(x, a_now)
        if not len(b):
            return u_nom, False, 0.0, 0.0
        a_des = self.planar_accel(x, u_nom, s.latency_s)
        if np.all(N @ a_des >= b - 1e-9):
            return u_nom, False, 0.0, 0.0
        t0 = time.perf_counter()
        a_clip = np.clip(a_des, -self.a_max, self.a_max)
        if self.project is not None:
            a_out = np.asarray(self.project(a_clip, N, b, self.a_max), dtype=float).ravel()
            a_safe = a_out if a_out.shape == (2,) and np.all(np.isfinite(a_out)) else None
            slack = float(np.max(np.maximum(b - N @ a_safe, 0.0))) if a_safe is not None else math.nan
        else:
            assert self._qp is not None  # reset builds it whenever filter == "cbf-qp"
            a_safe, slack = self._qp.solve(N, b, a_clip, self.a_max)
        qp_s = time.perf_counter() - t0
        if a_safe is None:  # the solver failed: brake along the violated normals at a_max
            self.counts["qp_failures"] += 1
            gap = np.nan_to_num(b - N @ a_des, nan=np.inf)  # a non-finite row counts as the worst
            worst = np.nan_to_num(N[np.argmax(gap)])
            a_safe, slack = np.clip(worst * self.a_max, -self.a_max, self.a_max), math.nan
        # normal flight: the speeds within the recovery's trigger (bound + speed_margin_m_s), and
        # not the recovery's command being filtered (that one is realised as the recovery realises
        # its own: a bound is broken already, and governing its escape from an unseen corner kept
        # the drone in contact longer, docs/safety.md)
        in_flight = max(abs(x[S.VX]), abs(x[S.VY])) <= self.bounds.vxy_m_s + s.speed_margin_m_s
        if self.mode == "recovery":
            governed = s.recovery_attitude == "rate-limited" and not self._tumbled
        else:
            governed = s.filter_attitude == "rate-limited" and in_flight
        return self.realise(x, a_safe, rate_limited=governed), True, qp_s, slack

    def recovery_command(self, x: np.ndarray) -> np.ndarray:
        """Hover at the recovery point: a planar PD (critically damped at recovery_bandwidth_rad_s,
        position error clipped to 0.5 m) gives an acceleration, clipped to a_max, that `realise`
        turns into an attitude for the LQR. The cascade bounds the tilt the LQR is asked for: the
        full-state LQR fed a 2 m/s error saturated both torques and flipped the drone."""
        ref = self._rec_ref
        assert ref is not None  # set by _start_recovery, the only way into the recovery mode
        # obstacle points seen since the recovery began push its point further off (cheap)
        ref[[S.X, S.Y]] = self._push_away(ref[[S.X, S.Y]], self.d_safe + self.settings.recovery_clearance_m)
        if max(abs(x[S.PHI]), abs(x[S.THETA])) > self.settings.level_tilt_rad:
            # tumbled: every bound is far behind; once level, stop the drift at full authority
            # (rate-limited, seeded tumbles on the model were still drifting after 5 s: docs/safety.md)
            self._tumbled = True
            return self.level_command(x, float(ref[S.PSI]))
        w = self.settings.recovery_bandwidth_rad_s
        e = ref[[S.X, S.Y]] - x[[S.X, S.Y]]
        norm = float(np.linalg.norm(e))
        if norm > self.lqr.max_pos_error_m:
            e *= self.lqr.max_pos_error_m / norm
        a = w * w * e - 2.0 * w * x[[S.VX, S.VY]]
        norm = float(np.linalg.norm(a))
        if norm > self.a_max:
            a *= self.a_max / norm
        return self.realise(
            x,
            a,
            z_ref_m=float(ref[S.Z]),
            psi_ref_rad=float(ref[S.PSI]),
            rate_limited=self.settings.recovery_attitude == "rate-limited" and not self._tumbled,
        )

    def level_command(self, x: np.ndarray, psi_ref_rad: float) -> np.ndarray:
        """Level a drone tilted past level_tilt_rad (after a contact it may be upside down, where
        the Euler-angle LQR is meaningless): PD on SO(3), tau = -k_R e_R - k_w omega with
        e_R = vee(R_d^T R - R^T R_d) / 2 and R_d = Rz(psi_ref) (Lee et al.'s geometric attitude
        error), natural frequency 8 rad/s; thrust m g / R_33 while upright enough, a quarter of
        m g otherwise (not pushing the drone down while it turns over)."""
        R = rotation_zyx(x[S.PHI], x[S.THETA], x[S.PSI])
        Rd = rotation_zyx(0.0, 0.0, psi_ref_rad)
        E = Rd.T @ R - R.T @ Rd
        e_R = 0.5 * np.array([E[2, 1], E[0, 2], E[1, 0]])
        omega = euler_rate_matrix(x[S.PHI], x[S.THETA]) @ x[EULER_RATE]
        J = np.asarray(self.params.drone.inertia_kg_m2, dtype=float)
        wn = 8.0
        tau = -J * wn * wn * e_R - 2.0 * J * wn * omega
        tau += np.cross(omega, J * omega)  # cancel the gyroscopic term
        hover = self.params.drone.hover_thrust_n
        fz = hover / R[2, 2] if R[2, 2] > 0.5 else 0.25 * hover
        u = np.concatenate([[fz], tau])
        return np.clip(u, self.lqr.u_lo, self.lqr.u_hi)

    def realise(
        self,
        x: np.ndarray,
        a_xy: np.ndarray,
        z_ref_m: float | None = None,
        psi_ref_rad: float | None = None,
        rate_limited: bool = False,
    ) -> np.ndarray:
        """The hover LQR's input that tilts the drone to planar acceleration a_xy (m/s^2, world).

        The LQR gets the attitude of a_xy as its reference (theta = atan(a_fwd / g), phi =
        -atan(a_left / g) in the heading frame), the measured position and velocity (no error
        there) and the altitude z_ref_m (default: the current one clipped into the band).
        `rate_limited` (the recovery's "rate-limited" attitude, SafetySettings.recovery_attitude):
        the LQR gets the current attitude and an Euler-rate set-point towards that attitude,
        clipped to the rate limit, and the thrust is the desired acceleration projected on the
        body z axis.
        """
        b, s = self.bounds, self.settings
        psi = float(x[S.PSI]) if psi_ref_rad is None else psi_ref_rad
        c, sn = math.cos(psi), math.sin(psi)
        theta = math.atan2(c * a_xy[0] + sn * a_xy[1], self.g)
        phi = math.atan2(sn * a_xy[0] - c * a_xy[1], self.g)
        inset = min(s.altitude_inset_m, 0.25 * (b.z_m[1] - b.z_m[0]))
        z = float(np.clip(x[S.Z] if z_ref_m is None else z_ref_m, b.z_m[0] + inset, b.z_m[1] - inset))
        if not rate_limited:
            ref = make_state((x[S.X], x[S.Y], z), (phi, theta, psi), (x[S.VX], x[S.VY], 0.0))
            u = self.lqr_command(x, ref)
            # the hover LQR's thrust holds m g along body z; a tilted drone needs 1 / cos of it
            u[U.FZ] = min(u[U.FZ] / max(math.cos(x[S.PHI]) * math.cos(x[S.THETA]), 0.5), self.lqr.u_hi[U.FZ])
            return u
        # a reference governor on the attitude: no attitude error, a rate set-point towards the
        # target attitude within the rate bound (the LQR's rate feedback tracks it)
        error = np.array([phi - x[S.PHI], theta - x[S.THETA]])
        rate = np.clip(self.settings.attitude_bandwidth_rad_s * error, -self.rate_limit, self.rate_limit)
        ref = make_state((x[S.X], x[S.Y], z), (x[S.PHI], x[S.THETA], psi), (x[S.VX], x[S.VY], 0.0))
        ref[S.PHI_DOT], ref[S.THETA_DOT] = rate
        u = self.lqr_command(x, ref)
        # thrust: the desired acceleration (a_xy, and the LQR's vertical m a_z + m g) along body z;
        # at the target attitude it is the 1 / cos of the other branch, on the way it does not
        # push a drone that is still tilted the wrong way sideways (roll 0.6 rad: docs/safety.md)
        R = rotation_zyx(x[S.PHI], x[S.THETA], x[S.PSI])
        f = self.mass * float(np.asarray(a_xy, dtype=float) @ R[:2, 2]) + u[U.FZ] * R[2, 2]
        u[U.FZ] = float(np.clip(f, self.lqr.u_lo[U.FZ], self.lqr.u_hi[U.FZ]))
        return u


def _euler_accel(
    phi: float, theta: float, rates: tuple[float, float, float], tau: tuple[float, float, float], J
) -> tuple[float, float, float]:
    """eta_ddot of the shared model's Euler-Lagrange attitude dynamics (sandbox/model/quadrotor.py),
    T^-1 (J^-1 (tau - omega x J omega) - T_dot eta_dot) with omega = T eta_dot, T the Euler-rate
    matrix of sandbox/model/rotations.py; in Python floats (it runs every step: numpy's 3 x 3
    calls cost about ten times as much)."""
    cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    r0, r1, r2 = rates
    w0, w1, w2 = r0 - st * r2, cf * r1 + sf * ct * r2, -sf * r1 + cf * ct * r2
    j0, j1, j2 = J
    # J^-1 (tau - omega x J omega)
    a0 = (tau[0] - (j2 - j1) * w1 * w2) / j0
    a1 = (tau[1] - (j0 - j2) * w2 * w0) / j1
    a2 = (tau[2] - (j1 - j0) * w0 * w1) / j2
    # minus T_dot eta_dot (rotations.euler_rate_matrix_dot)
    v0 = a0 + ct * r1 * r2
    v1 = a1 + sf * r0 * r1 - (cf * ct * r0 - sf * st * r1) * r2
    v2 = a2 + cf * r0 * r1 + (sf * ct * r0 + cf * st * r1) * r2
    # T^-1 = [[1, sf tan(theta), cf tan(theta)], [0, cf, -sf], [0, sf / ct, cf / ct]]
    tt = st / ct
    return v0 + sf * tt * v1 + cf * tt * v2, cf * v1 - sf * v2, (sf * v1 + cf * v2) / ct


def guard_rates(x: np.ndarray, u: np.ndarray, inertia_kg_m2, bound_rad_s: float, dt_s: float) -> np.ndarray:
    """Torques changed by the least that keeps the Euler rates within +-bound after one period.

    The Euler rates one control period ahead under u held (a midpoint step of the shared model's
    attitude dynamics, `_euler_accel`); an entry past the bound is brought back to it through
    d eta_dot / d tau = dt T^-1 J^-1 at the midpoint (the rates are affine in the torques).

    Parameters
    ----------
    x : array (12,)
        The state.
    u : array (4,)
        [f_z (N), tau_phi, tau_theta, tau_psi (N m)].
    inertia_kg_m2 : (float, float, float)
        The principal inertias J.
    bound_rad_s : float
        bounds.euler_rate_rad_s.
    dt_s : float
        The control period, s.

    Returns
    -------
    array (4,)
        `u` itself (the same object) when every predicted rate lies within the bound; else u with
        its torques changed (the thrust unchanged).
    """
    v = np.asarray(x, dtype=float).tolist()
    phi, theta, rates = v[S.PHI], v[S.THETA], (v[S.PHI_DOT], v[S.THETA_DOT], v[S.PSI_DOT])
    tau = (float(u[U.TAU_PHI]), float(u[U.TAU_THETA]), float(u[U.TAU_PSI]))
    J = tuple(float(j) for j in inertia_kg_m2)
    h = 0.5 * dt_s
    k1 = _euler_accel(phi, theta, rates, tau, J)
    mid = tuple(r + h * k for r, k in zip(rates, k1, strict=True))
    k2 = _euler_accel(phi + h * rates[0], theta + h * rates[1], mid, tau, J)
    ahead = [r + dt_s * k for r, k in zip(rates, k2, strict=True)]
    if max(abs(a) for a in ahead) <= bound_rad_s:
        return u
    # tau' = tau + J T_mid (target - ahead) / dt puts the one-step rates on the target
    d = np.clip(ahead, -bound_rad_s, bound_rad_s) - np.asarray(ahead)
    T_mid = euler_rate_matrix(phi + h * rates[0], theta + h * rates[1])
    out = np.array(u, dtype=float)
    out[U.TAU_PHI : U.TAU_PSI + 1] = np.asarray(tau) + np.asarray(J) * (T_mid @ d) / dt_s
    return out


def _largest_fraction(base_n: np.ndarray, step_n: np.ndarray, f_max_n: float) -> float:
    """The largest s in [0, 1] with 0 <= base + s step <= f_max for every rotor (base within)."""
    s = 1.0
    for b, g in zip(base_n.tolist(), step_n.tolist(), strict=True):
        if g > 1e-12:
            s = min(s, (f_max_n - b) / g)
        elif g < -1e-12:
            s = min(s, -b / g)
    return max(s, 0.0)


def desaturate(u: np.ndarray, mixer: Mixer) -> np.ndarray:
    """An input the rotors can deliver: roll and pitch first, then the thrust, the yaw last.

    Parameters
    ----------
    u : array (4,)
        [f_z (N), tau_phi, tau_theta, tau_psi (N m)].
    mixer : sandbox.sim.mixer.Mixer
        The allocation and the rotor limit f_max (N) of the drone.

    Returns
    -------
    array (4,)
        `u` itself (the same object) when every rotor thrust A^-1 u lies in [0, f_max]. Else,
        with g the rotor thrusts of the roll and pitch torques alone (A^-1 [0, tau_phi,
        tau_theta, 0]): when their spread max g - min g fits in f_max, the torques are kept and
        the collective f_z / 4 is moved the least that puts every rotor inside (the thrust gives
        way, by as little as it can); otherwise the torques are scaled to spread over exactly
        [0, f_max]. The yaw torque is then scaled by the largest factor in [0, 1] that keeps
        every rotor inside. Roll and pitch keep the drone upright; the yaw torque is the rotors'
        weakest axis (a drag moment) and goes last, as in the mixers of flight stacks (PX4's
        yaw-last desaturation).
    """
    inv, f_max = mixer.allocation_inv, mixer.f_max_n
    f = inv @ u
    if float(f.min()) >= -1e-9 and float(f.max()) <= f_max + 1e-9:
        return u
    g = inv[:, U.TAU_PHI] * u[U.TAU_PHI] + inv[:, U.TAU_THETA] * u[U.TAU_THETA]
    lo, hi = float(g.min()), float(g.max())
    if hi - lo <= f_max:
        a = 1.0
        collective = min(max(float(u[U.FZ]) / N_ROTORS, -lo), f_max - hi)
    else:
        a = f_max / (hi - lo)
        collective = -a * lo
    base = collective + a * g
    b = _largest_fraction(base, inv[:, U.TAU_PSI] * u[U.TAU_PSI], f_max)
    return np.array([N_ROTORS * collective, a * u[U.TAU_PHI], a * u[U.TAU_THETA], b * u[U.TAU_PSI]])


__all__ = ["SafetyLayer", "SafetySettings", "HitMemory", "CBFQP", "MODES", "TRIGGERS", "desaturate", "guard_rates"]
