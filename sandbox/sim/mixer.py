"""X-frame mixer: the body wrench u = [f_z, tau_phi, tau_theta, tau_psi] <-> four rotor thrusts.

Body frame x forward, y left, z up; the arms point at +-45 deg from x, so rotor i sits at
(x_i, y_i) = (+-a, +-a) with a = arm_m / sqrt(2). Order and spin (seen from above):

    i   name          (x_i, y_i)   spin   yaw reaction s_i
    0   front-left    (+a, +a)     CCW    -1
    1   rear-left     (-a, +a)     CW     +1
    2   rear-right    (-a, -a)     CCW    -1
    3   front-right   (+a, -a)     CW     +1

Each rotor pushes f_i >= 0 along body z at (x_i, y_i, 0), so tau = sum r_i x (f_i e3) =
sum (y_i f_i, -x_i f_i, 0); its drag twists the body against its spin, s_i c_q f_i about z
(c_q = DroneParams.yaw_moment_per_thrust_m). The allocation matrix u = A f is

    f_z       =        f0 + f1 + f2 + f3
    tau_phi   =   a ( f0 + f1 - f2 - f3)
    tau_theta =   a (-f0 + f1 + f2 - f3)
    tau_psi   = c_q (-f0 + f1 - f2 + f3)

Its rows are orthogonal, so A^-1 = A^T diag(1/4, 1/(4 a^2), 1/(4 a^2), 1/(4 c_q^2)).
`rotor_thrusts` clips each f_i to [0, DroneParams.rotor_max_n()]; the wrench the drone then
feels is A f_clipped, which differs from the command exactly when a rotor saturates.
"""

from __future__ import annotations

import numpy as np

from sandbox.model.layout import N_INPUT
from sandbox.params import DroneParams

ROTOR_NAMES = ("front_left", "rear_left", "rear_right", "front_right")
N_ROTORS = len(ROTOR_NAMES)
#: Rotor positions in units of a = arm_m / sqrt(2): columns (x_i / a, y_i / a).
ROTOR_XY_UNITS = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
#: Sign of each rotor's yaw reaction torque (+1: CW rotor, twists the body CCW).
YAW_SIGNS = np.array([-1.0, 1.0, -1.0, 1.0])

#: Thrust below 0 or above the limit by less than this (N) is rounding, not saturation.
_SATURATION_TOL_N = 1e-9
#: np.clip's ufunc (np.clip checks its arguments in Python first, at several times the cost).
_clip = (getattr(np, "_core", None) or np.core).umath.clip


class Mixer:
    """Allocation u = A f between the body wrench and the four rotor thrusts of an X quadrotor."""

    def __init__(self, drone: DroneParams):
        drone.validate()
        self.drone = drone
        self.a_m = drone.arm_m / np.sqrt(2.0)
        self.f_max_n = drone.rotor_max_n()
        c_q = drone.yaw_moment_per_thrust_m
        x, y = ROTOR_XY_UNITS[:, 0] * self.a_m, ROTOR_XY_UNITS[:, 1] * self.a_m
        #: A (4 x 4): u = A f, rows [f_z, tau_phi, tau_theta, tau_psi], columns rotors 0..3.
        self.allocation = np.vstack([np.ones(N_ROTORS), y, -x, c_q * YAW_SIGNS])
        row_norms_sq = np.sum(self.allocation**2, axis=1)
        self.allocation_inv = self.allocation.T / row_norms_sq  # A^T diag(1 / |row|^2)

    def rotor_thrusts(self, u) -> tuple[np.ndarray, bool]:
        """Rotor thrusts f (4,) in N for the commanded u, clipped to [0, f_max]; and whether any clipped."""
        u = np.asarray(u, dtype=float).ravel()
        if u.size != N_INPUT:
            raise ValueError(
                f"Mixer.rotor_thrusts: u needs {N_INPUT} entries [f_z, tau_phi, tau_theta, tau_psi], got {u.size}"
            )
        f = self.allocation_inv @ u
        low, high = -_SATURATION_TOL_N, self.f_max_n + _SATURATION_TOL_N
        saturated = any(v < low or v > high for v in f.tolist())  # four floats: cheaper than np.any
        return _clip(f, 0.0, self.f_max_n), saturated

    def wrench(self, f) -> np.ndarray:
        """The body wrench u = A f (4,) [N, N m, N m, N m] of rotor thrusts f (4,) in N."""
        f = np.asarray(f, dtype=float).ravel()
        if f.size != N_ROTORS:
            raise ValueError(f"Mixer.wrench: f needs {N_ROTORS} rotor thrusts, got {f.size}")
        return self.allocation @ f

    def apply_limits(self, u) -> tuple[np.ndarray, bool]:
        """The wrench the rotors can deliver for command u (A clip(A^-1 u)), and whether it saturated."""
        f, saturated = self.rotor_thrusts(u)
        return self.allocation @ f, saturated  # self.wrench(f) without checking f again
