"""The NMPC's optimal control problem (2)-(7), built once as an `OCP` description from a
scenario's parameters and validated `NMPCSettings` (sandbox/model/ocp.py has the types).

    zeta = [iota (12), d (N_d), xi (N_xi)],   q = [POI data, psi_ray] (StageParamLayout)
    zeta_dot = [f(iota, u) of (1), d_dot of (4), xi_dot of (5)-(7)]   (the plant's own functions)

Each backend (IPOPT, RTI via CasADi's conic interface, RTI with HPIPM called directly) is built
from the same description; see docs/nmpc.md.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from sandbox.model import heat as heat_law
from sandbox.model.distance import distance_rates
from sandbox.model.layout import N_INPUT, S, StageParamLayout, ZetaLayout
from sandbox.model.ocp import (
    OCP,
    FrozenRays,
    HalfSpaceRows,
    OCPConstraints,
    OCPCost,
    OCPModel,
    SoftBounds,
    objective_scale,
)
from sandbox.model.quadrotor import QuadrotorModel, rk4
from sandbox.params import Params

if TYPE_CHECKING:
    from sandbox.control.nmpc import NMPCSettings

#: the slack group of each soft iota bound (RTI's grouped slacks); any other iota bound is alone
IOTA_GROUPS = {S.X: "position", S.Y: "position", S.Z: "position", S.VX: "velocity", S.VY: "velocity", S.VZ: "velocity"}


#: h_inc of (6) peaks at (l / l_max)^2 = 0.7717, l = 0.8785 l_max (sandbox/model/heat.py)
H_INC_PEAK = 0.7717**0.5
#: sharpness of the smooth cap of the predictor's distance, 1/m: within 0.1 m of l below the peak
#: for l <= peak - 0.5 m (log(1 + e^-2) / 4 = 0.03 m)
CAP_SHARPNESS_1_M = 4.0

#: NMPCSettings.obstacles values whose OCP bounds the rays' distances / has the map's half-spaces
RAY_BOUNDS = ("paper-rays", "map+rays")
MAP_ROWS = ("map", "map+rays")


def weights(params: Params, layout: ZetaLayout, xy_pull: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """diag(Q), diag(Q_f), diag(R) in the paper's units; without `xy_pull` Q's x, y weights are 0."""
    q, qf, r = params.mpc.q(layout), params.mpc.qf(layout), params.mpc.r()
    if not xy_pull:
        q[[S.X, S.Y]] = 0.0
        qf[[S.X, S.Y]] = 0.0
    return q, qf, r


def nmpc_dynamics(params: Params, layout: ZetaLayout, settings: NMPCSettings) -> OCPModel:
    """The stage function F(zeta, u, q) (RK4, `rk4_substeps` per interval) and its parts."""
    mpc, heat, angles = params.mpc, params.heat, params.sensors.angles_rad
    nz, N, dt = layout.size, mpc.steps, mpc.dt_s
    f_iota = QuadrotorModel(params.drone).f_sym
    plo = StageParamLayout(layout.n_xi)
    q = ca.SX.sym("q", plo.size)
    poi_xy, k_inc, k_dec, k_sigma, l_max, psi_ray_q = plo.unpack(q)

    def distance(xy):
        """The predictor's l: the planar distance, capped smoothly at h_inc's peak (0.8785 l_max)
        with heat_far = "capped" (a POI farther away would otherwise heat *slower*, so that the
        predictor rewards fleeing to a far corner of the map)."""
        l = heat_law.planar_distance(xy, poi_xy, xp=ca)
        if settings.heat_far == "paper":
            return l
        peak = H_INC_PEAK * l_max
        return peak - ca.log1p(ca.exp(CAP_SHARPNESS_1_M * (peak - l))) / CAP_SHARPNESS_1_M

    def f_zeta(z, u):
        iota = z[layout.iota]
        l = distance(ca.vertcat(iota[S.X], iota[S.Y]))
        xi_dot = heat_law.xi_dot(l, z[layout.xi], k_inc, k_dec, k_sigma, l_max, heat, xp=ca)
        # ray_yaw "frozen": the rays keep the measured heading psi_0 (q's psi_ray) over the horizon
        psi_ray = psi_ray_q if settings.ray_yaw == "frozen" else iota[S.PSI]
        d_dot = distance_rates(iota[S.VX], iota[S.VY], psi_ray, angles, xp=ca)
        return ca.vertcat(f_iota(iota, u), d_dot, xi_dot)

    xy_s, xi_s = ca.SX.sym("xy", 2), ca.SX.sym("xi", layout.n_xi)
    xi_dot_fn = ca.Function(
        "xi_dot", [xy_s, xi_s, q], [heat_law.xi_dot(distance(xy_s), xi_s, k_inc, k_dec, k_sigma, l_max, heat, xp=ca)]
    )
    zs, us = ca.SX.sym("z", nz), ca.SX.sym("u", N_INPUT)
    h = dt / settings.rk4_substeps
    z_next = zs
    for _ in range(settings.rk4_substeps):
        z_next = rk4(f_zeta, z_next, us, h)
    rays = None
    if settings.ray_yaw == "frozen" and layout.n_d > 0:
        rays = FrozenRays(np.arange(layout.d.start, layout.d.stop), np.asarray(angles, float), int(S.X), int(S.Y))
    return OCPModel(
        F=ca.Function("F", [zs, us, q], [z_next], ["zeta", "u", "q"], ["zeta_next"]),
        nz=nz,
        nu=N_INPUT,
        N=N,
        dt_s=dt,
        params=plo,
        rays=rays,
        f=ca.Function("f_zeta", [zs, us, q], [f_zeta(zs, us)]),
        xi_dot=xi_dot_fn,
        xi_index=layout.xi,
        x_index=int(S.X),
        y_index=int(S.Y),
    )


def nmpc_soft_bounds(params: Params, layout: ZetaLayout, settings: NMPCSettings) -> SoftBounds:
    """The soft iota bounds named by `soft_iota`, d >= d_min + backoff (obstacles "paper-rays" or
    "map+rays"), xi in its band."""
    st, b = settings, params.bounds
    rho_xi = params.mpc.slack_weight if st.slack_weight_xi is None else st.slack_weight_xi
    rho_d = params.mpc.slack_weight if st.slack_weight_d is None else st.slack_weight_d
    lo, hi = b.state_lower(), b.state_upper()
    iota = [S[n] for n in st.soft_iota]
    rows = [(int(i), lo[i], hi[i], st.slack_weight_iota, IOTA_GROUPS.get(i, f"bound {int(i)}")) for i in iota]
    if st.obstacles in RAY_BOUNDS:
        rows += [(i, b.d_min_m + st.d_backoff_m, np.inf, rho_d, "rays") for i in range(layout.d.start, layout.d.stop)]
    rows += [(i, b.xi[0], b.xi[1], rho_xi, "heats") for i in range(layout.xi.start, layout.xi.stop)]
    return SoftBounds(
        index=np.array([r[0] for r in rows], dtype=int),
        lower=np.array([r[1] for r in rows], float),
        upper=np.array([r[2] for r in rows], float),
        weight=np.array([r[3] for r in rows], float),
        group=tuple(r[4] for r in rows),
    )


def nmpc_constraints(params: Params, layout: ZetaLayout, settings: NMPCSettings) -> OCPConstraints:
    """Hard bounds on the inputs and on the iota entries that are not soft; the soft bounds."""
    soft = nmpc_soft_bounds(params, layout, settings)
    z_lo, z_hi = np.full(layout.size, -np.inf), np.full(layout.size, np.inf)
    hard = [i for i in range(len(S)) if i not in set(soft.index.tolist())]
    z_lo[hard] = params.bounds.state_lower()[hard]
    z_hi[hard] = params.bounds.state_upper()[hard]
    halfspaces = None
    if settings.obstacles in MAP_ROWS:
        rho = params.mpc.slack_weight if settings.slack_weight_d is None else settings.slack_weight_d
        halfspaces = HalfSpaceRows(settings.obstacle_rows, float(rho), int(S.X), int(S.Y))
    return OCPConstraints(
        z_lo=z_lo, z_hi=z_hi, u_lo=params.u_lower(), u_hi=params.u_upper(), soft=soft, halfspaces=halfspaces
    )


def nmpc_cost(params: Params, layout: ZetaLayout, settings: NMPCSettings) -> OCPCost:
    """(3) with zeta_ref = 0, stage weights times w = dt / Ts, divided by the objective scale."""
    st, mpc = settings, params.mpc
    q, qf, r = weights(params, layout, st.xy_pull)
    u_ref = QuadrotorModel(params.drone).hover_input() if st.u_ref_hover else np.zeros(N_INPUT)
    w = mpc.dt_s / st.paper_step_s if st.stage_scaling else 1.0
    return OCPCost(
        q=q,
        qf=qf,
        r=r,
        u_ref=u_ref,
        stage_factor=w,
        scale=objective_scale(mpc.horizon_s, mpc.dt_s, st.paper_step_s, st.objective_scale),
    )


def nmpc_ocp(params: Params, layout: ZetaLayout, settings: NMPCSettings) -> OCP:
    """The NMPC's OCP: model, cost and constraints from the shared parameters and the settings.

    Parameters
    ----------
    params : Params
        The scenario's shared parameters (drone, heat, bounds, weights, horizon).
    layout : ZetaLayout
        The state layout (rays and POIs of the scenario).
    settings : NMPCSettings
        The validated formulation choices.

    Returns
    -------
    OCP
    """
    return OCP(
        model=nmpc_dynamics(params, layout, settings),
        cost=nmpc_cost(params, layout, settings),
        constraints=nmpc_constraints(params, layout, settings),
    )


__all__ = ["nmpc_ocp", "nmpc_dynamics", "nmpc_cost", "nmpc_constraints", "nmpc_soft_bounds", "weights"]
