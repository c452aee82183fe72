"""A kinematic drone for planning with many POIs: a point mass whose input is its velocity.

    p_dot = v,   v = u = [vx, vy, vz]  (bounded by bounds.vxy_m_s, bounds.vz_m_s)

The paper's discussion proposes such a model when the POIs are many: the rigid body's 12 states
become 3, so the OCP's state is zeta_kin = [x, y, z | d (N_d) | xi (N_xi)], with d and xi
following the same laws (4)-(7) as the full model (model/distance.py, model/heat.py). It is a
*planning* model: flying the plant with it needs a velocity tracker under it, which the sandbox
does not have yet; `recon bench --scaling` uses it to measure what the smaller state buys
(docs/speed.md).

`KinematicLayout` names the entries; `kinematic_stage_ocp` builds the stage OCP the RTI solvers
of sandbox/control/nmpc_solvers.py solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from sandbox.model import heat as heat_law
from sandbox.model.distance import distance_rates
from sandbox.model.quadrotor import rk4


@dataclass(frozen=True)
class KinematicLayout:
    """zeta_kin = [x, y, z | d (n_d) | xi (n_xi)]; input u = [vx, vy, vz]."""

    n_d: int
    n_xi: int
    X = 0
    Y = 1
    Z = 2
    N_POS = 3
    N_INPUT = 3

    @property
    def d(self) -> slice:
        return slice(self.N_POS, self.N_POS + self.n_d)

    @property
    def xi(self) -> slice:
        return slice(self.N_POS + self.n_d, self.N_POS + self.n_d + self.n_xi)

    @property
    def size(self) -> int:
        return self.N_POS + self.n_d + self.n_xi


def kinematic_stage_ocp(scenario, objective_scale_per_node: bool = True):
    """(StageOCP, KinematicLayout) of the reconnaissance OCP on the kinematic model.

    Same horizon, heat law, rays, bounds and weights as the NMPC's default preset where they
    exist (Q on z and xi, R on the velocity from the full model's velocity weights), soft
    position, ray and heat bounds, hard velocity bounds.
    """
    from sandbox.control.nmpc_solvers import StageOCP
    from sandbox.model.layout import S

    params = scenario.params
    mpc, b, heat = params.mpc, params.bounds, params.heat
    n_xi, angles = len(scenario.pois), params.sensors.angles_rad
    lay = KinematicLayout(len(angles), n_xi)
    N, dt = mpc.steps, mpc.dt_s
    n_poi = 6 * n_xi
    q = ca.SX.sym("q", n_poi + 1)
    poi_xy = ca.reshape(q[: 2 * n_xi], n_xi, 2)
    k_inc, k_dec, k_sigma, l_max = (q[(2 + j) * n_xi:(3 + j) * n_xi] for j in range(4))

    def f(z, u):
        l = heat_law.planar_distance(ca.vertcat(z[lay.X], z[lay.Y]), poi_xy, xp=ca)
        xi_dot = heat_law.xi_dot(l, z[lay.xi], k_inc, k_dec, k_sigma, l_max, heat, xp=ca)
        d_dot = distance_rates(u[0], u[1], q[n_poi], angles, xp=ca)
        return ca.vertcat(u, d_dot, xi_dot)

    zs, us = ca.SX.sym("z", lay.size), ca.SX.sym("u", lay.N_INPUT)
    F = ca.Function("F_kinematic", [zs, us, q], [rk4(f, zs, us, dt)])

    w = dt / 1e-3
    scale = 1.0 / (mpc.horizon_s / 1e-3 * (w if objective_scale_per_node else 1.0))
    qv = np.zeros(lay.size)
    qv[lay.Z] = mpc.q_iota[S.Z]
    qv[lay.xi] = mpc.q_xi
    qf = np.zeros(lay.size)
    qf[lay.Z] = mpc.qf_iota[S.Z]
    qf[lay.xi] = mpc.qf_xi
    r = np.array([mpc.q_iota[S.VX], mpc.q_iota[S.VY], mpc.q_iota[S.VZ]], float)
    soft = [(lay.X, b.x_m[0], b.x_m[1]), (lay.Y, b.y_m[0], b.y_m[1]), (lay.Z, b.z_m[0], b.z_m[1])]
    soft += [(lay.d.start + j, b.d_min_m + 0.02, np.inf) for j in range(lay.n_d)]
    soft += [(lay.xi.start + j, b.xi[0], b.xi[1]) for j in range(n_xi)]
    rho = [1e5] * 3 + [mpc.slack_weight] * (lay.n_d + n_xi)
    groups = [0] * 3 + [1] * lay.n_d + [2] * n_xi
    inf = np.full(lay.size, np.inf)
    ocp = StageOCP(F=F, nz=lay.size, nu=lay.N_INPUT, N=N, n_q=n_poi + 1,
                   soft_idx=np.array([s[0] for s in soft]), soft_lo=np.array([s[1] for s in soft], float),
                   soft_hi=np.array([s[2] for s in soft], float), soft_rho=np.array(rho, float),
                   soft_group=np.array(groups), z_lo=-inf, z_hi=inf,
                   u_lo=np.array([-b.vxy_m_s, -b.vxy_m_s, -b.vz_m_s]), u_hi=np.array([b.vxy_m_s, b.vxy_m_s, b.vz_m_s]),
                   q=qv, qf=qf, r=r, u_ref=np.zeros(lay.N_INPUT), stage_factor=w, scale=scale,
                   d_index=np.arange(lay.d.start, lay.d.stop), ray_angles=np.asarray(angles, float),
                   x_index=lay.X, y_index=lay.Y)
    return ocp, lay


__all__ = ["KinematicLayout", "kinematic_stage_ocp"]
