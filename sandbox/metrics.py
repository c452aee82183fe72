"""Numbers out of a run log: visits, the time-averaged summed heat, the constraint table.

- A POI is visited when the drone's planar distance to it drops below `radius_m` (default 1 m);
  the visit is re-armed only once the drone has been farther than `rearm_m` (default 1.5 m), so
  hovering on the edge of the circle counts once.
- Time-averaged summed heat J = (1/T) * integral of sum_i xi_i dt (trapezoid rule).
- Constraint table: for every bound of Section IV, the worst value on the plant trajectory and
  whether it holds within the tolerance (a fraction of the bound's width, default 1%).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sandbox.log import RunData
from sandbox.model.layout import S, U


def visit_times(run: RunData, radius_m: float = 1.0, rearm_m: float = 1.5) -> list[list[float]]:
    """For each POI, the times (s) at which a visit starts."""
    if rearm_m < radius_m:
        raise ValueError(f"rearm_m ({rearm_m}) must be at least radius_m ({radius_m})")
    xy = run.state[:, [S.X, S.Y]]
    out = []
    for p in run.meta["scenario"]["pois"]:
        dist = np.linalg.norm(xy - np.asarray(p["xy_m"]), axis=1)
        times, armed = [], True
        for t, d in zip(run.t_s, dist):
            if armed and d < radius_m:
                times.append(float(t))
                armed = False
            elif not armed and d > rearm_m:
                armed = True
        out.append(times)
    return out


def mean_summed_heat(run: RunData, t_from_s: float = 0.0) -> float:
    """(1/T) * integral of sum_i xi_i dt over [t_from_s, end]."""
    mask = run.t_s >= t_from_s
    t, total = run.t_s[mask], run.heat[mask].sum(axis=1)
    if len(t) < 2:
        return float("nan")
    return float(np.sum(0.5 * (total[1:] + total[:-1]) * np.diff(t)) / (t[-1] - t[0]))


@dataclass(frozen=True)
class BoundCheck:
    name: str
    lower: float
    upper: float
    worst_low: float
    worst_high: float
    tolerance: float

    @property
    def holds(self) -> bool:
        return self.worst_low >= self.lower - self.tolerance and self.worst_high <= self.upper + self.tolerance


def constraint_table(run: RunData, rel_tol: float = 0.01) -> list[BoundCheck]:
    """Worst plant values against every bound of Section IV (tolerance: rel_tol of the bound's size)."""
    b = run.meta["params"]["bounds"]
    x, u = run.state, run.u_applied[:-1]
    rows = [
        ("x [m]", *b["x_m"], x[:, S.X]),
        ("y [m]", *b["y_m"], x[:, S.Y]),
        ("z [m]", *b["z_m"], x[:, S.Z]),
        ("phi [rad]", -b["tilt_rad"], b["tilt_rad"], x[:, S.PHI]),
        ("theta [rad]", -b["tilt_rad"], b["tilt_rad"], x[:, S.THETA]),
        ("vx [m/s]", -b["vxy_m_s"], b["vxy_m_s"], x[:, S.VX]),
        ("vy [m/s]", -b["vxy_m_s"], b["vxy_m_s"], x[:, S.VY]),
        ("vz [m/s]", -b["vz_m_s"], b["vz_m_s"], x[:, S.VZ]),
        *[(f"{n} [rad/s]", -b["euler_rate_rad_s"], b["euler_rate_rad_s"], x[:, s])
          for n, s in (("phi_dot", S.PHI_DOT), ("theta_dot", S.THETA_DOT), ("psi_dot", S.PSI_DOT))],
        ("d [m]", b["d_min_m"], np.inf, run.distances_m.min(axis=1) if run.distances_m.size else np.array([np.inf])),
        ("xi", *b["xi"], run.heat.ravel()),
        *[(f"{n} [N m]", -b["torque_n_m"], b["torque_n_m"], u[:, i])
          for n, i in (("tau_phi", U.TAU_PHI), ("tau_theta", U.TAU_THETA), ("tau_psi", U.TAU_PSI))],
    ]
    fz_hi = b["thrust_max_n"] if b["thrust_max_n"] is not None else 2 * run.meta["params"]["drone"]["mass_kg"] * \
        run.meta["params"]["drone"]["gravity_m_s2"]
    rows.append(("f_z [N]", b["thrust_min_n"], fz_hi, u[:, U.FZ]))
    table = []
    for name, lo, hi, values in rows:
        width = (hi - lo) if np.isfinite(hi - lo) else abs(lo)
        table.append(BoundCheck(name, float(lo), float(hi), float(np.nanmin(values)), float(np.nanmax(values)),
                                rel_tol * width))
    return table
