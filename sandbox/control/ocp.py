"""The NMPC's optimal control problem (2)-(7), built once as an `OCP` description from a
scenario's parameters and validated `NMPCSettings` (sandbox/model/ocp.py has the types).

    zeta = [iota (12), d (N_d), xi (N_xi)],   q = [POI data, psi_ray (, travel)] (NMPCParamLayout)
    zeta_dot = [f(iota, u) of (1), d_dot of (4), xi_dot of (5)-(7) (+ travel term)]

The plant's own functions, plus, with `cost_to_go = "geodesic"`, the predictor's travel term
a_i dl_i/dt (`travel_gains`, docs/nmpc.md "Cost-to-go"): a cost-to-go along the geodesic path to
the POI with the largest heat per metre, which the 1.5 s horizon cannot see otherwise.

Each backend (IPOPT, RTI via CasADi's conic interface, RTI with HPIPM called directly) is built
from the same description; see docs/nmpc.md.
"""

from __future__ import annotations

from dataclasses import dataclass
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


@dataclass(frozen=True)
class NMPCParamLayout(StageParamLayout):
    """The NMPC's stage parameters: StageParamLayout's POI data, then, with `cost_to_go`, one
    travel gain a_i (heat per metre) per POI (`travel_gains`; 0: no travel term for that POI),
    then, with `known_acceleration`, a constant acceleration (3, m/s^2, world frame) the model adds,
    then psi_ray, last as in StageParamLayout (the RTI backends read the rays' heading as q[-1]).

        q = [x | y | K_inc | K_dec | K_sigma | l_max | travel (n, with cost_to_go)
             | accel (3, with known_acceleration) | psi_ray]
    """

    cost_to_go: bool = False
    known_acceleration: bool = False

    @property
    def travel(self) -> slice:
        """The travel gains a (empty without cost_to_go)."""
        start = len(self.FIELDS) * self.n_poi
        return slice(start, start + (self.n_poi if self.cost_to_go else 0))

    @property
    def accel(self) -> slice:
        """The known acceleration (x, y, z, m/s^2, world frame) added to the model's (empty
        without known_acceleration): the hook of a disturbance observer."""
        return slice(self.travel.stop, self.travel.stop + (3 if self.known_acceleration else 0))

    @property
    def psi_ray(self) -> int:
        return self.accel.stop

    @property
    def size(self) -> int:
        return self.accel.stop + 1

    def pack(self, gains, psi_ray_rad: float, travel=None) -> np.ndarray:
        """The whole q: the POI data of `gains`, the travel gains (None: 0) and psi_ray_rad."""
        n_travel = self.travel.stop - self.travel.start
        a = np.zeros(n_travel) if travel is None else np.asarray(travel, float).ravel()
        if a.shape != (n_travel,):
            raise ValueError(f"NMPCParamLayout.pack: {a.size} travel gains, the layout expects {n_travel}")
        acc = np.zeros(self.accel.stop - self.accel.start)
        return np.concatenate([self.pack_poi(gains), a, acc, [float(psi_ray_rad)]])


#: travel_gains: the smallest heat of the target a_j is divided by (bounds a_j near xi = 0)
XI_FLOOR = 0.05
#: travel_gains: a_j v T at most this times xi_j (the travel term moves the target's predicted
#: heat by at most half of it over a horizon flown at the speed bound: a first-order correction
#: that cannot by itself drive a heat below 0, where its soft bound would hold the plan back)
TRAVEL_SHARE_MAX = 0.5


def travel_gains(
    xi,
    path_m,
    speed_m_s: float,
    dt_s: float,
    n_nodes: int,
    q_stage,
    q_final,
    floor_m: float,
    gain: float = 1.0,
) -> np.ndarray:
    """The cost-to-go's travel gains a (n,), heat per metre, of one solve (docs/nmpc.md
    "Cost-to-go").

    Target: the POI with the largest heat per metre of path, j = argmax xi_j / max(D_j, floor_m)
    over the POIs with a heat above 0 and a finite path D_j (m, geodesic). Cost-to-go: every
    metre of path to it delays the patrol by 1/v s (v the speed bound), during which the heats
    cost what they cost now, so V(p) = g D_j(p) with g = sum_i w q_i xi_i^2 / (dt v) (the stage
    cost per second times the seconds per metre). The OCP takes V through the predictor's travel
    term a_j dl_j/dt on the target's heat (l_j: the distance to its virtual POI, whose gradient
    at the drone is the path's): moving the plan's nodes 1..N by delta along the path raises each
    predicted xi_j by a_j delta and the cost by 2 a_j xi_j C delta, C = (N - 1) w q_j + q_f,j, so
    a_j = gain g / (2 max(xi_j, XI_FLOOR) C) makes that g delta; capped at TRAVEL_SHARE_MAX xi_j /
    (v N dt). Every other a_i is 0; all are 0 when no heat is above 0.

    Parameters
    ----------
    xi : array (n,)
        The measured heats.
    path_m : array (n,)
        The path length from the drone to each POI, m (inf: unreachable).
    speed_m_s : float
        The travel speed v, m/s (> 0).
    dt_s : float
        The shooting interval, s.
    n_nodes : int
        N, the horizon's intervals.
    q_stage, q_final : array (n,)
        Each heat's stage weight w q_i (stage factor included) and terminal weight q_f,i.
    floor_m : float
        The smallest path a heat is divided by when choosing the target, m.
    gain : float
        Multiplies a_j before the cap (1: the cost-to-go as derived).
    """
    if not (speed_m_s > 0 and dt_s > 0 and n_nodes >= 1):
        raise ValueError(
            f"travel_gains: speed_m_s, dt_s > 0 and n_nodes >= 1 needed, got {speed_m_s}, {dt_s}, {n_nodes}"
        )
    xi = np.asarray(xi, float).ravel()
    D = np.asarray(path_m, float).ravel()
    q_stage, q_final = np.broadcast_to(q_stage, xi.shape), np.broadcast_to(q_final, xi.shape)
    a = np.zeros(len(xi))
    score = np.where(np.isfinite(D) & (xi > 0), xi / np.maximum(D, floor_m), -1.0)
    if not len(xi) or score.max() <= 0:
        return a
    # the first of the (near-)best: a tie (two POIs at the same path length) must not flip on a
    # rounding of the measured position
    j = int(np.flatnonzero(score >= score.max() * (1 - 1e-9))[0])
    g = float(np.sum(q_stage * xi**2)) / (dt_s * speed_m_s)
    C = (n_nodes - 1) * float(q_stage[j]) + float(q_final[j])
    a[j] = min(gain * g / (2 * max(xi[j], XI_FLOOR) * C), TRAVEL_SHARE_MAX * xi[j] / (speed_m_s * n_nodes * dt_s))
    return a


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
    # without the cost-to-go, the paper's q (the layout the kinematic planner shares)
    travel = settings.cost_to_go != "none"
    accel = settings.known_acceleration
    plo = NMPCParamLayout(layout.n_xi, travel, accel) if travel or accel else StageParamLayout(layout.n_xi)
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
        if isinstance(plo, NMPCParamLayout) and plo.cost_to_go:
            # the travel term a_i dl_i/dt (travel_gains): l_i the uncapped distance to the (virtual)
            # POI, so that each metre along the geodesic path adds a_i of heat (exactly: the term
            # integrates to a_i (l_i(p_k) - l_i(p_0)), whatever the path), l_i measured to the
            # POI, smoothed within the widest cooling well (sqrt(l^2 + sigma_max^2): the pull
            # fades where the heat law's own well pulls, and has no cone at the POI, where the
            # direction of |p - v| flips and the plan chattered across it)
            dx, dy = iota[S.X] - poi_xy[:, 0], iota[S.Y] - poi_xy[:, 1]
            dl_dt = (dx * iota[S.VX] + dy * iota[S.VY]) / ca.sqrt(dx**2 + dy**2 + heat.sigma_max_m**2)
            xi_dot = xi_dot + q[plo.travel] * dl_dt
        # ray_yaw "frozen": the rays keep the measured heading psi_0 (q's psi_ray) over the horizon
        psi_ray = psi_ray_q if settings.ray_yaw == "frozen" else iota[S.PSI]
        d_dot = distance_rates(iota[S.VX], iota[S.VY], psi_ray, angles, xp=ca)
        iota_dot = f_iota(iota, u)
        if isinstance(plo, NMPCParamLayout) and plo.known_acceleration:  # a constant force / m, world frame
            iota_dot = iota_dot + ca.vertcat(ca.SX.zeros(6), q[plo.accel], ca.SX.zeros(3))
        return ca.vertcat(iota_dot, d_dot, xi_dot)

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


__all__ = [
    "NMPCParamLayout",
    "travel_gains",
    "nmpc_ocp",
    "nmpc_dynamics",
    "nmpc_cost",
    "nmpc_constraints",
    "nmpc_soft_bounds",
    "weights",
]
