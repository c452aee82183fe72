"""IPOPT on the full NLP of an `OCP` description (multiple shooting), the reference backend.

    w = [vec Z, vec U, vec S] (DecisionLayout; S: soft bounds', then half-spaces' slacks)
    p = [zeta_0, q, half-space rows (N, n_rows, 3) flattened node by node]
    g = [ zeta_0 - Z_0 | F(Z_k, U_k, q) - Z_{k+1} | soft rows and half-space rows of nodes 1..N ]

The dynamics block of g is an (nz x N+1) matrix and the soft block (n_rows x N), so the shifted
warm start of the multipliers is a column shift of each (`Guess.lam_g`). IPOPT's Hessian of the
Lagrangian is one of four variants (`IpoptOptions.hessian`, docs/speed.md has their figures).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from sandbox.control.solve import Guess, RealTimeMonitor, SolveResult, SolveStatus
from sandbox.model.ocp import OCP, DecisionLayout

#: IPOPT return statuses and what they mean for the controller (any other: NUMERICAL)
IPOPT_STATUS = {
    "Solve_Succeeded": SolveStatus.SOLVED,
    "Solved_To_Acceptable_Level": SolveStatus.SOLVED,
    "Maximum_Iterations_Exceeded": SolveStatus.MAX_ITER,
    "Maximum_CpuTime_Exceeded": SolveStatus.MAX_ITER,
    "Maximum_WallTime_Exceeded": SolveStatus.MAX_ITER,
    "Infeasible_Problem_Detected": SolveStatus.INFEASIBLE,
}


@dataclass(frozen=True)
class IpoptOptions:
    """The IPOPT backend's options (NMPCSettings fields of the same names)."""

    hessian: str = "euler"
    max_iter: int = 100
    tol: float = 1e-4
    acceptable_tol: float = 1e-2
    warm_start: bool = True
    max_cpu_time_s: float | None = None
    ipopt_options: dict[str, Any] = field(default_factory=dict)


class IpoptBackend:
    """IPOPT on the NLP of `ocp`; `solve(zeta0, q, guess) -> SolveResult` (the Backend protocol)."""

    def __init__(self, ocp: OCP, options: IpoptOptions):
        self.ocp, self.options = ocp, options
        m, c = ocp.model, ocp.constraints
        self.real_time = RealTimeMonitor(m.dt_s, f"IPOPT on {m.nz} states ({m.params.n_poi} POIs), N = {m.N}")
        self.layout = DecisionLayout(m.nz, m.nu, c.n_slack, m.N)
        w, Z, U, S = self.layout.symbols()
        self.n_rows = c.n_halfspaces
        p = ca.MX.sym("p", m.nz + m.params.size + 3 * self.n_rows * m.N)
        g = self._constraints(Z, U, S, p)
        J = self._objective(Z, U, S)
        self._bounds()
        self.nlp = {"x": w, "f": J, "g": g, "p": p}
        self.solver = ca.nlpsol("nmpc", "ipopt", self.nlp, self._options(g.numel(), p.numel()))

    # -------------------------------------------------------------------------------------------
    def _constraints(self, Z, U, S, p):
        """g and its bounds: the dynamics block, then the finite sides of the soft bounds."""
        m, soft, hs = self.ocp.model, self.ocp.constraints.soft, self.ocp.constraints.halfspaces
        nz, N, nq, nh = m.nz, m.N, m.params.size, self.n_rows
        zeta0, q = p[:nz], p[nz : nz + nq]
        g_dyn = ca.horzcat(zeta0 - Z[:, 0], m.F.map(N)(Z[:, :N], U, q) - Z[:, 1:])
        has_lo, has_hi = np.flatnonzero(np.isfinite(soft.lower)), np.flatnonzero(np.isfinite(soft.upper))
        Zs = Z[soft.index.tolist(), 1:]
        parts = [Zs[has_lo, :] + S[has_lo, :], Zs[has_hi, :] - S[has_hi, :]]
        lo_parts = [soft.lower[has_lo], np.full(len(has_hi), -np.inf)]
        hi_parts = [np.full(len(has_lo), np.inf), soft.upper[has_hi]]
        if nh:
            assert hs is not None  # nh counts its rows
            # n_x x_k + n_y y_k + h - b >= 0: column k-1 of P holds node k's rows [n_x, n_y, b] x nh
            P = ca.reshape(p[nz + nq :], 3 * nh, N)
            X, Y = ca.repmat(Z[hs.x_index, 1:], nh, 1), ca.repmat(Z[hs.y_index, 1:], nh, 1)
            parts.append(P[0::3, :] * X + P[1::3, :] * Y + S[len(soft) :, :] - P[2::3, :])
            lo_parts.append(np.zeros(nh))
            hi_parts.append(np.full(nh, np.inf))
        g_soft = ca.vertcat(*parts)
        lbg_soft = np.tile(np.concatenate(lo_parts), N)
        ubg_soft = np.tile(np.concatenate(hi_parts), N)
        self._lbg = np.concatenate([np.zeros(nz * (N + 1)), lbg_soft])
        self._ubg = np.concatenate([np.zeros(nz * (N + 1)), ubg_soft])
        self.n_soft_rows = len(has_lo) + len(has_hi) + nh
        return ca.vertcat(ca.vec(g_dyn), ca.vec(g_soft))

    def _bounds(self) -> None:
        """Bounds on w: hard state boxes at nodes 1..N (node 0 is the measurement), inputs, s >= 0."""
        c, lay = self.ocp.constraints, self.layout
        N = lay.N
        z_lo, z_hi = np.full((lay.nz, N + 1), -np.inf), np.full((lay.nz, N + 1), np.inf)
        z_lo[:, 1:], z_hi[:, 1:] = c.z_lo[:, None], c.z_hi[:, None]
        u_lo, u_hi = np.tile(c.u_lo[:, None], (1, N)), np.tile(c.u_hi[:, None], (1, N))
        s_lo, s_hi = np.zeros((lay.n_soft, N)), np.full((lay.n_soft, N), np.inf)
        self._lbx, self._ubx = lay.pack(z_lo, u_lo, s_lo), lay.pack(z_hi, u_hi, s_hi)

    def _objective(self, Z, U, S):
        """(3): scale (w (stage + rho . s) + terminal)."""
        cost, N = self.ocp.cost, self.ocp.N
        dU = U - ca.repmat(ca.DM(cost.u_ref), 1, N)
        J_stage = ca.sum2(ca.mtimes(ca.DM(cost.q).T, Z[:, :N] ** 2)) + ca.sum2(ca.mtimes(ca.DM(cost.r).T, dU**2))
        J_slack = ca.sum2(ca.mtimes(ca.DM(self.ocp.constraints.slack_weights()).T, S))
        J_term = ca.mtimes(ca.DM(cost.qf).T, Z[:, N] ** 2)
        return cost.scale * (cost.stage_factor * (J_stage + J_slack) + J_term)

    def _hessian(self, n_g: int, n_p: int) -> ca.Function:
        """The Hessian of the Lagrangian of a structured variant (IpoptOptions.hessian):
        the cost's constant diagonal times lam_f, plus an Euler model of the dynamics' curvature
        ("euler": all of f; "heat-curvature": the heat law only; "gauss-newton": none)."""
        m, cost, lay = self.ocp.model, self.ocp.cost, self.layout
        nz, nu, N, w, dt = m.nz, m.nu, m.N, cost.stage_factor, m.dt_s
        hz = np.concatenate([np.tile(2 * w * cost.q, N), 2 * cost.qf])
        hdiag = cost.scale * np.concatenate([hz, np.tile(2 * w * cost.r, N), np.zeros(lay.n_soft * N)])
        xs, ps = ca.SX.sym("x", lay.size), ca.SX.sym("p", n_p)
        lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", n_g)
        qs = ps[nz : nz + m.params.size]
        H = ca.SX(ca.DM(ca.Sparsity.diag(lay.size), hdiag)) * lam_f
        Zx = ca.reshape(xs[: nz * (N + 1)], nz, N + 1)
        Lg = ca.reshape(lam_g[: nz * (N + 1)], nz, N + 1)
        if self.options.hessian == "heat-curvature":
            # sum_k lam_{k+1, xi} . (dt xi_dot(x_k, y_k, xi_k)): node k+1's heat defect multiplier
            # times an Euler step of the heat law
            xi, xi_dot = m.xi_index, m.xi_dot
            assert xi_dot is not None, "OCPModel.xi_dot is needed for hessian='heat-curvature'"
            L = sum(
                ca.dot(Lg[xi, k + 1], dt * xi_dot(ca.vertcat(Zx[m.x_index, k], Zx[m.y_index, k]), Zx[xi, k], qs))  # type: ignore[misc, index]  # CasADi SX, slice index
                for k in range(N)
            )
            H = H + ca.hessian(L, xs)[0]
        elif self.options.hessian == "euler":
            # sum_k lam_{k+1} . (dt f_zeta(Z_k, U_k)): the exact Hessian of the forward-Euler
            # transcription, standing in for RK4's
            Ux = ca.reshape(xs[nz * (N + 1) : nz * (N + 1) + nu * N], nu, N)
            f = m.f
            assert f is not None, "OCPModel.f is needed for hessian='euler'"
            L = sum(ca.dot(Lg[:, k + 1], dt * f(Zx[:, k], Ux[:, k], qs)) for k in range(N))  # type: ignore[misc]
            H = H + ca.hessian(L, xs)[0]
        return ca.Function(
            "nlp_hess_l", [xs, ps, lam_f, lam_g], [ca.triu(H)], ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]
        )

    def _options(self, n_g: int, n_p: int) -> dict[str, Any]:
        o = self.options
        opts: dict[str, Any] = {
            "print_time": False,
            "error_on_fail": False,
            "expand": True,  # the MX graph as SX: a faster virtual machine
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": int(o.max_iter),
            "ipopt.tol": o.tol,
            "ipopt.acceptable_tol": o.acceptable_tol,
            "ipopt.acceptable_iter": 5,
            "ipopt.linear_solver": "mumps",
        }
        if o.hessian != "exact":
            opts["hess_lag"] = self._hessian(n_g, n_p)
        if o.max_cpu_time_s is not None:
            opts["ipopt.max_cpu_time"] = float(o.max_cpu_time_s)
        if o.warm_start:
            opts.update(
                {
                    "ipopt.warm_start_init_point": "yes",
                    "ipopt.warm_start_bound_push": 1e-6,
                    "ipopt.warm_start_slack_bound_push": 1e-6,
                    "ipopt.warm_start_mult_bound_push": 1e-6,
                    "ipopt.mu_init": 1e-4,
                }
            )
        opts.update({k if k.startswith("ipopt.") else f"ipopt.{k}": v for k, v in o.ipopt_options.items()})
        return opts

    # -------------------------------------------------------------------------------------------
    def solve(
        self, zeta0: np.ndarray, stage_params: np.ndarray, guess: Guess, rows: np.ndarray | None = None
    ) -> SolveResult:
        """One IPOPT solve from `guess` (primal, and dual when it has multipliers) under the
        half-space `rows` (N, n_rows, 3; None: inactive)."""
        lay, N = self.layout, self.ocp.N
        t0 = time.perf_counter()
        hs = self.ocp.constraints.halfspaces
        p_rows = np.zeros(0) if hs is None else hs.check(rows, N).ravel()
        kw = {
            "x0": lay.pack(guess.Z, guess.U, guess.S),
            "p": np.concatenate([zeta0, stage_params, p_rows]),
            "lbx": self._lbx,
            "ubx": self._ubx,
            "lbg": self._lbg,
            "ubg": self._ubg,
        }
        if guess.lam_x is not None and guess.lam_g is not None:
            kw.update(lam_x0=lay.pack(*guess.lam_x), lam_g0=np.concatenate([m.ravel("F") for m in guess.lam_g]))
        sol = self.solver(**kw)
        stats = self.solver.stats()
        message = str(stats.get("return_status", "unknown"))
        w = np.asarray(sol["x"]).ravel()
        Z, U, S = lay.unpack(w)
        lam_g = np.asarray(sol["lam_g"]).ravel()
        n_dyn = lay.nz * (N + 1)
        self.real_time.record(time.perf_counter() - t0, guess.cold)
        return SolveResult(
            IPOPT_STATUS.get(message, SolveStatus.NUMERICAL),
            Z=Z,
            U=U,
            S=S,
            lam_x=lay.unpack(np.asarray(sol["lam_x"]).ravel()),
            lam_g=(
                lam_g[:n_dyn].reshape((lay.nz, N + 1), order="F"),
                lam_g[n_dyn:].reshape((self.n_soft_rows, N), order="F"),
            ),
            objective=float(sol["f"]),
            iterations=int(stats.get("iter_count", 0)),
            total_s=time.perf_counter() - t0,
            message=message,
        )


__all__ = ["IpoptBackend", "IpoptOptions", "IPOPT_STATUS"]
