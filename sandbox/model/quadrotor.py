"""Equation (1): the quadrotor with Euler angles, in CasADi, with NumPy callables.

    p_ddot   = -g e3 + (1/m) f_z R(eta) e3
    eta_ddot = M(eta)^-1 ( -C(eta, eta_dot) eta_dot + T(eta)^T tau )

    M = T^T I T,   C = T^T S(omega) I T + T^T I T_dot,   omega = T eta_dot  (body rates)

Why T^T and not the paper's printed "T tau": the rotational kinetic energy is
(1/2) eta_dot^T T^T I T eta_dot and the power of the body torque is tau . omega
= (T^T tau) . eta_dot, so Euler-Lagrange gives the generalised force T^T tau. Multiplying
Euler's equation I omega_dot + omega x I omega = tau by T^T gives the same line.
tests/test_quadrotor.py checks it against a Newton-Euler integration on SO(3); the printed
form is kept as `torque_map="paper_printed"` to show that it is wrong once the drone tilts.

How the Euler-Lagrange line is written out: with M = T^T I T, M^-1 = T^-1 I^-1 T^-T, so

    eta_ddot = M^-1 (T^T tau - C eta_dot) = T^-1 ( I^-1 (tau - omega x I omega) - T_dot eta_dot )

(Euler's equation in body rates, mapped back by T^-1 in closed form). The same equation as the
solve of M, with less than half its operations (and of its derivatives: the NMPC's
linearisation, docs/speed.md); the printed map keeps the solve.

`QuadrotorModel(params.drone)` gives:
- `f(x, u)` continuous dynamics (NumPy in, NumPy out) and `f_sym` the casadi.Function;
- `step_rk4(x, u, dt)` one RK4 step, `rk4_sym(dt)` the casadi.Function of it;
- `hover_state(pos)` and `hover_input()`: the equilibrium x* and u* = [m g, 0, 0, 0];
- `linearize(x, u)` -> (A, B) continuous; `discretize(A, B, dt, method="zoh"|"euler")`.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.linalg

from sandbox.model.layout import EULER, EULER_RATE, N_INPUT, N_STATE, POS, TAU, VEL, U, make_state
from sandbox.model.rotations import euler_rate_matrix, euler_rate_matrix_dot, rotation_zyx, skew
from sandbox.params import DroneParams

TORQUE_MAPS = ("euler_lagrange", "paper_printed")


def _euler_rate_matrix_inverse(phi, theta):
    """T(eta)^-1 in closed form (casadi): eta_dot = T^-1 omega_b (singular at theta = +-pi/2, as T)."""
    cf, sf = ca.cos(phi), ca.sin(phi)
    ct, st = ca.cos(theta), ca.sin(theta)
    tt = st / ct
    return ca.vertcat(
        ca.horzcat(1.0, sf * tt, cf * tt),
        ca.horzcat(0.0, cf, -sf),
        ca.horzcat(0.0, sf / ct, cf / ct),
    )


def dynamics_expr(x, u, drone: DroneParams, torque_map: str = "euler_lagrange"):
    """Symbolic right-hand side x_dot = f(x, u) of equation (1) (x, u: casadi SX or MX)."""
    if torque_map not in TORQUE_MAPS:
        raise ValueError(f"torque_map must be one of {TORQUE_MAPS}, got {torque_map!r}")
    phi, theta, psi = x[EULER.start], x[EULER.start + 1], x[EULER.start + 2]
    eta_dot = x[EULER_RATE]
    fz, tau = u[U.FZ], u[TAU]

    R = rotation_zyx(phi, theta, psi, ca)
    T = euler_rate_matrix(phi, theta, ca)
    T_dot = euler_rate_matrix_dot(phi, theta, eta_dot[0], eta_dot[1], ca)
    omega = T @ eta_dot

    e3 = ca.DM([0.0, 0.0, 1.0])
    p_ddot = -drone.gravity_m_s2 * e3 + (fz / drone.mass_kg) * (R @ e3)

    if torque_map == "euler_lagrange":  # T^-1 (I^-1 (tau - omega x I omega) - T_dot eta_dot)
        j = drone.inertia_kg_m2  # the principal inertias (DroneParams.inertia_matrix is diagonal)
        i_omega = ca.vertcat(j[0] * omega[0], j[1] * omega[1], j[2] * omega[2])
        gyro = ca.cross(omega, i_omega)
        v = ca.vertcat(*[(tau[i] - gyro[i]) / j[i] for i in range(3)]) - T_dot @ eta_dot
        eta_ddot = _euler_rate_matrix_inverse(phi, theta) @ v
    else:
        inertia = ca.DM(drone.inertia_matrix)
        M = T.T @ inertia @ T
        C = T.T @ skew(omega, ca) @ inertia @ T + T.T @ inertia @ T_dot
        eta_ddot = ca.solve(M, -C @ eta_dot + T @ tau)

    return ca.vertcat(x[VEL], eta_dot, p_ddot, eta_ddot)


def rk4(f, x, u, dt):
    """One classic Runge-Kutta step of x_dot = f(x, u) with u held constant."""
    k1 = f(x, u)
    k2 = f(x + dt / 2 * k1, u)
    k3 = f(x + dt / 2 * k2, u)
    k4 = f(x + dt * k3, u)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


class QuadrotorModel:
    """Equation (1) for one drone; symbolic functions are built once, here.

    Parameters
    ----------
    drone : DroneParams, optional
        Mass, inertia and gravity; default `DroneParams()`. Validated.
    torque_map : {"euler_lagrange", "paper_printed"}
        How the body torque enters the Euler-angle dynamics: T^T tau (derived in the module
        docstring, the default) or the paper's printed T tau, kept to show that it is wrong.

    Raises
    ------
    ValueError
        For a `torque_map` not in `TORQUE_MAPS`, or invalid drone parameters.
    """

    def __init__(self, drone: DroneParams | None = None, torque_map: str = "euler_lagrange"):
        self.drone = drone or DroneParams()
        self.drone.validate()
        self.torque_map = torque_map
        x = ca.SX.sym("x", N_STATE)
        u = ca.SX.sym("u", N_INPUT)
        xdot = dynamics_expr(x, u, self.drone, torque_map)
        self.f_sym = ca.Function("quadrotor_f", [x, u], [xdot], ["x", "u"], ["xdot"])
        self._jac = ca.Function("quadrotor_jac", [x, u], [ca.jacobian(xdot, x), ca.jacobian(xdot, u)])
        self._rk4_cache: dict[float, ca.Function] = {}

    # -- NumPy callables -------------------------------------------------------------------------
    def f(self, x, u) -> np.ndarray:
        """Continuous dynamics x_dot = f(x, u) (NumPy 12-vector)."""
        return np.asarray(self.f_sym(x, u)).ravel()

    def rk4_sym(self, dt_s: float) -> ca.Function:
        """casadi.Function (x, u) -> x_next of one RK4 step of length dt_s (cached per dt)."""
        if dt_s not in self._rk4_cache:
            x = ca.SX.sym("x", N_STATE)
            u = ca.SX.sym("u", N_INPUT)
            self._rk4_cache[dt_s] = ca.Function(
                "quadrotor_rk4", [x, u], [rk4(self.f_sym, x, u, dt_s)], ["x", "u"], ["x_next"]
            )
        return self._rk4_cache[dt_s]

    def step_rk4(self, x, u, dt_s: float) -> np.ndarray:
        """One RK4 step of length dt_s (s) from state x under input u held constant (NumPy 12-vector)."""
        return np.asarray(self.rk4_sym(dt_s)(x, u)).ravel()

    def simulate(self, x0, u, duration_s: float, dt_s: float = 1e-3) -> np.ndarray:
        """Integrate with RK4 under a constant input or a feedback law.

        Parameters
        ----------
        x0 : array_like
            Initial 12-state, layout `S`.
        u : array_like or callable
            A 4-input held throughout, or ``u(t_s, x)`` evaluated at every step.
        duration_s : float
            Simulated time in s, rounded to whole steps.
        dt_s : float
            RK4 step in s.

        Returns
        -------
        numpy.ndarray
            States, shape (n + 1, N_STATE), the first row `x0`.
        """
        n = round(duration_s / dt_s)
        xs = np.empty((n + 1, N_STATE))
        xs[0] = x0
        for k in range(n):
            uk = u(k * dt_s, xs[k]) if callable(u) else u
            xs[k + 1] = self.step_rk4(xs[k], uk, dt_s)
        return xs

    # -- Equilibrium and linearisation -----------------------------------------------------------
    def hover_state(self, pos_m=(0.0, 0.0, 2.0), psi_rad: float = 0.0) -> np.ndarray:
        """The equilibrium x*: at rest, level, at `pos_m` (m) with yaw `psi_rad` (rad)."""
        return make_state(pos_m=pos_m, euler_rad=(0.0, 0.0, psi_rad))

    def hover_input(self) -> np.ndarray:
        """The equilibrium input u* = [m g, 0, 0, 0] (N, N m)."""
        u = np.zeros(N_INPUT)
        u[U.FZ] = self.drone.hover_thrust_n
        return u

    def linearize(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """Continuous Jacobians A = df/dx, B = df/du at (x, u)."""
        A, B = self._jac(x, u)
        return np.asarray(A), np.asarray(B)

    @staticmethod
    def discretize(A: np.ndarray, B: np.ndarray, dt_s: float, method: str = "zoh") -> tuple[np.ndarray, np.ndarray]:
        """Discrete (Ad, Bd) of x_dot = A x + B u with the input held over dt_s.

        zoh:   [Ad Bd; 0 I] = expm([A B; 0 0] dt)   (exact for the linear model)
        euler: Ad = I + A dt, Bd = B dt              (the paper's forward Euler)
        """
        n, m = B.shape
        if method == "zoh":
            block = np.zeros((n + m, n + m))
            block[:n, :n], block[:n, n:] = A, B
            E = scipy.linalg.expm(block * dt_s)
            return E[:n, :n], E[:n, n:]
        if method == "euler":
            return np.eye(n) + A * dt_s, B * dt_s
        raise ValueError(f"discretize: method must be 'zoh' or 'euler', got {method!r}")


__all__ = ["QuadrotorModel", "dynamics_expr", "rk4", "TORQUE_MAPS", "POS"]
