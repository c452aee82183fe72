"""Heat MPC by sequential convex programming (SCP): the reconnaissance problem as one QP per step.

The heat law (5)-(7) is nonlinear in the drone's position p = (x, y) and in xi. Around a
reference path (p_bar_k, xi_bar_k), k = 0..N, it is linearised and discretised (forward Euler
over the SCP step dt):

    xi_{k+1} = xi_k + dt [ f_k + J_p,k (p_k - p_bar_k) + J_xi,k (xi_k - xi_bar_k) ]
    f_k = f(p_bar_k, xi_bar_k),  J_p,k = df/dp (N_xi x 2),  J_xi,k = df/dxi (diagonal: POI i's
    heat depends on xi_i only),     f = rate_factor (h_inc + h_dec)           (`heat_jacobians`)

The reference path is the previous step's predicted path shifted by one step; its heat is
re-simulated from the measured xi with the nonlinear law (clipped to [0, xi_max] as the plant
does, so sigma(xi) stays meaningful). A trust region keeps the new path where the
linearisation is valid: |x_k - x_bar_k| <= r, |y_k - y_bar_k| <= r. The drone is lesson 3's
hover model (zero-order hold over dt), so the QP is

    min   sum_{k=1}^{N} q_xi ||xi_k||^2 + qf_xi ||xi_N||^2 + rho sum (s_lo + s_hi)
          + sum_{k<N} ||iota_k - r||_Q^2 + ||u_k - u*||_R^2 + ||iota_N - r||_Qf^2
    s.t.  iota_0 = measured, xi_0 = measured (clipped)           (parameters)
          iota_{k+1} = Ad iota_k + Bd u_k + c                     (hover model, ZOH)
          xi_{k+1}   = a_k . xi_k + b_x,k x_k + b_y,k y_k + e_k   (linearised heat, parameters)
          |p_k - p_bar_k|_inf <= r                                 (trust region)
          -s_lo <= xi_k,  xi_k <= xi_max + s_hi,  s >= 0           (soft, default 10)
          iota, u within the paper's bounds (hard)

with r = [0, 0, z_ref, 0, 0, psi_ref, 0...] (no pull in x, y unless `xy_pull`). The heat weights
are the paper's q_xi = 5000, qf_xi = 10 and the drone weights its Q, R (Section IV).
Coefficients a, b, e and the reference path are `cp.Parameter`s of one DPP problem built at
`reset`; each SCP step re-assigns them and re-solves with Clarabel (`iterations` > 1
re-linearises about the new solution within the same step). By default one QP is solved every
dt = 0.1 s (`solve_every` = 2 control periods of 50 ms) and u_0 is held over the two periods,
exactly the zero-order hold the prediction assumes; `solve_every=1` re-solves every period.

Why h_dec < 0 at xi = 0 matters: a cold POI keeps "cooling" in the prediction, so the soft
bound xi >= 0 pushes the drone away from it, towards the POIs that heat up: the tour.

Layout: settings; the heat Jacobians; the controller, whose `_build` reads variables ->
parameters -> dynamics -> constraints -> cost -> problem, and whose `act` reads linearise ->
solve -> post-process. Library code: no printing.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any

import cvxpy as cp
import numpy as np

from sandbox.control.base import ControllerInfo, Observation
from sandbox.control.linear_mpc import USABLE_STATUSES, LinearModel, is_dpp
from sandbox.model.heat import POIGains
from sandbox.model.layout import N_INPUT, N_STATE, S, make_state
from sandbox.options import check_cvxpy_solver, settings_class
from sandbox.params import HeatParams, Params
from sandbox.scenario import Scenario

#: (pos_xy_m (2,), xi (N_xi,), pois, heat) -> (f (N_xi,), J_p (N_xi, 2), J_xi (N_xi,))
HeatJacobianFn = Callable[[np.ndarray, np.ndarray, POIGains, HeatParams], tuple]


# ================================================================================================
# Settings
# ================================================================================================
@settings_class
@dataclass(frozen=True)
class SCPSettings:
    """Choices of the SCP heat MPC (the drone, bounds and heat law come from the scenario)."""

    steps: int = 15  # N
    dt_s: float = 0.1  # SCP step: N dt = 1.5 s, the paper's horizon
    trust_region_m: float = 1.0  # r, per axis, around the reference path
    iterations: int = 1  # linearise-solve rounds per control step
    solve_every: int = 2  # control periods per solve: 2 x 50 ms = dt_s, u_0 held as the model holds it
    q_xi: float | None = None  # None: params.mpc.q_xi (5000)
    qf_xi: float | None = None  # None: params.mpc.qf_xi (10)
    q_iota: tuple[float, ...] | None = None  # None: the paper's Q (x, y zeroed unless xy_pull)
    qf_iota: tuple[float, ...] | None = None  # None: the paper's Q_f (same rule)
    r_u: tuple[float, ...] | None = None  # None: the paper's R
    xy_pull: bool = False  # keep Q's x, y weights, i.e. zeta_ref = 0 pulls towards the origin
    z_ref_m: float | None = None  # None: the start altitude
    slack_weight: float | None = None  # rho for the xi bounds; None: params.mpc.slack_weight
    solver: str = "CLARABEL"
    solver_options: dict = field(default_factory=dict)

    def validate(self) -> SCPSettings:
        if self.steps < 1 or self.dt_s <= 0 or self.trust_region_m <= 0 or self.iterations < 1 or self.solve_every < 1:
            raise ValueError(
                "SCPSettings: steps >= 1, dt_s > 0, trust_region_m > 0, iterations >= 1 and solve_every >= 1"
            )
        check_cvxpy_solver(self.solver, "SCPSettings.solver")
        for name, n in (("q_iota", N_STATE), ("qf_iota", N_STATE), ("r_u", N_INPUT)):
            value = getattr(self, name)
            if value is not None and len(value) != n:
                raise ValueError(f"SCPSettings.{name} needs {n} weights, got {len(value)}")
        return self


# ================================================================================================
# The heat law's Jacobians (the library reference of lesson 5's exercise)
# ================================================================================================
def heat_jacobians(pos_xy_m, xi, pois: POIGains, heat: HeatParams):
    """f = xi_dot (5)-(7) with the rate factor, and its Jacobians at one point.

    pos_xy_m (2,) in m, xi (N_xi,). Returns f (N_xi,), J_p = df/d(x, y) (N_xi, 2) in 1/(s m),
    J_xi = df_i/dxi_i (N_xi,) in 1/s. With e = p - poi_i, l = |e|, s = (l / l_max)^2:

        dh_inc/dp  = K_inc 2 sech^2(s) (1 - 2 s tanh s) * 2 e / l_max^2
        h_dec      = -(K_dec + xi) G,   G = exp(-l^2 / (2 sigma^2)) [/(2 pi sigma^2) if normalised]
        dh_dec/dp  = (K_dec + xi) G e / sigma^2
        dh_dec/dxi = -G - (K_dec + xi) dG/dsigma dsigma/dxi,
        dG/dsigma  = G (l^2 / sigma^3 [- 2 / sigma if normalised]),
        dsigma/dxi = K_sigma (1 - tanh^2(K_sigma xi)) (sigma_max - sigma_min)
    """
    p = np.asarray(pos_xy_m, dtype=float)[:2]
    xi = np.asarray(xi, dtype=float)
    e = p[None, :] - pois.xy_m  # (N, 2)
    l2 = np.sum(e**2, axis=1)
    s = l2 / pois.l_max_m**2
    sech2 = 1.0 / np.cosh(s) ** 2
    h_inc = pois.k_inc * 2.0 * s * sech2
    dhinc_dp = (pois.k_inc * 2.0 * sech2 * (1.0 - 2.0 * s * np.tanh(s)) * 2.0 / pois.l_max_m**2)[:, None] * e

    th = np.tanh(pois.k_sigma * xi)
    sig = heat.sigma_min_m + th * (heat.sigma_max_m - heat.sigma_min_m)
    G = np.exp(-l2 / (2.0 * sig**2))
    dG_dsig = G * l2 / sig**3
    if heat.gaussian_normalised:
        G = G / (2.0 * np.pi * sig**2)
        dG_dsig = G * (l2 / sig**3 - 2.0 / sig)
    h_dec = -(pois.k_dec + xi) * G
    dhdec_dp = ((pois.k_dec + xi) * G / sig**2)[:, None] * e
    dsig_dxi = pois.k_sigma * (1.0 - th**2) * (heat.sigma_max_m - heat.sigma_min_m)
    dhdec_dxi = -G - (pois.k_dec + xi) * dG_dsig * dsig_dxi

    c = heat.rate_factor
    return c * (h_inc + h_dec), c * (dhinc_dp + dhdec_dp), c * dhdec_dxi


# ================================================================================================
# The controller
# ================================================================================================
@dataclass
class SCPPlan:
    """One solve: the predicted drone states, inputs, heats, and the reference it linearised about."""

    X: np.ndarray  # (12, N+1)
    U: np.ndarray  # (4, N)
    Xi: np.ndarray  # (N_xi, N+1) as the QP predicts it (linearised)
    xy_ref: np.ndarray  # (2, N+1) the linearisation path
    status: str
    solve_time_s: float
    cost: float


class SCPHeatMPC:
    """Controller: minimise the predicted summed heat with one QP per control period (SCP).

    SCPHeatMPC(settings=None, heat_jacobians=None, record=False, **changes): changes are fields
    of `SCPSettings`; `heat_jacobians` replaces the library's (lesson 5 passes the student's).
    `info.extra` has "cost" (the QP's optimal value), "plan" (SCPPlan) and "predicted_heat_sum".
    On a failed solve it follows the previous plan (then hover) and sets info.fallback.
    """

    name = "scp_mpc"

    def __init__(
        self,
        settings: SCPSettings | None = None,
        heat_jacobians: HeatJacobianFn | None = None,
        record: bool = False,
        **changes,
    ):
        base = settings or SCPSettings()
        unknown = set(changes) - {f.name for f in fields(SCPSettings)}
        if unknown:
            raise TypeError(
                f"unknown SCP setting(s) {', '.join(sorted(unknown))}; "
                f"valid: {', '.join(f.name for f in fields(SCPSettings))}"
            )
        self.settings = replace(base, **changes).validate()
        self._jacobians = heat_jacobians or globals()["heat_jacobians"]
        self.record = record
        self.info = ControllerInfo()
        self.problem: cp.Problem | None = None

    # ---- set-up ---------------------------------------------------------------------------------
    def reset(self, scenario: Scenario) -> None:
        s, params = self.settings, scenario.params
        self.params = params
        self.pois = scenario.poi_gains()
        self.heat = params.heat
        self.model = LinearModel.hover(params, dt_s=s.dt_s, psi_rad=scenario.start_yaw_rad)
        z_ref = scenario.start_xyz_m[2] if s.z_ref_m is None else s.z_ref_m
        self.x_ref = make_state((0.0, 0.0, z_ref), (0.0, 0.0, scenario.start_yaw_rad))
        self._build(params)
        self.builds = getattr(self, "builds", 0) + 1
        self._plan: SCPPlan | None = None
        self._since_plan = 0  # failed solves since the last plan
        self._held = 0  # control periods the current plan's u_0 has been applied
        self.history: list[SCPPlan] = []
        self.info = ControllerInfo()

    def weights(self, params: Params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = self.settings
        q = np.array(s.q_iota if s.q_iota is not None else params.mpc.q_iota, dtype=float)
        qf = np.array(s.qf_iota if s.qf_iota is not None else params.mpc.qf_iota, dtype=float)
        if not s.xy_pull:
            q[[S.X, S.Y]] = 0.0
            qf[[S.X, S.Y]] = 0.0
        r = np.array(s.r_u if s.r_u is not None else params.mpc.r_u, dtype=float)
        return q, qf, r

    def _build(self, params: Params) -> None:
        s = self.settings
        N, n_xi, m = s.steps, self.pois.n, N_INPUT
        q, qf, r = self.weights(params)
        q_xi = params.mpc.q_xi if s.q_xi is None else s.q_xi
        qf_xi = params.mpc.qf_xi if s.qf_xi is None else s.qf_xi
        rho = params.mpc.slack_weight if s.slack_weight is None else s.slack_weight
        xi_lo, xi_hi = params.bounds.xi
        x_lo, x_hi = params.bounds.state_lower(), params.bounds.state_upper()
        u_lo, u_hi = params.u_lower(), params.u_upper()
        self.u_lo, self.u_hi = u_lo, u_hi
        ones = np.ones(N)

        # ==== variables ========================================================================
        X = cp.Variable((N_STATE, N + 1), name="iota")
        U = cp.Variable((m, N), name="u")
        Xi = cp.Variable((n_xi, N + 1), name="xi")
        s_lo = cp.Variable((n_xi, N), nonneg=True, name="slack_xi_lo")
        s_hi = cp.Variable((n_xi, N), nonneg=True, name="slack_xi_hi")
        # ==== parameters (assigned at every step) ==============================================
        P = {
            "x0": cp.Parameter(N_STATE, name="iota0"),
            "xi0": cp.Parameter(n_xi, name="xi0"),
            "xy_bar": cp.Parameter((2, N + 1), name="xy_bar"),  # the linearisation path
            "a": cp.Parameter((n_xi, N), name="a"),  # 1 + dt J_xi
            "bx": cp.Parameter((n_xi, N), name="bx"),  # dt J_p[:, 0]
            "by": cp.Parameter((n_xi, N), name="by"),  # dt J_p[:, 1]
            "e": cp.Parameter((n_xi, N), name="e"),
        }  # dt (f - J_p p_bar - J_xi xi_bar)
        # ==== dynamics =========================================================================
        md = self.model
        spread = np.ones((n_xi, 1))  # broadcasts one row of positions to every POI
        cons = [
            X[:, 0] == P["x0"],
            Xi[:, 0] == P["xi0"],
            X[:, 1:] == md.Ad @ X[:, :N] + md.Bd @ U + np.outer(md.c, ones),
            Xi[:, 1:]
            == (
                cp.multiply(P["a"], Xi[:, :N])
                + cp.multiply(P["bx"], spread @ cp.reshape(X[S.X, :N], (1, N), order="C"))
                + cp.multiply(P["by"], spread @ cp.reshape(X[S.Y, :N], (1, N), order="C"))
                + P["e"]
            ),
        ]
        # ==== constraints ======================================================================
        cons += [
            X[:, 1:] >= np.outer(x_lo, ones),
            X[:, 1:] <= np.outer(x_hi, ones),
            U >= np.outer(u_lo, ones),
            U <= np.outer(u_hi, ones),
            X[[S.X, S.Y], 1:] - P["xy_bar"][:, 1:] <= s.trust_region_m,  # trust region, written
            P["xy_bar"][:, 1:] - X[[S.X, S.Y], 1:] <= s.trust_region_m,  # as two linear rows
            Xi[:, 1:] >= xi_lo - s_lo,
            Xi[:, 1:] <= xi_hi + s_hi,
        ]
        # ==== cost =============================================================================
        err = X - np.outer(self.x_ref, np.ones(N + 1))
        cost = (
            q_xi * cp.sum_squares(Xi[:, 1:])
            + qf_xi * cp.sum_squares(Xi[:, N])
            + rho * (cp.sum(s_lo) + cp.sum(s_hi))
            + cp.sum_squares(np.diag(np.sqrt(q)) @ err[:, :N])
            + cp.sum_squares(np.diag(np.sqrt(qf)) @ err[:, N])
            + cp.sum_squares(np.diag(np.sqrt(r)) @ (U - np.outer(md.u_hover, ones)))
        )
        # ==== problem ==========================================================================
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        if not is_dpp(self.problem):
            raise ValueError("SCPHeatMPC: the QP is not DPP")
        self.X, self.U, self.Xi, self.par = X, U, Xi, P
        self.compilations = 0
        self._prog_id: int | None = None  # id of cvxpy's cached parameter program (a new one: a compilation)

    # ---- the linearisation ------------------------------------------------------------------------
    def reference_path(self, x: np.ndarray) -> np.ndarray:
        """(2, N+1): the previous plan shifted by one control period (first call: stay put)."""
        N = self.settings.steps
        if self._plan is None:
            return np.outer(x[[S.X, S.Y]], np.ones(N + 1))
        shift = self.params.sim.control_period_s / self.settings.dt_s  # fraction of an SCP step
        t_old = np.arange(N + 1)
        periods = self.settings.solve_every + self._since_plan  # control periods since that plan
        t_new = np.minimum(t_old + shift * periods, N)
        xy_old = self._plan.X[[S.X, S.Y], :]
        xy = np.vstack([np.interp(t_new, t_old, xy_old[i]) for i in range(2)])
        xy += (x[[S.X, S.Y]] - xy[:, 0])[:, None]  # re-anchor at the measured position
        return xy

    def linearise(self, xy_bar: np.ndarray, xi0: np.ndarray) -> dict[str, np.ndarray]:
        """Roll the nonlinear heat out along xy_bar from xi0 and linearise about it (Euler, dt)."""
        s = self.settings
        N, n_xi, dt = s.steps, self.pois.n, s.dt_s
        xi_lo, xi_hi = self.params.bounds.xi
        xi_bar = np.empty((n_xi, N + 1))
        xi_bar[:, 0] = xi0
        a, bx, by, e = (np.empty((n_xi, N)) for _ in range(4))
        for k in range(N):
            f, Jp, Jxi = self._jacobians(xy_bar[:, k], xi_bar[:, k], self.pois, self.heat)
            f, Jp, Jxi = np.asarray(f, float), np.asarray(Jp, float), np.asarray(Jxi, float)
            a[:, k] = 1.0 + dt * Jxi
            bx[:, k], by[:, k] = dt * Jp[:, 0], dt * Jp[:, 1]
            e[:, k] = dt * (f - Jp @ xy_bar[:, k] - Jxi * xi_bar[:, k])
            xi_bar[:, k + 1] = np.clip(xi_bar[:, k] + dt * f, xi_lo, xi_hi)
        return {"a": a, "bx": bx, "by": by, "e": e, "xi_bar": xi_bar}

    # ---- one control step -------------------------------------------------------------------------
    def _solve(self) -> tuple[str, float]:
        assert self.problem is not None  # act checks it
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                self.problem.solve(solver=self.settings.solver, **self.settings.solver_options)
            status = self.problem.status
        except cp.error.SolverError as exc:
            status = f"solver_error: {exc}"
        prog = getattr(self.problem._cache, "param_prog", None)
        if prog is None or id(prog) != self._prog_id:
            self.compilations += 1
            self._prog_id = None if prog is None else id(prog)
        return status, time.perf_counter() - t0

    def act(self, obs: Observation) -> np.ndarray:
        if self.problem is None:
            raise RuntimeError("SCPHeatMPC.act before reset(scenario)")
        if self._plan is not None and self._held < self.settings.solve_every and self._since_plan == 0:
            self._held += 1  # between solves: keep u_0 (the model holds it for dt_s anyway)
            self.info = ControllerInfo(status="held", extra={"cost": self.info.extra.get("cost", np.nan)})
            return np.clip(self._plan.U[:, 0], self.u_lo, self.u_hi)
        self._held = 1
        x = np.asarray(obs.state, dtype=float)
        xi0 = np.clip(np.asarray(obs.heat, dtype=float), *self.params.bounds.xi)
        self.par["x0"].value, self.par["xi0"].value = x, xi0
        xy_bar = self.reference_path(x)
        status, total_time = "not solved", 0.0
        for _ in range(self.settings.iterations):
            lin = self.linearise(xy_bar, xi0)
            self.par["xy_bar"].value = xy_bar
            for key in ("a", "bx", "by", "e"):
                self.par[key].value = lin[key]
            status, t = self._solve()
            total_time += t
            if status not in USABLE_STATUSES:
                break
            xy_bar = _solution(self.X)[[S.X, S.Y], :]
        ok = status in USABLE_STATUSES
        new_plan: SCPPlan | None = None
        if ok:
            new_plan = SCPPlan(
                _solution(self.X),
                _solution(self.U),
                _solution(self.Xi),
                xy_bar,
                status,
                total_time,
                float(self.problem.value),
            )
            self._plan, self._since_plan = new_plan, 0
            u = new_plan.U[:, 0]
            if self.record:
                self.history.append(new_plan)
        else:
            self._since_plan += 1
            periods = self.settings.solve_every - 1 + self._since_plan
            k = int(periods * self.params.sim.control_period_s / self.settings.dt_s)
            last = self._plan
            u = last.U[:, k] if last is not None and k < self.settings.steps else self.model.u_hover
        u = np.clip(u, self.u_lo, self.u_hi)
        extra: dict[str, Any] = {"cost": float(self.problem.value) if ok else np.nan, "status": status}
        if new_plan is not None:
            extra.update(plan=new_plan, predicted_heat_sum=float(new_plan.Xi[:, -1].sum()))
        self.info = ControllerInfo(solve_time_s=total_time, status=status, fallback=not ok, extra=extra)
        return u


def _solution(var: cp.Variable) -> np.ndarray:
    """A copy of var's value after a solve with a usable status (cvxpy sets every variable then)."""
    value = var.value
    if value is None:
        raise RuntimeError(f"cvxpy left {var.name()} without a value after a solve it reported usable")
    return np.array(value, dtype=float)


__all__ = ["SCPHeatMPC", "SCPSettings", "SCPPlan", "heat_jacobians"]
