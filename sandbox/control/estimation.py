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
from dataclasses import dataclass, fields
from typing import Any

import casadi as ca
import numpy as np

from sandbox.model.layout import EULER, EULER_RATE, N_INPUT, N_STATE, POS, VEL, S
from sandbox.model.quadrotor import QuadrotorModel

#: The augmented state: iota (layout S), then the bias d (x, y, z), m/s^2.
BIAS = slice(N_STATE, N_STATE + 3)
N_AUGMENTED = N_STATE + 3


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
    """

    position_std_m: float = 0.02
    attitude_std_rad: float = math.radians(1.0)
    velocity_std_m_s: float = 0.005
    euler_rate_std_rad_s: float = 0.005
    acceleration_process_std_m_s2: float = 0.05
    angular_acceleration_process_std_rad_s2: float = 0.5
    bias_walk_m_s2_sqrt_s: float = 1.0
    initial_bias_std_m_s2: float = 2.0

    def __post_init__(self) -> None:
        for f in fields(self):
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
        The noise model.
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
        self._period = ca.Function("ekf_period", [x_sym, u_sym], [x_next, ca.jacobian(x_next, x_sym)])
        self.z: np.ndarray | None = None  # the estimate, layout BIAS appended to S
        self.P = np.zeros((N_AUGMENTED, N_AUGMENTED))
        self.n_rejected = 0  # observations or predictions that were not finite (skipped)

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
        x = np.asarray(self._period(x, u)[0]).ravel()
        x[POS] += 0.5 * bias_m_s2 * self.dt_s**2
        x[VEL] += bias_m_s2 * self.dt_s
        return x

    def transition_jacobian(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """F = d z_next / d z at (x, u): the Jacobian of the period's RK4 map and the bias's columns."""
        F = np.eye(N_AUGMENTED)
        F[:N_STATE, :N_STATE] = np.asarray(self._period(x, u)[1])
        F[POS, BIAS] = np.eye(3) * 0.5 * self.dt_s**2
        F[VEL, BIAS] = np.eye(3) * self.dt_s
        return F

    def reset(self) -> None:
        self.z, self.n_rejected = None, 0

    def initialise(self, y: np.ndarray) -> None:
        """The first observation: the estimate is it, with the observation's covariance; d = 0
        with the prior std."""
        self.z = np.concatenate([np.asarray(y, dtype=float), np.zeros(3)])
        self.P = np.zeros((N_AUGMENTED, N_AUGMENTED))
        self.P[:N_STATE, :N_STATE] = self.R
        self.P[BIAS, BIAS] = np.eye(3) * self.settings.initial_bias_std_m_s2**2

    def predict(self, u_applied: np.ndarray) -> None:
        """Propagate the estimate over the period in which the plant flew u_applied."""
        assert self.z is not None
        x, d = self.z[:N_STATE], self.z[BIAS]
        x_next, jac = self._period(x, np.asarray(u_applied, dtype=float))
        x_next = np.asarray(x_next).ravel()
        x_next[POS] += 0.5 * d * self.dt_s**2
        x_next[VEL] += d * self.dt_s
        if not np.all(np.isfinite(x_next)):
            self.n_rejected += 1
            return
        F = np.eye(N_AUGMENTED)
        F[:N_STATE, :N_STATE] = np.asarray(jac)
        F[POS, BIAS] = np.eye(3) * 0.5 * self.dt_s**2
        F[VEL, BIAS] = np.eye(3) * self.dt_s
        self.z = np.concatenate([x_next, d])
        self.P = F @ self.P @ F.T + self.Q

    def correct(self, y: np.ndarray) -> None:
        """The measurement update with the observed state y (layout S)."""
        assert self.z is not None
        y = np.asarray(y, dtype=float)
        if not np.all(np.isfinite(y)):
            self.n_rejected += 1
            return
        r = y - self.z[:N_STATE]
        r[S.PSI] = _wrap(r[S.PSI])
        P = self.P
        innovation_cov = P[:N_STATE, :N_STATE] + self.R
        K = np.linalg.solve(innovation_cov, P[:N_STATE, :]).T  # P H' S^-1, H = [I 0]
        self.z = self.z + K @ r
        self.z[S.PSI] = _wrap(self.z[S.PSI])
        self.z[BIAS] = np.clip(self.z[BIAS], -self.bias_max_m_s2, self.bias_max_m_s2)
        IKH = np.eye(N_AUGMENTED)
        IKH[:, :N_STATE] -= K
        self.P = IKH @ P @ IKH.T + K @ self.R @ K.T

    def update(self, y: np.ndarray, u_applied: np.ndarray | None) -> np.ndarray:
        """One period: predict with the input the plant flew since the last observation (None at
        the first), correct with y; returns the state estimate (layout S)."""
        if self.z is None or u_applied is None:
            self.initialise(y)
        else:
            self.predict(u_applied)
            self.correct(y)
            if not (np.all(np.isfinite(self.z)) and np.all(np.isfinite(self.P))) and np.all(np.isfinite(y)):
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


__all__ = ["BIAS", "N_AUGMENTED", "KalmanEstimator", "KalmanSettings"]
