"""The NMPC's optimal control problem (2)-(7), built once as an `OCP` description from a
scenario's parameters and validated `NMPCSettings` (sandbox/model/ocp.py has the types).

    zeta = [iota (12), d (N_d), xi (N_xi)],   q = [POI data (, travel, travel_from), psi_ray] (NMPCParamLayout)
    zeta_dot = [f(iota, u) of (1), d_dot of (4), xi_dot of (5)-(7) (+ travel term)]

The plant's own functions (the predictor's cooling of a cold POI fading with `heat_cold`), plus,
with `cost_to_go = "geodesic"` (default), the predictor's travel term a_i t . (vx, vy)
(`travel_gains`, docs/nmpc.md "Cost-to-go"): a cost-to-go along the geodesic path to the POI with
the largest heat per metre, which the 1.5 s horizon cannot see otherwise.

Each backend (IPOPT, RTI via CasADi's conic interface, RTI with HPIPM called directly) is built
from the same description; see docs/nmpc.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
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
#: heat_cold "fading": the predictor's cooling of POI i is multiplied by xi_i / (xi_i + this); at
#: 1 % of xi_max (the paper's 1) a heat is cooled at half the printed rate, above 10 % at 91 % of it
HEAT_COLD_SCALE = 0.01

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
             | travel_from (2, with cost_to_go) | accel (3, with known_acceleration) | psi_ray]

    travel_from is the measured position of the solve, where the travel term's directions are
    taken (`nmpc_dynamics`: the term is linear in the state).
    """

    cost_to_go: bool = False
    known_acceleration: bool = False

    # the slices are read several times a control period (NMPC.stage_params): cached on the
    # (frozen) layout, computed once

    @cached_property
    def travel(self) -> slice:
        """The travel gains a (empty without cost_to_go)."""
        start = len(self.FIELDS) * self.n_poi
        return slice(start, start + (self.n_poi if self.cost_to_go else 0))

    @cached_property
    def travel_from(self) -> slice:
        """The planar point (x, y, m) the travel term's directions are taken at: the measured
        position of the solve (empty without cost_to_go)."""
        return slice(self.travel.stop, self.travel.stop + (2 if self.cost_to_go else 0))

    @cached_property
    def accel(self) -> slice:
        """The known acceleration (x, y, z, m/s^2, world frame) added to the model's (empty
        without known_acceleration): the hook of a disturbance observer."""
        return slice(self.travel_from.stop, self.travel_from.stop + (3 if self.known_acceleration else 0))

    @cached_property
    def psi_ray(self) -> int:
        return self.accel.stop

    @cached_property
    def size(self) -> int:
        return self.accel.stop + 1

    def pack(self, gains, psi_ray_rad: float, travel=None, travel_from_xy_m=None) -> np.ndarray:
        """The whole q: the POI data of `gains`, the travel gains (None: 0), the point their
        directions are taken at (None: the origin) and psi_ray_rad."""
        n_travel = self.travel.stop - self.travel.start
        a = np.zeros(n_travel) if travel is None else np.asarray(travel, float).ravel()
        if a.shape != (n_travel,):
            raise ValueError(f"NMPCParamLayout.pack: {a.size} travel gains, the layout expects {n_travel}")
        n_from = self.travel_from.stop - self.travel_from.start
        p = np.zeros(n_from) if travel_from_xy_m is None or not n_from else np.asarray(travel_from_xy_m, float).ravel()
        if p.shape != (n_from,):
            raise ValueError(
                f"NMPCParamLayout.pack: travel_from_xy_m has {p.size} entries, the layout expects {n_from}"
            )
        acc = np.zeros(self.accel.stop - self.accel.start)
        return np.concatenate([self.pack_poi(gains), a, p, acc, [float(psi_ray_rad)]])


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
    term a_j t . (vx, vy) on the target's heat (t the gradient at the measured position of the
    smoothed distance to its virtual POI, which is the path's): moving the plan's nodes 1..N by
    delta along the path raises each predicted xi_j by a_j delta and the cost by 2 a_j xi_j C delta,
    C = (N - 1) w q_j + q_f,j, so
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
    a = np.zeros(len(xi))
    if not len(xi):
        return a
    # The target's choice on Python floats (it runs every control period on a few POIs, where
    # numpy's per-call overhead was most of its time): the same IEEE operations as the array form
    # score = where(isfinite(D) & (xi > 0), xi / maximum(D, floor_m), -1), hence the same bits.
    xs = xi.tolist()
    score = [
        x / (d if d > floor_m else floor_m) if x > 0 and math.isfinite(d) else -1.0
        for x, d in zip(xs, np.asarray(path_m, float).ravel().tolist(), strict=True)
    ]
    best = max(score)
    if best <= 0:
        return a
    # the first of the (near-)best: a tie (two POIs at the same path length) must not flip on a
    # rounding of the measured position
    j = next(i for i, v in enumerate(score) if v >= best * (1 - 1e-9))
    q_stage, q_final = np.asarray(q_stage, float), np.asarray(q_final, float)
    if q_stage.shape != xi.shape:
        q_stage = np.broadcast_to(q_stage, xi.shape)
    if q_final.shape != xi.shape:
        q_final = np.broadcast_to(q_final, xi.shape)
    g = float(np.add.reduce(q_stage * xi**2)) / (dt_s * speed_m_s)
    C = (n_nodes - 1) * float(q_stage[j]) + float(q_final[j])
    a[j] = min(gain * g / (2 * max(xs[j], XI_FLOOR) * C), TRAVEL_SHARE_MAX * xs[j] / (speed_m_s * n_nodes * dt_s))
    return a


def weights(params: Params, layout: ZetaLayout, xy_pull: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """diag(Q), diag(Q_f), diag(R) in the paper's units; without `xy_pull` Q's x, y weights are 0."""
    q, qf, r = params.mpc.q(layout), params.mpc.qf(layout), params.mpc.r()
    if not xy_pull:
        q[[S.X, S.Y]] = 0.0
        qf[[S.X, S.Y]] = 0.0
    return q, qf, r


#: nmpc_dynamics' forms of the heats in F: "expanded" (one SX expression, every POI's heat law
#: written out), "mapped" (one POI's heat law as a CasADi Function, mapped over the POIs: the
#: generated linearisation is a loop), "auto" (mapped from MAPPED_FROM_POIS POIs on)
HEAT_FORMS = ("auto", "expanded", "mapped")
#: "auto" maps the heats from this many POIs on (docs/speed.md "Many POIs": below it the expanded
#: code builds in a few seconds and linearises faster)
MAPPED_FROM_POIS = 10


def heat_form_used(heat_form: str, n_poi: int) -> str:
    """The form nmpc_dynamics builds: "expanded" or "mapped" (ValueError for an unknown form)."""
    if heat_form not in HEAT_FORMS:
        raise ValueError(f"heat_form must be one of {HEAT_FORMS}, got {heat_form!r}")
    if heat_form == "auto":
        return "mapped" if n_poi >= MAPPED_FROM_POIS else "expanded"
    return heat_form


def nmpc_dynamics(params: Params, layout: ZetaLayout, settings: NMPCSettings, heat_form: str = "auto") -> OCPModel:
    """The stage function F(zeta, u, q) (RK4, `rk4_substeps` per interval) and its parts.

    `heat_form` (HEAT_FORMS) chooses how F holds the heats: the same function either way (equal
    to round-off), "mapped" an MX function whose per-POI part is written once (its C code, and
    gcc's time, nearly independent of the POI count), "expanded" an SX function (faster to
    evaluate and differentiate, but its code grows with the POIs).
    """
    mpc, heat, angles = params.mpc, params.heat, params.sensors.angles_rad
    nz, N, dt = layout.size, mpc.steps, mpc.dt_s
    form = heat_form_used(heat_form, layout.n_xi)
    f_iota = QuadrotorModel(params.drone).f_sym
    # without the cost-to-go, the paper's q (the layout the kinematic planner shares)
    travel = settings.cost_to_go != "none"
    accel = settings.known_acceleration
    plo = NMPCParamLayout(layout.n_xi, travel, accel) if travel or accel else StageParamLayout(layout.n_xi)

    def distance(xy, poi_xy, l_max):
        """The predictor's l: the planar distance, capped smoothly at h_inc's peak (0.8785 l_max)
        with heat_far = "capped" (a POI farther away would otherwise heat *slower*, so that the
        predictor rewards fleeing to a far corner of the map)."""
        l = heat_law.planar_distance(xy, poi_xy, xp=ca)
        if settings.heat_far == "paper":
            return l
        peak = H_INC_PEAK * l_max
        return peak - ca.log1p(ca.exp(CAP_SHARPNESS_1_M * (peak - l))) / CAP_SHARPNESS_1_M

    def predicted_xi_dot(l, xi, k_inc, k_dec, k_sigma, l_max):
        """The predictor's heat law: (5), with the cooling of a cold POI fading (heat_cold)."""
        if settings.heat_cold == "paper":
            return heat_law.xi_dot(l, xi, k_inc, k_dec, k_sigma, l_max, heat, xp=ca)
        warm = ca.fmax(xi, 0.0)  # an RK4 stage a little below 0 is not cooled further
        cooling = heat_law.h_dec(l, xi, k_dec, k_sigma, heat, xp=ca) * warm / (warm + HEAT_COLD_SCALE * heat.xi_max)
        return heat.rate_factor * (heat_law.h_inc(l, k_inc, l_max, xp=ca) + cooling)

    def rates(p, xi, poi_xy, k_inc, k_dec, k_sigma, l_max, a, p_from=None):
        """xi_dot of POIs at poi_xy (n, 2) for the drone at p = [x, y, vx, vy]; a: travel gains
        (None without the cost-to-go), p_from (2,) the point their directions are taken at.
        Elementwise in the POIs: one POI or all of them."""
        l = distance(ca.vertcat(p[0], p[1]), poi_xy, l_max)
        xi_dot = predicted_xi_dot(l, xi, k_inc, k_dec, k_sigma, l_max)
        if a is not None:
            # the travel term a_i t_i . (vx, vy) (travel_gains): t_i the gradient at p_from (the
            # measured position) of l_i, the distance to the (virtual) POI smoothed within the
            # widest cooling well, sqrt(l^2 + sigma_max^2) (|t_i| < 1: the pull fades where the
            # heat law's own well pulls). The term is linear in the state (it integrates to
            # a_i t_i . (p_k - p_0)): the RTI's Gauss-Newton QP takes it exactly. With t_i taken
            # at each node's own position the QP lacked l's lateral curvature (1 / l), and its
            # full step flipped the plan from one side of the path to the other every period
            # (the attitude lost in `obstacle`: docs/safety.md "The parks round" has the log).
            dx, dy = p_from[0] - poi_xy[:, 0], p_from[1] - poi_xy[:, 1]
            smooth = ca.sqrt(dx**2 + dy**2 + heat.sigma_max_m**2)
            xi_dot = xi_dot + a * (dx * p[2] + dy * p[3]) / smooth
        return xi_dot

    q_sx = ca.SX.sym("q", plo.size)
    poi_xy, k_inc, k_dec, k_sigma, l_max, _psi_ray = plo.unpack(q_sx)
    a_sx = q_sx[plo.travel] if isinstance(plo, NMPCParamLayout) and travel else None
    from_sx = q_sx[plo.travel_from] if isinstance(plo, NMPCParamLayout) and travel else None
    # the drone's parameters in q: psi_ray, then (known_acceleration) the acceleration
    drone_q = [plo.psi_ray] + (list(range(plo.accel.start, plo.accel.stop)) if isinstance(plo, NMPCParamLayout) else [])

    def ray_heading(iota, psi_ray_q):
        # ray_yaw "frozen": the rays keep the measured heading psi_0 (q's psi_ray) over the horizon
        return psi_ray_q if settings.ray_yaw == "frozen" else iota[S.PSI]

    def drone_rates(iota, u, e):
        """iota_dot and d_dot for the drone's parameters e = q[drone_q]: psi_ray (and the known
        acceleration, a constant force / m in the world frame, added to the velocities' rates)."""
        iota_dot = f_iota(iota, u)
        if accel:
            iota_dot = iota_dot + ca.vertcat(ca.SX.zeros(int(S.VX)), e[1:4], ca.SX.zeros(len(S) - int(S.VZ) - 1))
        d_dot = distance_rates(iota[S.VX], iota[S.VY], ray_heading(iota, e[0]), angles, xp=ca)
        return iota_dot, d_dot

    def f_zeta(z, u):
        iota = z[layout.iota]
        p = ca.vertcat(iota[S.X], iota[S.Y], iota[S.VX], iota[S.VY])
        xi_dot = rates(p, z[layout.xi], poi_xy, k_inc, k_dec, k_sigma, l_max, a_sx, from_sx)
        iota_dot, d_dot = drone_rates(iota, u, q_sx[drone_q])
        return ca.vertcat(iota_dot, d_dot, xi_dot)

    xy_s, xi_s = ca.SX.sym("xy", 2), ca.SX.sym("xi", layout.n_xi)
    xi_dot_fn = ca.Function(
        "xi_dot",
        [xy_s, xi_s, q_sx],
        [predicted_xi_dot(distance(xy_s, poi_xy, l_max), xi_s, k_inc, k_dec, k_sigma, l_max)],
    )
    zs, us = ca.SX.sym("z", nz), ca.SX.sym("u", N_INPUT)
    h = dt / settings.rk4_substeps
    linearisation = heat_rows = None
    if form == "expanded":
        z_next = zs
        for _ in range(settings.rk4_substeps):
            z_next = rk4(f_zeta, z_next, us, h)
        F = ca.Function("F", [zs, us, q_sx], [z_next], ["zeta", "u", "q"], ["zeta_next"])
    else:
        F, linearisation, heat_rows = _mapped_stage(
            layout, plo, travel, drone_q, settings.rk4_substeps, h, drone_rates, rates
        )
    rays = None
    if settings.ray_yaw == "frozen" and layout.n_d > 0:
        rays = FrozenRays(np.arange(layout.d.start, layout.d.stop), np.asarray(angles, float), int(S.X), int(S.Y))
    return OCPModel(
        F=F,
        nz=nz,
        nu=N_INPUT,
        N=N,
        dt_s=dt,
        params=plo,
        rays=rays,
        f=ca.Function("f_zeta", [zs, us, q_sx], [f_zeta(zs, us)]),
        xi_dot=xi_dot_fn,
        xi_index=layout.xi,
        x_index=int(S.X),
        y_index=int(S.Y),
        linearisation=linearisation,
        heat_rows=heat_rows,
    )


def _rk4_points(f, x, u, dt, point):
    """rk4(f, x, u, dt) written out (the same operations in the same order), with `point` of the
    four states f is evaluated at: (x_next, [point(x), point(x + dt/2 k1), ...])."""
    k1 = f(x, u)
    x2 = x + dt / 2 * k1
    k2 = f(x2, u)
    x3 = x + dt / 2 * k2
    k3 = f(x3, u)
    x4 = x + dt * k3
    k4 = f(x4, u)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), [point(x), point(x2), point(x3), point(x4)]


def _drone_rk4_lin(f_w, w1, u1, psi1, substeps: int, h: float, point) -> ca.Function:
    """(w, u, e) -> (w_next, P, dw_next/d(w, u), dP/d(w, u)) of the drone and rays' RK4 (e: the
    drone's parameters, psi_ray (and the known acceleration)), the
    Jacobian by the chain rule through RK4's four stages (MX), with f's own Jacobian (expanded SX,
    small) at each: the generated code holds f's Jacobian once instead of RK4's expanded one,
    which was most of the mapped form's C code."""
    n_w, nu = w1.numel(), u1.numel()
    wu = ca.vertcat(w1, u1)
    fw = f_w(w1, u1)
    f_lin = ca.Function("drone_f_lin", [w1, u1, psi1], [fw, ca.densify(ca.jacobian(fw, wu))])
    wm, um, pm = ca.MX.sym("w", n_w), ca.MX.sym("u", nu), ca.MX.sym("e", psi1.numel())
    du = ca.horzcat(ca.MX(nu, n_w), ca.MX.eye(nu))  # du/d(w0, u)

    def rows(dx):  # point() of a Jacobian: its x, y, vx, vy rows
        return ca.vertcat(*[dx[int(i), :] for i in (S.X, S.Y, S.VX, S.VY)])

    def f(x, dx):
        k, J = f_lin(x, um, pm)
        return k, J @ ca.vertcat(dx, du)

    x, dx = wm, ca.horzcat(ca.MX.eye(n_w), ca.MX(n_w, nu))
    pts, dpts = [], []
    for _ in range(substeps):  # rk4 / _rk4_points written out, each stage with its derivative
        k1, d1 = f(x, dx)
        x2, dx2 = x + h / 2 * k1, dx + h / 2 * d1
        k2, d2 = f(x2, dx2)
        x3, dx3 = x + h / 2 * k2, dx + h / 2 * d2
        k3, d3 = f(x3, dx3)
        x4, dx4 = x + h * k3, dx + h * d3
        k4, d4 = f(x4, dx4)
        pts += [point(x), point(x2), point(x3), point(x4)]
        dpts += [rows(dx), rows(dx2), rows(dx3), rows(dx4)]
        x, dx = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), dx + h / 6 * (d1 + 2 * d2 + 2 * d3 + d4)
    return ca.Function(
        "drone_rk4_lin", [wm, um, pm], [x, ca.vertcat(*pts), ca.densify(dx), ca.densify(ca.vertcat(*dpts))]
    )


def _mapped_stage(
    layout: ZetaLayout,
    plo: StageParamLayout,
    travel: bool,
    drone_q: list[int],
    substeps: int,
    h: float,
    drone_rates,
    rates,
):
    """F and its linearisation with the heats as one POI's function mapped over the POIs.

    The heats never drive the drone or the rays, so the interval splits in two: the drone and
    rays' RK4 w = [iota, d] -> w_next (expanded, its size independent of the POIs), which also
    returns the planar position and velocity P = [x, y, vx, vy] at each of RK4's evaluation
    points; then each heat's own RK4 driven by those points, one POI's function (P, xi_i, c_i)
    -> xi_i_next, c_i = [x_i, y_i, K_inc, K_dec, K_sigma, l_max (, a_i, travel_from)], mapped. The
    linearisation follows the same split: the heats' rows of A and B are dxi_next/dP (each POI's
    gradient, mapped) times dP/d(w, u) (the drone's), and their diagonal dxi_next/dxi.

    Returns
    -------
    (F, linearisation, heat_rows) : casadi.Function (heat_rows None without POIs)
        F (zeta, u, q) -> zeta_next, (zeta, u, q) -> (zeta_next, dF/dzeta, dF/du) and the heats'
        rows alone (OCPModel.heat_rows).
    """
    n, n_w = plo.n_poi, layout.xi.start
    w1, u1, psi1 = ca.SX.sym("w", n_w), ca.SX.sym("u", N_INPUT), ca.SX.sym("e", len(drone_q))

    def f_w(w, u):
        return ca.vertcat(*drone_rates(w[layout.iota], u, psi1))

    def point(w):
        return ca.vertcat(w[S.X], w[S.Y], w[S.VX], w[S.VY])

    w_next, pts = w1, []
    for _ in range(substeps):
        w_next, more = _rk4_points(f_w, w_next, u1, h, point)
        pts += more
    P = ca.vertcat(*pts)  # (16 substeps,): 4 entries per evaluation point
    drone = ca.Function("drone_rk4", [w1, u1, psi1], [w_next, P])
    drone_lin = _drone_rk4_lin(f_w, w1, u1, psi1, substeps, h, point)
    zm, um, qm = ca.MX.sym("z", layout.size), ca.MX.sym("u", N_INPUT), ca.MX.sym("q", plo.size)
    psi_q = qm[drone_q]
    if n == 0:
        wn, _ = drone(zm, um, psi_q)
        wn2, _, Jw, _ = drone_lin(zm, um, psi_q)
        F = ca.Function("F", [zm, um, qm], [wn], ["zeta", "u", "q"], ["zeta_next"])
        lin = ca.Function("F_lin", [zm, um, qm], [wn2, Jw[:, :n_w], Jw[:, n_w:]])
        return F, lin, None
    n_c = len(plo.FIELDS) + 3 * int(travel)  # (, a_i, travel_from x, y)
    Pv, xi1, c1 = ca.SX.sym("P", P.numel()), ca.SX.sym("xi"), ca.SX.sym("c", n_c)

    def g(p, xi):
        if not travel:
            return rates(p, xi, c1[0:2].T, c1[2], c1[3], c1[4], c1[5], None)
        return rates(p, xi, c1[0:2].T, c1[2], c1[3], c1[4], c1[5], c1[6], c1[7:9])

    x = xi1
    for s in range(substeps):
        k1 = g(Pv[16 * s : 16 * s + 4], x)
        k2 = g(Pv[16 * s + 4 : 16 * s + 8], x + h / 2 * k1)
        k3 = g(Pv[16 * s + 8 : 16 * s + 12], x + h / 2 * k2)
        k4 = g(Pv[16 * s + 12 : 16 * s + 16], x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    poi = ca.Function("poi_rk4", [Pv, xi1, c1], [x]).map(n, "serial")
    JP1 = ca.SX.sym("JP", P.numel(), n_w + N_INPUT)
    # each POI's row of [A B] computed inside its own function (dxi_next/dP times the drone's
    # dP/d(w, u)): straight-line code per POI instead of a sparse product after the map
    row = ca.jacobian(x, Pv) @ JP1
    poi_lin = ca.Function("poi_rk4_lin", [Pv, xi1, c1, JP1], [x, ca.densify(row).T, ca.jacobian(x, xi1)]).map(
        n, "serial"
    )
    # q's POI data is field-major (StageParamLayout): reshaped to (n, fields) and transposed,
    # column i is POI i's
    C = ca.reshape(qm[plo.poi], n, len(plo.FIELDS)).T
    if isinstance(plo, NMPCParamLayout) and travel:
        C = ca.vertcat(C, qm[plo.travel].T, ca.repmat(qm[plo.travel_from], 1, n))
    w, xi = zm[:n_w], zm[layout.xi].T
    wn, Pm = drone(w, um, psi_q)
    F = ca.Function("F", [zm, um, qm], [ca.vertcat(wn, poi(Pm, xi, C).T)], ["zeta", "u", "q"], ["zeta_next"])
    wn, Pm, Jw, JP = drone_lin(w, um, psi_q)
    xn, GJt, gxi = poi_lin(Pm, xi, C, JP)  # (1, n), (n_w + nu, n), (1, n)
    GJ = GJt.T
    A = ca.vertcat(ca.horzcat(Jw[:, :n_w], ca.MX(n_w, n)), ca.horzcat(GJ[:, :n_w], ca.diag(gxi.T)))
    B = ca.vertcat(Jw[:, n_w:], GJ[:, n_w:])
    lin = ca.Function("F_lin", [zm, um, qm], [ca.vertcat(wn, xn.T), A, B], ["zeta", "u", "q"], ["zeta_next", "A", "B"])
    rows = ca.Function(
        "heat_rows",
        [zm, um, qm],
        [xn.T, gxi.T, GJt[: len(S), :], GJt[n_w:, :]],
        ["zeta", "u", "q"],
        ["xi_next", "D", "a", "b"],
    )
    return F, lin, rows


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


def nmpc_ocp(params: Params, layout: ZetaLayout, settings: NMPCSettings, heat_form: str = "auto") -> OCP:
    """The NMPC's OCP: model, cost and constraints from the shared parameters and the settings.

    Parameters
    ----------
    params : Params
        The scenario's shared parameters (drone, heat, bounds, weights, horizon).
    layout : ZetaLayout
        The state layout (rays and POIs of the scenario).
    settings : NMPCSettings
        The validated formulation choices.
    heat_form : str
        How the stage function holds the heats (HEAT_FORMS; nmpc_dynamics): the same OCP.

    Returns
    -------
    OCP
    """
    return OCP(
        model=nmpc_dynamics(params, layout, settings, heat_form),
        cost=nmpc_cost(params, layout, settings),
        constraints=nmpc_constraints(params, layout, settings),
    )


__all__ = [
    "NMPCParamLayout",
    "travel_gains",
    "nmpc_ocp",
    "nmpc_dynamics",
    "HEAT_FORMS",
    "MAPPED_FROM_POIS",
    "heat_form_used",
    "nmpc_cost",
    "nmpc_constraints",
    "nmpc_soft_bounds",
    "weights",
]
