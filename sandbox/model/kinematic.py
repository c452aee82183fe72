"""A kinematic drone for planning with many POIs: a point mass whose input is its velocity.

    p_dot = v,   v = u = [vx, vy, vz]  (bounded by bounds.vxy_m_s, bounds.vz_m_s)

The paper's discussion proposes such a model when the POIs are many: the rigid body's 12 states
become 3, so the OCP's state is zeta_kin = [x, y, z | d (N_d) | xi (N_xi)], with d and xi
following the same laws (4)-(7) as the full model (model/distance.py, model/heat.py). It is a
*planning* model: flying the plant with it needs a velocity tracker under it, which the sandbox
does not have yet; `recon bench --scaling` uses it to measure what the smaller state buys
(docs/speed.md).

`KinematicLayout` names the entries; `kinematic_ocp` builds its `OCP` description
(sandbox/model/ocp.py), which the RTI backends of sandbox/control/ solve like the NMPC's.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from sandbox.model import heat as heat_law
from sandbox.model.distance import distance_rates
from sandbox.model.layout import S, StageParamLayout
from sandbox.model.ocp import (
    D_BACKOFF_M,
    OCP,
    PAPER_STEP_S,
    SLACK_WEIGHT_IOTA,
    FrozenRays,
    OCPConstraints,
    OCPCost,
    OCPModel,
    SoftBounds,
    objective_scale,
)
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
        """The ray distances d inside the state (after the 3 positions)."""
        return slice(self.N_POS, self.N_POS + self.n_d)

    @property
    def xi(self) -> slice:
        """The POIs' heats xi inside the state (after the ray distances)."""
        return slice(self.N_POS + self.n_d, self.N_POS + self.n_d + self.n_xi)

    @property
    def size(self) -> int:
        """Length of the kinematic state: 3 positions, n_d distances, n_xi heats."""
        return self.N_POS + self.n_d + self.n_xi


def kinematic_dynamics(scenario) -> tuple[OCPModel, KinematicLayout]:
    """The kinematic model's stage function F(z, u, q) (RK4) with the NMPC's stage parameters q
    (StageParamLayout: POI data, then the rays' frozen heading psi_ray)."""
    params = scenario.params
    angles = params.sensors.angles_rad
    lay = KinematicLayout(len(angles), len(scenario.pois))
    plo = StageParamLayout(lay.n_xi)
    q = ca.SX.sym("q", plo.size)
    poi_xy, k_inc, k_dec, k_sigma, l_max, psi_ray = plo.unpack(q)

    def f(z, u):
        l = heat_law.planar_distance(ca.vertcat(z[lay.X], z[lay.Y]), poi_xy, xp=ca)
        xi_dot = heat_law.xi_dot(l, z[lay.xi], k_inc, k_dec, k_sigma, l_max, params.heat, xp=ca)
        d_dot = distance_rates(u[0], u[1], psi_ray, angles, xp=ca)
        return ca.vertcat(u, d_dot, xi_dot)

    zs, us = ca.SX.sym("z", lay.size), ca.SX.sym("u", lay.N_INPUT)
    F = ca.Function("F_kinematic", [zs, us, q], [rk4(f, zs, us, params.mpc.dt_s)])
    rays = FrozenRays(np.arange(lay.d.start, lay.d.stop), np.asarray(angles, float), lay.X, lay.Y)
    model = OCPModel(
        F=F,
        nz=lay.size,
        nu=lay.N_INPUT,
        N=params.mpc.steps,
        dt_s=params.mpc.dt_s,
        params=plo,
        rays=rays,
        xi_index=lay.xi,
        x_index=lay.X,
        y_index=lay.Y,
    )
    return model, lay


def kinematic_ocp(
    scenario,
    objective_scale_per_node: bool = True,
    paper_step_s: float = PAPER_STEP_S,
    d_backoff_m: float = D_BACKOFF_M,
    slack_weight_iota: float = SLACK_WEIGHT_IOTA,
) -> tuple[OCP, KinematicLayout]:
    """(OCP, KinematicLayout) of the reconnaissance OCP on the kinematic model.

    Same horizon, heat law, rays, bounds and weights as the NMPC's default preset where they
    exist (Q on z and xi, R on the velocity from the full model's velocity weights; the x, y
    weights 0 as in the default preset), soft position, ray and heat bounds (the NMPC's groups
    and defaults: sandbox/model/ocp.py), hard velocity bounds.
    """
    params = scenario.params
    mpc, b = params.mpc, params.bounds
    model, lay = kinematic_dynamics(scenario)
    qv, qf = np.zeros(lay.size), np.zeros(lay.size)
    qv[lay.Z], qv[lay.xi] = mpc.q_iota[S.Z], mpc.q_xi
    qf[lay.Z], qf[lay.xi] = mpc.qf_iota[S.Z], mpc.qf_xi
    r = np.array([mpc.q_iota[S.VX], mpc.q_iota[S.VY], mpc.q_iota[S.VZ]], float)
    cost = OCPCost(
        q=qv,
        qf=qf,
        r=r,
        u_ref=np.zeros(lay.N_INPUT),
        stage_factor=mpc.dt_s / paper_step_s,
        scale=objective_scale(
            mpc.horizon_s, mpc.dt_s, paper_step_s, "per-node" if objective_scale_per_node else "per-ms"
        ),
    )
    rows = [(lay.X, b.x_m[0], b.x_m[1]), (lay.Y, b.y_m[0], b.y_m[1]), (lay.Z, b.z_m[0], b.z_m[1])]
    rows += [(lay.d.start + j, b.d_min_m + d_backoff_m, np.inf) for j in range(lay.n_d)]
    rows += [(lay.xi.start + j, b.xi[0], b.xi[1]) for j in range(lay.n_xi)]
    soft = SoftBounds(
        index=np.array([s[0] for s in rows], dtype=int),
        lower=np.array([s[1] for s in rows], float),
        upper=np.array([s[2] for s in rows], float),
        weight=np.array([slack_weight_iota] * 3 + [mpc.slack_weight] * (lay.n_d + lay.n_xi), float),
        group=("position",) * 3 + ("rays",) * lay.n_d + ("heats",) * lay.n_xi,
    )
    inf = np.full(lay.size, np.inf)
    vmax = np.array([b.vxy_m_s, b.vxy_m_s, b.vz_m_s])
    constraints = OCPConstraints(z_lo=-inf, z_hi=inf, u_lo=-vmax, u_hi=vmax, soft=soft)
    return OCP(model=model, cost=cost, constraints=constraints), lay


__all__ = ["KinematicLayout", "kinematic_dynamics", "kinematic_ocp"]
