"""Fewer heat states in the real-time iteration's QP: the K heats nearest the drone stay QP states,
every other heat enters the QP as an affine cost on the drone (issue 16, "Many POIs";
docs/speed.md "Many POIs").

Why. HPIPM's Riccati recursion costs about nx^3 per stage and every POI's heat is a state
(nx = 12 + n_POI), so the QP dominates the step from a few tens of POIs on. Yet a heat never
feeds back into the drone: linearised, heat i follows the scalar recursion

    h_i,k+1 = D_i,k h_i,k + a_i,k' x_k + b_i,k' u_k + c_i,k          (x_k: the drone's state)

and its cost is w q_i h_i,k^2 (stages) + q_f,i h_i,N^2. Written through the recursion, the cost of
one heat is a quadratic in the drone's trajectory; its gradient at the linearisation point is
exact and cheap by the adjoint recursion

    lambda_i,N = 2 s q_f,i h_i,N,   lambda_i,k = 2 s w q_i h_i,k + D_i,k lambda_i,k+1,
    d cost / d x_k = sum_i lambda_i,k+1 a_i,k,   d cost / d u_k = sum_i lambda_i,k+1 b_i,k

(s the objective scale), while its curvature, (the heat's sensitivity to the path)^2, couples
every pair of stages and has no place in a stage-wise QP. So:

- the K POIs nearest the drone (`qp_heats`; where the cooling well acts, the curvature is large
  and the heat's soft bounds can be active) keep their heat as a QP state with its cost and
  bounds: the RTI of the OCP with K POIs (`nmpc_ocp` on K POIs; which POIs fill the K slots is
  chosen per solve through the stage parameters q);
- every other heat adds its exact gradient to the QP's linear cost (HPIPM's q_k, r_k) and loses
  its curvature and its soft bounds (a far heat rises: its bounds are not in reach), and its plan
  is the linearised recursion along the QP's new drone plan, as the full QP's rows would give.

With K >= n_POI this is the full RTI (the same QP). It is an approximation otherwise: a setting
(NMPCSettings.qp_heats, 0 = every heat in the QP, the default), measured in docs/speed.md.
"""

from __future__ import annotations

import os

import casadi as ca
import numpy as np

from sandbox.control.hpipm_solver import CFunction, DirectRTISolver
from sandbox.control.solve import Guess, RealTimeMonitor, SolveResult
from sandbox.model.layout import S, StageParamLayout
from sandbox.model.ocp import OCP


def reduced_params(full: StageParamLayout, reduced: StageParamLayout, q: np.ndarray, sel: np.ndarray) -> np.ndarray:
    """The stage parameters of the K-POI OCP from those of the full one: POIs `sel` in its slots
    (every per-POI field, the travel gains where the layouts have them), the same known
    acceleration and psi_ray."""
    out = np.zeros(reduced.size)
    for name in full.FIELDS:
        out[reduced.block(name)] = q[full.block(name)][sel]
    t_full, t_red = getattr(full, "travel", slice(0, 0)), getattr(reduced, "travel", slice(0, 0))
    if t_red.stop > t_red.start:
        out[t_red] = q[t_full][sel]
        out[reduced.travel_from] = q[full.travel_from]  # type: ignore[attr-defined]
    a_full, a_red = getattr(full, "accel", slice(0, 0)), getattr(reduced, "accel", slice(0, 0))
    out[a_red] = q[a_full]  # the known acceleration (both or neither have it: the same settings)
    out[reduced.psi_ray] = q[full.psi_ray]
    return out


class _FarCostRTI(DirectRTISolver):
    """The direct RTI on the K-POI OCP, with the far heats' gradient added to the QP's linear cost
    at every linearisation (`far` set by HeatReducedRTI before each solve)."""

    far: HeatReducedRTI | None = None

    def _linearise(self, zeta0, q, Z, U) -> None:
        super()._linearise(zeta0, q, Z, U)
        if self.far is not None:
            gx, gu = self.far.gradient(Z, U)
            nx, N = self.nx, self.ocp.N
            qv = np.zeros((nx, N + 1), order="F")
            qv[: gx.shape[0], :N] = gx
            rv = np.asfortranarray(self._r0[:, None] + gu)
            self.hp.set_range("q", 1, N, qv[:, 1:].ctypes.data, nx)
            self.hp.set_range("r", 0, N, rv.ctypes.data, self.ocp.nu)
            self._far_data = (qv, rv)

    def _cost(self) -> None:
        super()._cost()
        cost = self.ocp.cost
        self._r0 = -2 * cost.scale * cost.stage_factor * cost.r * cost.u_ref


class HeatReducedRTI:
    """The Backend protocol (`solve(zeta0, q, guess, rows) -> SolveResult`) on the full OCP, solved
    as the RTI of the K-POI OCP plus the far heats' affine cost (module docstring).

    Parameters
    ----------
    full : OCP
        The NMPC's OCP with every POI (its model must have the mapped linearisation or any F).
    reduced : OCP
        The same OCP on K POIs (`nmpc_ocp` with a ZetaLayout of K heats).
    compile_stage, cache, qp_tol, qp_iter_max, eliminate_d, sqp_iterations, cold_start_iterations, tol_comp
        As DirectRTISolver's.
    """

    def __init__(
        self,
        full: OCP,
        reduced: OCP,
        compile_stage: bool = True,
        cache: str | os.PathLike | None = None,
        qp_tol: float = 1e-6,
        qp_iter_max: int = 50,
        eliminate_d: bool = True,
        sqp_iterations: int = 1,
        cold_start_iterations: int = 30,
        tol_comp: float | None = None,
    ):
        m, mr = full.model, reduced.model
        if m.xi_index is None or mr.xi_index is None:
            raise ValueError("HeatReducedRTI needs models that name their heats (OCPModel.xi_index)")
        self.full, self.reduced = full, reduced
        self.n, self.K = m.params.n_poi, mr.params.n_poi
        if not 1 <= self.K < self.n:
            raise ValueError(f"HeatReducedRTI: K = {self.K} heats in the QP must lie in 1..{self.n - 1}")
        self.xi, self.xi_r = m.xi_index, mr.xi_index
        self.inner = _FarCostRTI(
            reduced,
            compile_stage,
            cache,
            qp_tol,
            qp_iter_max,
            eliminate_d=eliminate_d,
            sqp_iterations=sqp_iterations,
            cold_start_iterations=cold_start_iterations,
            tol_comp=tol_comp,
        )
        self.sqp_iterations, self.cold_start_iterations = sqp_iterations, cold_start_iterations
        self.compiled, self.compile_cached = self.inner.compiled, self.inner.compile_cached
        self.compile_flags = self.inner.compile_flags
        self._heat_rows(compile_stage, cache)
        c = full.cost
        s, w = c.scale, c.stage_factor
        self._q2 = 2 * s * w * c.q[self.xi]  # d(stage cost)/dh = q2 h
        self._qf2 = 2 * s * c.qf[self.xi]
        self.real_time = RealTimeMonitor(
            m.dt_s, f"HeatReducedRTI on {full.nz} states ({self.n} POIs, {self.K} in the QP), N = {full.N}"
        )

    # ---------------------------------------------------------------- construction -----------
    def _heat_rows(self, compile_stage: bool, cache) -> None:
        """(Z, U, q) -> (h_next (n, N), D (n, N), a (12 n, N), b (4 n, N)): every heat's row of the
        linearised dynamics at the N nodes (the drone's columns; d never drives a heat)."""
        m, N, nz, nu = self.full.model, self.full.N, self.full.nz, self.full.nu
        zs, us, qs = ca.MX.sym("z", nz), ca.MX.sym("u", nu), ca.MX.sym("q", m.params.size)
        if m.heat_rows is not None:  # the mapped model's own: no full A is formed
            hn, D, a, b = m.heat_rows(zs, us, qs)
        else:
            xi, iota = list(range(self.xi.start, self.xi.stop)), list(range(12))
            zn = m.F(zs, us, qs)
            A, B = ca.jacobian(zn, zs), ca.jacobian(zn, us)
            hn, D, a, b = zn[xi], ca.diag(A[xi, xi]), A[xi, iota].T, B[xi, :].T
        one = ca.Function("heat_rows", [zs, us, qs], [hn, D, ca.vec(ca.densify(a)), ca.vec(ca.densify(b))])
        zb, ub, qb = ca.MX.sym("Z", nz, N), ca.MX.sym("U", nu, N), ca.MX.sym("q", m.params.size)
        outs = one.map(N, "serial")(zb, ub, qb)
        fn = ca.Function("heat_rows_all", [zb, ub, qb], [ca.densify(o) for o in outs])
        self._rows_c = None
        if compile_stage:
            lib = self.inner.compile(fn)
            if lib is not None:
                self._rows_c = CFunction(fn, lib)
        self._rows_fn = fn

    # ---------------------------------------------------------------- each solve --------------
    def select(self, zeta0: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The K POIs nearest the drone (planar, to the POI positions in q), in POI order."""
        lay = self.full.model.params
        xy = q[lay.xy].reshape(-1, 2, order="F")
        d2 = np.sum((xy - zeta0[[S.X, S.Y]]) ** 2, axis=1)
        return np.sort(np.argsort(d2, kind="stable")[: self.K])

    def _rows(self, Z: np.ndarray, U: np.ndarray):
        N = self.full.N
        if self._rows_c is not None:
            out = self._rows_c(Z[:, :N], U, self._q)
        else:
            out = [np.asarray(o) for o in self._rows_fn(Z[:, :N], U, self._q)]
        hn, D, a, b = (np.asarray(o, float) for o in out)
        n = self.n
        return hn, D, a.reshape(12, n, N, order="F"), b.reshape(self.full.nu, n, N, order="F")

    def gradient(self, Zr: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The far heats' cost gradient (12, N) on the drone's states and (nu, N) on the inputs at
        the linearisation point (Zr: the K-POI plan); their linearised plan is kept for `_far_plan`."""
        Z = self._full_plan(Zr)
        hn, D, a, b = self._rows(Z, U)
        f, N = self._far, self.full.N
        hn, D, a, b = hn[f], D[f], a[:, f], b[:, f]  # the far heats' rows only
        H = Z[self.xi][f]  # the far heats at the linearisation point
        h = np.empty((len(f), N + 1))
        h[:, 0] = self._zeta0[self.xi][f]
        for k in range(N):  # the linearised recursion from the measured heats (gaps closed)
            h[:, k + 1] = hn[:, k] + D[:, k] * (h[:, k] - H[:, k])
        lam = np.empty((len(f), N))  # lam[:, k] = d cost / d h_k+1
        lam[:, N - 1] = self._qf2[f] * h[:, N]
        q2 = self._q2[f]
        for k in range(N - 1, 0, -1):
            lam[:, k - 1] = q2 * h[:, k] + D[:, k] * lam[:, k]
        gx = np.einsum("jik,ik->jk", a, lam)
        gu = np.einsum("jik,ik->jk", b, lam)
        self._lin = (Z, U.copy(), hn, D, a, b, h)
        return gx, gu

    def _full_plan(self, Zr: np.ndarray) -> np.ndarray:
        """A full plan from a K-POI one: the drone and rays from Zr, the near heats from Zr, the
        far heats from the current far plan."""
        Z = self._Z.copy()
        nw = self.xi.start
        Z[:nw] = Zr[:nw]
        Z[self.xi.start + self._sel] = Zr[self.xi_r]
        return Z

    def solve(
        self, zeta0: np.ndarray, stage_params: np.ndarray, guess: Guess, rows: np.ndarray | None = None
    ) -> SolveResult:
        """The Backend protocol: the K-POI RTI (cold guesses take `cold_start_iterations` SQP
        steps, warm ones `sqp_iterations`), the far heats' plan along its result."""
        import time

        t0 = time.perf_counter()
        self._zeta0, self._q = zeta0, stage_params
        sel = self._sel = self.select(zeta0, stage_params)
        self._far = np.setdiff1d(np.arange(self.n), sel)
        self._Z = guess.Z.copy()
        self._Z[:, 0] = zeta0
        keep_r = np.r_[np.arange(self.xi.start), self.xi.start + sel]
        Zr, zr0 = guess.Z[keep_r], zeta0[keep_r]
        qr = reduced_params(self.full.model.params, self.reduced.model.params, stage_params, sel)
        n_it = self.cold_start_iterations if guess.cold else self.sqp_iterations
        self.inner.far = self
        res = self.inner.iterate(zr0, qr, Zr, guess.U, n_it, rows)
        if res.Z is not None and res.U is not None:
            res.Z = self._far_plan(res.Z, res.U)
        res.total_s = time.perf_counter() - t0
        self.real_time.record(res.total_s, guess.cold)
        return res

    def _far_plan(self, Zr: np.ndarray, U: np.ndarray) -> np.ndarray:
        """The full plan after the QP: the far heats by the recursion of the last linearisation
        along the new drone plan (what the full QP's rows give them)."""
        Zl, Ul, hn, D, a, b, _ = self._lin
        Z = self._full_plan(Zr)
        f, N = self._far, self.full.N
        # the drone's move drives each far heat: a' dx_k + b' du_k, all stages at once
        drive = np.einsum("jik,jk->ik", a, Z[:12, :N] - Zl[:12, :N]) + np.einsum("jik,jk->ik", b, U - Ul)
        h = np.empty((len(f), N + 1))
        h[:, 0] = self._zeta0[self.xi][f]
        H = Zl[self.xi][f]
        for k in range(N):
            h[:, k + 1] = hn[:, k] + D[:, k] * (h[:, k] - H[:, k]) + drive[:, k]
        Z[self.xi.start + f] = h
        return Z


__all__ = ["HeatReducedRTI", "reduced_params"]
