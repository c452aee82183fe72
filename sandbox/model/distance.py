"""Equation (4): how the ray distances change as the drone moves.

    d_i_dot = -[cos(alpha_i + psi), sin(alpha_i + psi)] . [vx, vy]

alpha_i is the ray's angle in the body frame (0 front, pi/2 left, pi back, 3 pi/2 right);
(vx, vy) are world-frame velocities, so the ray's world heading alpha_i + psi is used
(default 4 of docs/deviations.md; identical to the paper at psi = 0). The model assumes a flat
obstacle facing the ray: it is exact for a wall normal to the ray and an approximation otherwise.
"""

from __future__ import annotations

import numpy as np


def distance_rates(vx_m_s, vy_m_s, psi_rad, angles_rad, xp=np):
    """d_dot for every ray, m/s (NumPy arrays or casadi expressions)."""
    if xp is np:
        heading = np.asarray(angles_rad, dtype=float) + psi_rad
        return -(np.cos(heading) * vx_m_s + np.sin(heading) * vy_m_s)
    import casadi as ca
    heading = ca.DM(list(angles_rad)) + psi_rad
    return -(ca.cos(heading) * vx_m_s + ca.sin(heading) * vy_m_s)
