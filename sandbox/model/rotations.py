"""ZYX Euler angles, rotation matrices, quaternions and the Euler-rate map T(eta).

    R(eta) = Rz(psi) Ry(theta) Rx(phi)          (body -> world)
    omega_b = T(eta) eta_dot,  T = [[1, 0, -s_theta],
                                   [0,  c_phi, s_phi c_theta],
                                   [0, -s_phi, c_phi c_theta]]

Each function takes a backend `xp` (numpy, the default, or casadi) so that the symbolic model
and the NumPy plant read back through the same lines. Quaternions are (x, y, z, w), as PyBullet.
"""

from __future__ import annotations

import math

import numpy as np


def _stack(rows, xp):
    if xp is np:
        return np.array(rows, dtype=float)
    return xp.vertcat(*[xp.horzcat(*row) for row in rows])


def rotation_zyx(phi, theta, psi, xp=np):
    """Rotation matrix R = Rz(psi) Ry(theta) Rx(phi), body frame to world frame."""
    cf, sf = xp.cos(phi), xp.sin(phi)
    ct, st = xp.cos(theta), xp.sin(theta)
    cp, sp = xp.cos(psi), xp.sin(psi)
    return _stack(
        [
            [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
            [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
            [-st, ct * sf, ct * cf],
        ],
        xp,
    )


def euler_rate_matrix(phi, theta, xp=np):
    """T(eta) with omega_b = T eta_dot (body angular velocity from ZYX Euler-angle rates)."""
    cf, sf = xp.cos(phi), xp.sin(phi)
    ct, st = xp.cos(theta), xp.sin(theta)
    return _stack([[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]], xp)


def euler_rate_matrix_dot(phi, theta, phi_dot, theta_dot, xp=np):
    """dT/dt along (phi_dot, theta_dot)."""
    cf, sf = xp.cos(phi), xp.sin(phi)
    ct, st = xp.cos(theta), xp.sin(theta)
    return _stack(
        [
            [0.0, 0.0, -ct * theta_dot],
            [0.0, -sf * phi_dot, cf * ct * phi_dot - sf * st * theta_dot],
            [0.0, -cf * phi_dot, -sf * ct * phi_dot - cf * st * theta_dot],
        ],
        xp,
    )


def skew(w, xp=np):
    """S(w) with S(w) v = w x v."""
    return _stack([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]], xp)


def euler_from_rotation(R) -> np.ndarray:
    """ZYX Euler angles (phi, theta, psi) of a rotation matrix (NumPy; theta in [-pi/2, pi/2]).

    `R` is a 3 x 3 array or its rows as sequences (`rotation_rows_from_quaternion`).
    """
    theta = -np.arcsin(min(max(R[2][0], -1.0), 1.0))  # np.clip's result, without its call overhead
    phi = np.arctan2(R[2][1], R[2][2])
    psi = np.arctan2(R[1][0], R[0][0])
    return np.array([phi, theta, psi])


def rotation_rows_from_quaternion(q) -> tuple[tuple[float, float, float], ...]:
    """The rows of the rotation matrix of a unit quaternion (x, y, z, w), as Python floats.

    The plant calls this at every physics step, so it avoids NumPy's per-call overhead where
    that changes no bit: the quaternion is normalised by sqrt(q . q), which is what
    `np.linalg.norm` computes for a vector (the same BLAS dot, hence the same rounding), and the
    entries are the same expressions in the same order on IEEE doubles.
    """
    qa = np.array(q, dtype=float)
    n = math.sqrt(qa.dot(qa))
    qx, qy, qz, qw = q if isinstance(q, tuple) else qa.tolist()  # PyBullet's tuple: no conversion
    x, y, z, w = qx / n, qy / n, qz / n, qw / n
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )


def rotation_from_quaternion(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w)."""
    return np.array(rotation_rows_from_quaternion(q))


def quaternion_from_euler(phi: float, theta: float, psi: float) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of R = Rz(psi) Ry(theta) Rx(phi)."""
    cf, sf = np.cos(phi / 2), np.sin(phi / 2)
    ct, st = np.cos(theta / 2), np.sin(theta / 2)
    cp, sp = np.cos(psi / 2), np.sin(psi / 2)
    return np.array(
        [
            sf * ct * cp - cf * st * sp,
            cf * st * cp + sf * ct * sp,
            cf * ct * sp - sf * st * cp,
            cf * ct * cp + sf * st * sp,
        ]
    )


def euler_rates_from_body_rates(euler: np.ndarray, omega_b: np.ndarray) -> np.ndarray:
    """eta_dot = T(eta)^-1 omega_b (NumPy)."""
    return np.linalg.solve(euler_rate_matrix(euler[0], euler[1]), omega_b)


def body_rates_from_euler_rates(euler: np.ndarray, euler_rate: np.ndarray) -> np.ndarray:
    """omega_b = T(eta) eta_dot (NumPy)."""
    return euler_rate_matrix(euler[0], euler[1]) @ np.asarray(euler_rate, dtype=float)
