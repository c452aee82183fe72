"""A state estimator between the observation and the controller: an extended Kalman filter on the
shared model with a constant acceleration bias as augmented states (an offset-free MPC's estimator).

    obs(x_t, noisy) --> [ EKF: predict with the input the plant flew, update with obs ] --> (x_hat_t, d_hat)

Augmented state z = [iota (12, layout S) | d (3)], d a world-frame acceleration bias (m/s^2: a
wind's drag / m, a mass mismatch's g (1 - s), any constant force / m) that the model lacks. Each
control period:

- predict: iota <- Phi(iota, u) + the bias over one period (the shared model, RK4 with `substeps`
  steps, u the input the plant applied in that period, the delayed one when there is a delay;
  the bias adds d dt^2 / 2 to the position and d dt to the velocity, exactly, since position and
  velocity feed back into nothing in the model), d <- d; the covariance
  P <- F P F' + Q with F the Jacobian of that map at the estimate (the Jacobian of the RK4 map, by
  casadi, plus the bias's columns);
- update: the observation y = iota + v (all 12 entries, noise v ~ N(0, R)), the yaw innovation
  wrapped to (-pi, pi], the Joseph form for P.

The gain (`KalmanSettings.gain`). "full" is the EKF above, the covariance carried through the
Jacobian at the estimate each period (the Jacobian's casadi call is most of an update).
"scheduled", the default, uses the gains the same recursion gives at the hover linearisation:
computed once (from the first observation's covariance until they settle, a few hundred periods;
cached per process), so an update is one casadi call of the period's model (through fixed numpy
buffers) and a 15 x 12 product (the cost of each: docs/robustness.md, "Fourth round"). The hover
linearisation is invariant under a rotation of the world (x, y) pairs (position, velocity, bias)
about z with the yaw, and so is the noise model (the same std on x and y), so the gain at yaw
psi is the one at 0 turned by psi: exact at hover for every yaw. Away from hover (tilted, thrust
off m g) the full filter's gain differs; on manoeuvring flights to 0.4 rad of tilt the two
estimates differ by less than a fifth of the full filter's own error (tests/test_estimation.py,
docs/robustness.md).

`LatencyIdentifier` (below) weighs the filter's rate innovation to identify the plant's input
delay from the flight (the compensation's latency_steps = "auto").

The noise covariances are the estimator's design, fixed and documented (`KalmanSettings`), not
read from a scenario's `[disturbances]` table: a controller does not know the plant's noise
settings any more than its delay. The defaults are the observation noise the robustness matrix
declares (2 cm, 1 deg; sandbox/robustness.py), a small floor on the velocity and rate channels,
and a bias random walk sized to the gusts the matrix flies (docs/robustness.md, "A Kalman filter
between the observation and the controller"). The filter is what removes the attitude noise from
the bias estimate: the old velocity-innovation observer (sandbox/control/compensation.py) predicts
from the *observed* attitude, so each period's innovation carries g times its noise; here the
attitude comes from the estimate, which integrates the (exact) rates and averages the observed
attitude over many periods.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields
from typing import Any, Literal

import casadi as ca
import numpy as np

from sandbox.model.layout import EULER, EULER_RATE, N_INPUT, N_STATE, POS, TAU, VEL, S
from sandbox.model.quadrotor import QuadrotorModel
from sandbox.options import settings_class

#: The augmented state: iota (layout S), then the bias d (x, y, z), m/s^2.
BIAS = slice(N_STATE, N_STATE + 3)
N_AUGMENTED = N_STATE + 3
#: KalmanSettings.gain's choices.
GAINS = ("scheduled", "full")
#: The world-frame (x, y) pairs of the augmented state a rotation about z turns: position,
#: velocity, bias. The hover linearisation is invariant under a yaw rotation of these (module
#: docstring), which is what lets one gain computed at yaw 0 serve every yaw.
_YAW_PAIRS: tuple[tuple[int, int], ...] = ((int(S.X), int(S.Y)), (int(S.VX), int(S.VY)), (N_STATE, N_STATE + 1))


@settings_class
@dataclass(frozen=True)
class KalmanSettings:
    """The EKF's noise model (standard deviations); every field is checked when the object is built.

    Attributes
    ----------
    position_std_m : float
        Observation noise on x, y, z (m).
    attitude_std_rad : float
        Observation noise on phi, theta, psi (rad); 1 deg by default.
    velocity_std_m_s : float
        Observation noise on vx, vy, vz (m/s): a floor (the matrix's observations have none).
    euler_rate_std_rad_s : float
        Observation noise on the Euler-angle rates (rad/s): a floor.
    acceleration_process_std_m_s2 : float
        White unmodelled acceleration beyond the bias, per control period (m/s^2): enters the
        velocity as this x dt and the position as this x dt^2 / 2.
    angular_acceleration_process_std_rad_s2 : float
        White unmodelled angular acceleration per control period (rad/s^2), likewise on the rates
        and the attitude.
    bias_walk_m_s2_sqrt_s : float
        The bias's random walk (m/s^2 per sqrt(s)): its variance grows by this^2 x dt per period.
        It sets the estimate's bandwidth against the velocity channel's noise. The default is
        the rate at which a drag bias c (w - v) / m changes: through the drone's own velocity,
        c a / m = 0.94 m/s^3 at a manoeuvre's a = 4 m/s^2 (c = 0.3 N s/m, m = 1.28 kg), and
        through the gusts, c sigma_w sqrt(2 / tau) / m = 0.23 (1 m/s, 2 s): sqrt(0.94^2 +
        0.23^2) = 0.97, rounded to 1 (docs/robustness.md: the gusts alone, 0.3, was too slow).
    initial_bias_std_m_s2 : float
        The bias's prior std at the first observation (m/s^2; the prior mean is 0): large, so
        the first periods take nearly the whole measured bias.
    gain : {"scheduled", "full"}
        "full": the EKF, the covariance propagated through the Jacobian at the estimate every
        period; "scheduled": the gains the same recursion gives at the
        hover linearisation, computed once (the sequence from the first observation's covariance
        to the steady state) and rotated to the estimate's yaw, so an update is one evaluation of
        the period's model and a 15 x 12 product (module docstring; docs/robustness.md, "Fourth
        round").
    """

    position_std_m: float = 0.02
    attitude_std_rad: float = math.radians(1.0)
    velocity_std_m_s: float = 0.005
    euler_rate_std_rad_s: float = 0.005
    acceleration_process_std_m_s2: float = 0.05
    angular_acceleration_process_std_rad_s2: float = 0.5
    bias_walk_m_s2_sqrt_s: float = 1.0
    initial_bias_std_m_s2: float = 2.0
    gain: Literal["scheduled", "full"] = "scheduled"

    def __post_init__(self) -> None:
        from sandbox.options import check_choice

        check_choice(self.gain, GAINS, "KalmanSettings.gain")
        for f in fields(self):
            if f.name == "gain":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and 0 < value < math.inf):
                raise ValueError(f"KalmanSettings.{f.name} must be a finite number > 0, got {value!r}")

    @classmethod
    def from_dict(cls, table: dict[str, Any] | None) -> KalmanSettings:
        """Build from a TOML-like table; unknown keys raise ValueError listing the known ones."""
        from sandbox.options import check_known_keys

        table = check_known_keys(table, (f.name for f in fields(cls)), "kalman setting")
        return cls(**table)

    def observation_covariance(self) -> np.ndarray:
        """R (N_STATE x N_STATE), diagonal, layout S."""
        std = np.zeros(N_STATE)
        std[POS], std[EULER] = self.position_std_m, self.attitude_std_rad
        std[VEL], std[EULER_RATE] = self.velocity_std_m_s, self.euler_rate_std_rad_s
        return np.diag(std**2)

    def process_covariance(self, dt_s: float) -> np.ndarray:
        """Q (N_AUGMENTED x N_AUGMENTED) per control period of dt_s (s): a white acceleration held
        over the period on the translational and rotational chains, a random walk on the bias."""
        q = np.zeros((N_AUGMENTED, N_AUGMENTED))
        for value, position, velocity in (
            (self.acceleration_process_std_m_s2, POS, VEL),
            (self.angular_acceleration_process_std_rad_s2, EULER, EULER_RATE),
        ):
            g = np.array([0.5 * dt_s**2, dt_s]) * value  # the held acceleration's effect on (p, v)
            for i in range(3):
                idx = [position.start + i, velocity.start + i]
                q[np.ix_(idx, idx)] += np.outer(g, g)
        q[BIAS, BIAS] = np.eye(3) * self.bias_walk_m_s2_sqrt_s**2 * dt_s
        return q


#: The scheduled gains, by (drone, torque map, period, substeps, settings): computed once a process.
_SCHEDULES: dict[tuple[Any, ...], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
#: The schedule's length bound (periods); the default noise model converges in far fewer.
_SCHEDULE_MAX = 5000


class _Evaluator:
    """A casadi Function called through fixed numpy buffers (casadi's FunctionBuffer): the same
    arithmetic as `f(x, u)`, without converting the arguments and results to DM and back (which
    is most of a small Function's call: docs/robustness.md has the figures).
    The outputs are views of the buffers, overwritten by the next call: copy what is kept."""

    def __init__(self, f: ca.Function):
        self.f = f
        self._buffers: tuple[Any, Any, list[np.ndarray], list[np.ndarray]] | None = None

    def __getstate__(self) -> dict[str, Any]:  # a FunctionBuffer does not pickle: rebuilt on use
        return {"f": self.f, "_buffers": None}

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        if self._buffers is None:
            buf, evaluate = self.f.buffer()
            ins = [np.zeros(self.f.nnz_in(i)) for i in range(self.f.n_in())]
            outs = [np.zeros(self.f.nnz_out(i)) for i in range(self.f.n_out())]
            for i, a in enumerate(ins):
                buf.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]  # the stub wants a size
            for i, a in enumerate(outs):
                buf.set_res(i, memoryview(a))  # type: ignore[call-arg, arg-type]
            self._buffers = (buf, evaluate, ins, outs)
            self._shaped = [
                o.reshape(self.f.size_out(i), order="F") if self.f.size2_out(i) > 1 else o for i, o in enumerate(outs)
            ]
        _, evaluate, ins, _ = self._buffers
        for a, value in zip(ins, args, strict=True):
            a[:] = value
        evaluate()
        return self._shaped


def _whitener(covariance: np.ndarray) -> np.ndarray:
    """L^-1 with L L' = covariance (Cholesky): L^-1 r has the identity covariance."""
    return np.linalg.inv(np.linalg.cholesky(covariance))


def all_finite(a: np.ndarray) -> bool:
    """All entries finite. (Not the one-reduction sum: a sum of large finite entries overflows to
    inf and reads as not finite, and inf - inf warns, docs/speed.md.)"""
    return bool(np.isfinite(a).all())


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class KalmanEstimator:
    """The EKF of the module docstring.

    Parameters
    ----------
    model : QuadrotorModel
        The controllers' (nominal) model.
    dt_s : float
        The control period, s.
    settings : KalmanSettings, optional
        The noise model, and the gain ("scheduled" or "full").
    substeps : int
        RK4 steps per period of the prediction.
    bias_max_m_s2 : float
        Each axis of the bias estimate is clipped to +- this (m/s^2): an innovation from a
        collision or a recovery cannot drive it away.
    """

    def __init__(
        self,
        model: QuadrotorModel,
        dt_s: float,
        settings: KalmanSettings | None = None,
        substeps: int = 4,
        bias_max_m_s2: float = 4.0,
    ):
        self.model, self.dt_s, self.substeps = model, float(dt_s), int(substeps)
        self.settings = settings or KalmanSettings()
        self.bias_max_m_s2 = float(bias_max_m_s2)
        self.R = self.settings.observation_covariance()
        self.Q = self.settings.process_covariance(self.dt_s)
        # one period of the model (RK4, substeps) and its Jacobian in x, as one casadi Function
        x_sym, u_sym = ca.SX.sym("x", N_STATE), ca.SX.sym("u", N_INPUT)
        x_next = x_sym
        for _ in range(self.substeps):
            x_next = model.rk4_sym(self.dt_s / self.substeps)(x_next, u_sym)
        self._period = _Evaluator(
            ca.Function("ekf_period", [x_sym, u_sym], [x_next, ca.densify(ca.jacobian(x_next, x_sym))])
        )
        # the period alone (the scheduled gain needs no Jacobian): a tenth of the instructions
        self._period_state = _Evaluator(ca.Function("ekf_period_state", [x_sym, u_sym], [x_next], {"cse": True}))
        self.gains: np.ndarray | None = None  # the schedule, (n, N_AUGMENTED, N_STATE)
        self.rate_covariances: np.ndarray | None = None  # the rates' innovation covariance, (n, 3, 3)
        if self.settings.gain == "scheduled":
            self.gains, self.rate_covariances = self._schedule()
        self.z: np.ndarray | None = None  # the estimate, layout BIAS appended to S
        self.P = np.zeros((N_AUGMENTED, N_AUGMENTED))
        self.n_rejected = 0  # observations or predictions that were not finite (skipped)
        self.n_corrections = 0  # corrections since the last initialisation (the schedule's index)
        #: The last correction's innovation of the Euler-angle rates (rad/s, observed - predicted)
        #: and the covariance the filter gives it (P's rate block + R's): what the latency
        #: identification (LatencyIdentifier) weighs its hypotheses with.
        self.rate_innovation: np.ndarray | None = None
        self.rate_innovation_cov: np.ndarray | None = None
        #: L^-1 with L L' = rate_innovation_cov (L^-1 r is the whitened innovation).
        self.rate_whitener: np.ndarray | None = None

    def _schedule(self) -> tuple[np.ndarray, np.ndarray]:
        """The gains of the recursion at the hover linearisation (yaw 0), from the first
        observation's covariance until they change by less than 1e-9 of their size, and the rates'
        innovation covariances (cached per model, period and settings)."""
        key = (self.model.drone, self.model.torque_map, self.dt_s, self.substeps, self.settings)
        if key not in _SCHEDULES:
            F = self.transition_jacobian(self.model.hover_state((0.0, 0.0, 0.0)), self.model.hover_input())
            P = self._initial_covariance()
            gains, covs = [], []
            for _ in range(_SCHEDULE_MAX):
                P = F @ P @ F.T + self.Q
                S_cov = P[:N_STATE, :N_STATE] + self.R
                K = np.linalg.solve(S_cov, P[:N_STATE, :]).T
                gains.append(K)
                covs.append(S_cov[EULER_RATE, EULER_RATE].copy())
                IKH = np.eye(N_AUGMENTED)
                IKH[:, :N_STATE] -= K
                P = IKH @ P @ IKH.T + K @ self.R @ K.T
                if len(gains) > 1 and np.abs(K - gains[-2]).max() <= 1e-9 * np.abs(K).max():
                    break
            _SCHEDULES[key] = (np.array(gains), np.array(covs), np.array([_whitener(c) for c in covs]))
        gains_, covs_, self._rate_whiteners = _SCHEDULES[key]
        return gains_, covs_

    @property
    def state(self) -> np.ndarray:
        """The estimate of iota (layout S)."""
        if self.z is None:
            raise RuntimeError("KalmanEstimator.state: no observation yet (call update first)")
        return self.z[:N_STATE].copy()

    @property
    def bias_m_s2(self) -> np.ndarray:
        """The estimate of d (x, y, z), m/s^2, world frame."""
        return np.zeros(3) if self.z is None else self.z[BIAS].copy()

    def step_model(self, x: np.ndarray, u: np.ndarray, bias_m_s2: np.ndarray) -> np.ndarray:
        """One control period of the model under u held, plus the bias."""
        x = self._period(x, u)[0].copy()
        x[POS] += 0.5 * bias_m_s2 * self.dt_s**2
        x[VEL] += bias_m_s2 * self.dt_s
        return x

    def transition_jacobian(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """F = d z_next / d z at (x, u): the Jacobian of the period's RK4 map and the bias's columns."""
        F = np.eye(N_AUGMENTED)
        F[:N_STATE, :N_STATE] = self._period(x, u)[1]
        F[POS, BIAS] = np.eye(3) * 0.5 * self.dt_s**2
        F[VEL, BIAS] = np.eye(3) * self.dt_s
        return F

    def reset(self) -> None:
        self.z, self.n_rejected, self.n_corrections = None, 0, 0
        self.rate_innovation = self.rate_innovation_cov = self.rate_whitener = None

    def _initial_covariance(self) -> np.ndarray:
        P = np.zeros((N_AUGMENTED, N_AUGMENTED))
        P[:N_STATE, :N_STATE] = self.R
        P[BIAS, BIAS] = np.eye(3) * self.settings.initial_bias_std_m_s2**2
        return P

    def initialise(self, y: np.ndarray, bias_m_s2: np.ndarray | None = None) -> None:
        """The first observation: the estimate is it, with the observation's covariance; d = 0
        (or bias_m_s2, kept across a restart) with the prior std."""
        d = np.zeros(3) if bias_m_s2 is None else np.asarray(bias_m_s2, dtype=float)
        self.z = np.concatenate([np.asarray(y, dtype=float), d])
        self.P = self._initial_covariance()
        self.n_corrections = 0

    def predict(self, u_applied: np.ndarray) -> None:
        """Propagate the estimate over the period in which the plant flew u_applied."""
        assert self.z is not None
        x, d = self.z[:N_STATE], self.z[BIAS]
        jac: np.ndarray | None = None
        if self.gains is not None:  # scheduled: the state alone (the covariance is the schedule's)
            x_next = self._period_state(x, u_applied)[0].copy()
        else:
            x_next, jac = (a.copy() for a in self._period(x, u_applied))
        x_next[POS] += 0.5 * d * self.dt_s**2
        x_next[VEL] += d * self.dt_s
        if not all_finite(x_next):
            self.n_rejected += 1
            return
        self.z = np.concatenate([x_next, d])
        if jac is not None:
            F = np.eye(N_AUGMENTED)
            F[:N_STATE, :N_STATE] = jac
            F[POS, BIAS] = np.eye(3) * 0.5 * self.dt_s**2
            F[VEL, BIAS] = np.eye(3) * self.dt_s
            self.P = F @ self.P @ F.T + self.Q

    def correct(self, y: np.ndarray) -> None:
        """The measurement update with the observed state y (layout S)."""
        assert self.z is not None
        y = np.asarray(y, dtype=float)
        if not all_finite(y):
            self.n_rejected += 1
            return
        r = y - self.z[:N_STATE]
        r[S.PSI] = _wrap(r[S.PSI])
        self.rate_innovation = r[EULER_RATE].copy()
        if self.gains is not None:
            assert self.rate_covariances is not None
            n = min(self.n_corrections, len(self.gains) - 1)
            self.rate_innovation_cov = self.rate_covariances[n]
            self.rate_whitener = self._rate_whiteners[n]
            # the gain at yaw psi is T K0 T' with T turning the world (x, y) pairs by psi
            c, s = math.cos(self.z[S.PSI]), math.sin(self.z[S.PSI])
            for i, j in _YAW_PAIRS[:2]:
                r[i], r[j] = c * r[i] + s * r[j], -s * r[i] + c * r[j]
            dz = self.gains[n] @ r
            for i, j in _YAW_PAIRS:
                dz[i], dz[j] = c * dz[i] - s * dz[j], s * dz[i] + c * dz[j]
            self.z = self.z + dz
        else:
            P = self.P
            innovation_cov = P[:N_STATE, :N_STATE] + self.R
            self.rate_innovation_cov = innovation_cov[EULER_RATE, EULER_RATE].copy()
            self.rate_whitener = _whitener(self.rate_innovation_cov)
            K = np.linalg.solve(innovation_cov, P[:N_STATE, :]).T  # P H' S^-1, H = [I 0]
            self.z = self.z + K @ r
            IKH = np.eye(N_AUGMENTED)
            IKH[:, :N_STATE] -= K
            self.P = IKH @ P @ IKH.T + K @ self.R @ K.T
        self.z[S.PSI] = _wrap(self.z[S.PSI])
        self.z[BIAS] = np.clip(self.z[BIAS], -self.bias_max_m_s2, self.bias_max_m_s2)
        self.n_corrections += 1

    def update(self, y: np.ndarray, u_applied: np.ndarray | None) -> np.ndarray:
        """One period: predict with the input the plant flew since the last observation (None at
        the first), correct with y; returns the state estimate (layout S)."""
        if self.z is None or u_applied is None:
            self.initialise(y)
        else:
            self.predict(u_applied)
            self.correct(y)
            if not (all_finite(self.z) and (self.gains is not None or all_finite(self.P))) and all_finite(y):
                # a tumbling drone's linearisation overflows the covariance: start again from y
                self.n_rejected += 1
                self.initialise(y)
        return self.state

    def steady_gain(self, x: np.ndarray, u: np.ndarray, iterations: int = 2000) -> tuple[np.ndarray, np.ndarray]:
        """The steady-state Kalman gain K and predicted covariance P of the linearisation at the
        equilibrium (x, u), by iterating the Riccati recursion (used by the tests and the docs)."""
        F = self.transition_jacobian(x, u)
        P = np.eye(N_AUGMENTED)
        for _ in range(iterations):
            K = np.linalg.solve(P[:N_STATE, :N_STATE] + self.R, P[:N_STATE, :]).T
            IKH = np.eye(N_AUGMENTED)
            IKH[:, :N_STATE] -= K
            P_post = IKH @ P @ IKH.T + K @ self.R @ K.T
            P = F @ P_post @ F.T + self.Q
        K = np.linalg.solve(P[:N_STATE, :N_STATE] + self.R, P[:N_STATE, :]).T
        return K, P


@settings_class
@dataclass(frozen=True)
class LatencyIdentificationSettings:
    """How `LatencyIdentifier` decides the plant's input delay (whole control periods) from the
    flight; every field is checked when the object is built.

    Attributes
    ----------
    max_steps : int
        The candidates are 0 .. max_steps periods (>= 1).
    false_alarm_per_period : float
        The probability, per period and candidate, that the evidence test passes for a wrong
        candidate when the filter's noise model holds (in (0, 0.5)): the evidence threshold is
        z^2 with z its normal quantile (z = 6.0, 36, at 1e-9; class docstring).
    margin : float
        A candidate replaces the current delay only when its residual energy is below this
        fraction of the current one's (in (0, 1)): 0.25, half the rms. The smallest candidate
        whose energy is within 1 / margin of the best is the one chosen, so an input that lies
        between two delays (a rotor lag) keeps the smaller.
    memory_s : float
        The time constant of the residual energies' forgetting, s (> 0).
    persistence : int
        Periods in a row the test must pass, for the same candidate, before the switch (>= 1).
        1: the delayed NMPC's first commands break its rate bound unless the switch comes at
        the first period (docs/robustness.md, "Fourth round"); an outlying period then switches
        only if it beats the last second's accumulated energies by z^2 and by the margin.
    """

    max_steps: int = 3
    false_alarm_per_period: float = 1e-9
    margin: float = 0.25
    memory_s: float = 1.0
    persistence: int = 1

    def __post_init__(self) -> None:
        for name, low in (("max_steps", 1), ("persistence", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"LatencyIdentificationSettings.{name} must be an integer >= {low}, got {value!r}")
        for name, lo, hi in (("false_alarm_per_period", 0.0, 0.5), ("margin", 0.0, 1.0)):
            number = getattr(self, name)
            if isinstance(number, bool) or not (isinstance(number, (int, float)) and lo < number < hi):
                raise ValueError(
                    f"LatencyIdentificationSettings.{name} must be a number in ({lo:g}, {hi:g}), got {number!r}"
                )
        value = self.memory_s
        if isinstance(value, bool) or not (isinstance(value, (int, float)) and 0 < value < math.inf):
            raise ValueError(f"LatencyIdentificationSettings.memory_s must be a finite number > 0, got {value!r}")

    @classmethod
    def from_dict(cls, table: dict[str, Any] | None) -> LatencyIdentificationSettings:
        """Build from a TOML-like table; unknown keys raise ValueError listing the known ones."""
        from sandbox.options import check_known_keys

        table = check_known_keys(table, (f.name for f in fields(cls)), "latency identification setting")
        return cls(**table)

    @property
    def evidence_threshold(self) -> float:
        """z^2, z the standard normal quantile of 1 - false_alarm_per_period (class docstring)."""
        from statistics import NormalDist

        return NormalDist().inv_cdf(1.0 - self.false_alarm_per_period) ** 2


class LatencyIdentifier:
    """The plant's input delay k (control periods), identified from the flight, starting at 0.

    Each period the filter reports the innovation r of the Euler-angle rates (observed - predicted
    with the input the current k says the plant flew) and its covariance S. The rates respond to
    the torque within the period: under candidate j the prediction differs by G (tau_j - tau_k),
    G = dt W(phi, theta) J^-1 (W maps body rates to Euler-angle rates, J the inertia: the rates'
    response to a torque held for dt, to first order), tau_j the torque sent j + 1 periods ago
    (the controller's own past commands; the hover input before the first). So every candidate's
    residual r_j = r - G (tau_j - tau_k) costs three products, and its energy

        E_j <- lambda E_j + r_j' S^-1 r_j,     lambda = exp(-dt / memory_s),

    is the candidate's negative log-likelihood (times 2) with forgetting.

    The switch, from k to the smallest j whose energy is within 1 / margin of the lowest, needs
    two things for `persistence` periods in a row:

    - evidence, E_k - E_j > z^2. Under the true k with S right, r is white N(0, S), and with
      delta_n the whitened difference of the predictions, E_k - E_j = sum lambda^n (2 r.delta -
      |delta|^2) is normal with mean -D and variance at most 4 D (D = sum lambda^n |delta_n|^2);
      its probability of exceeding z^2 is Phi(-(z^2 + D) / (2 sqrt D)) <= Phi(-z) for every D
      (the bound's minimum is at D = z^2). So z is set from the false-alarm probability per
      period, whatever the excitation; with no excitation (a hover) the candidates coincide and
      nothing accumulates;
    - a margin, E_j < margin E_k: the candidate must explain the rates decisively better, not
      only by more than the noise. Where S understates the real residual (a model mismatch
      common to every candidate) the energies grow together and their ratio stays near 1; an
      input between two delays (a blend a u_{t-k-1} + (1 - a) u_{t-k}, e.g. a rotor lag) moves
      to the older one only when ((1 - a) / a)^2 < margin, i.e. a > 2/3 at margin 1/4.

    Parameters
    ----------
    settings : LatencyIdentificationSettings
    dt_s : float
        The control period, s.
    inertia_kg_m2 : sequence of 3 floats
        The model's diagonal inertia.
    hover_input : numpy.ndarray
        What the flight computer applies before the first command (layout U).
    """

    def __init__(
        self, settings: LatencyIdentificationSettings, dt_s: float, inertia_kg_m2: Any, hover_input: np.ndarray
    ):
        self.settings = settings
        self.dt_s = float(dt_s)
        self.inverse_inertia = 1.0 / np.asarray(inertia_kg_m2, dtype=float)
        n = settings.max_steps + 1
        self.history: deque[np.ndarray] = deque([np.array(hover_input, dtype=float)] * n, maxlen=n)
        self.k = 0
        self._torques = np.array([u[TAU] for u in self.history])[::-1]  # row j: sent j + 1 periods ago
        self.energy = np.zeros(n)
        self.forgetting = math.exp(-self.dt_s / settings.memory_s)
        self.threshold = settings.evidence_threshold
        self._candidate: int | None = None
        self._streak = 0
        self.n_periods = 0
        #: The switches made: (period index, from k, to k).
        self.switches: list[tuple[int, int, int]] = []

    def flown(self, j: int | None = None) -> np.ndarray:
        """The input the plant flew in the last period if its delay is j (default: the current k)."""
        return self.history[-1 - (self.k if j is None else j)]

    def pending(self, k: int | None = None) -> list[np.ndarray]:
        """The inputs sent but, with delay k (default: the current), not yet applied: oldest first."""
        k = self.k if k is None else k
        return [self.history[-k + i] for i in range(k)] if k > 0 else []

    def sent(self, u: np.ndarray) -> None:
        """Record the input just returned to the plant."""
        self.history.append(np.array(u, dtype=float))
        self._torques[1:] = self._torques[:-1].copy()
        self._torques[0] = u[TAU]

    def update(self, rate_innovation: np.ndarray, whitener: np.ndarray, attitude_rad: np.ndarray) -> bool:
        """One period's evidence (the filter's rate innovation under the current k, the whitener
        L^-1 of its covariance S = L L', the predicted attitude phi, theta, psi); True when k
        changed."""
        self.n_periods += 1
        if not (all_finite(rate_innovation) and all_finite(whitener)):
            return False
        phi, theta = float(attitude_rad[0]), float(attitude_rad[1])
        if abs(math.cos(theta)) < 0.1:  # W is singular at theta = +-90 deg: no evidence while tumbling
            return False
        sf, cf, tt, ct = math.sin(phi), math.cos(phi), math.tan(theta), math.cos(theta)
        W = np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])
        G = self.dt_s * W * self.inverse_inertia  # W J^-1 (columns scaled)
        torques = self._torques  # row j: sent j + 1 periods ago
        residuals = rate_innovation - (torques - torques[self.k]) @ G.T
        whitened = residuals @ whitener.T
        self.energy = self.forgetting * self.energy + (whitened * whitened).sum(axis=1)
        best = float(self.energy.min()) / self.settings.margin
        j = next(i for i, e in enumerate(self.energy) if e <= best)
        e_k, e_j = float(self.energy[self.k]), float(self.energy[j])
        if j != self.k and e_k - e_j > self.threshold and e_j < self.settings.margin * e_k:
            self._streak = self._streak + 1 if self._candidate == j else 1
            self._candidate = j
        else:
            self._streak, self._candidate = 0, None
        if self._candidate is not None and self._streak >= self.settings.persistence:
            self.switches.append((self.n_periods, self.k, j))
            self.k, self._streak, self._candidate = j, 0, None
            return True
        return False


__all__ = [
    "BIAS",
    "N_AUGMENTED",
    "KalmanEstimator",
    "KalmanSettings",
    "LatencyIdentificationSettings",
    "LatencyIdentifier",
]
