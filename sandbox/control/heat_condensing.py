"""Fewer heat states in the real-time iteration's QP: K heats (those near their bound, then the
nearest) stay QP states, every other heat enters the QP as an affine cost on the drone (issue 16,
"Many POIs"; docs/speed.md "Many POIs").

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

- K POIs (`qp_heats`; where the cooling well acts the curvature is large, and near its bound a
  heat's soft bound can be active) keep their heat as a QP state with its cost and bounds: the
  RTI of the OCP with K POIs (`nmpc_ocp` on K POIs; which POIs fill the K slots is chosen per
  solve, below, through the stage parameters q);
- every other heat adds its exact gradient to the QP's linear cost (HPIPM's q_k, r_k) and loses
  its curvature (its soft bounds enter by their penalty's gradient where the plan breaks them),
  and its plan is the linearised recursion along the QP's new drone plan, as the full QP's rows
  would give.

With K >= n_POI this is the full RTI (the same QP). It is an approximation otherwise, measured in
docs/speed.md ("Many POIs").

Which POIs fill the K slots (`HeatReducedRTI.select`, every solve). The curvature a far heat
loses is 2 s w q_i (its sensitivity to the drone's path)^2. That sensitivity is large only where
the cooling well (7) can act: the well pulls a heat by |d h_dec / d l| ~ (K_dec + xi) l /
sigma^2 exp(-l^2 / 2 sigma^2), the heating (6) by at most max_l |d h_inc / d l| ~ K_inc / l_max,
which is an order of magnitude smaller and smooth. So a POI is *in reach* when the drone can bring
it within the widest well's radius during the horizon: planar distance <= (planar speed bound) x
(horizon) + `well_radius_m` (where the well's pull, at any heat up to the bound, falls below the
heating's largest). A far heat whose plan comes within one control period's largest rise of its
upper bound is *promoted*: its soft bound may be active in this QP. Promoted POIs take the slots
first, then the others by distance; the slots the rule leaves free take the next nearest POIs
(more of the QP exact, at no cost). When the rule asks for more POIs than there are slots, the
solve still runs (the nearest in-reach POIs beyond the slots lose their curvature) and a
`RealTimeWarning` says so once. A far heat whose plan breaks a soft bound adds that bound's exact
penalty gradient (rho per unit of violation) to its adjoint, so no broken bound is ignored.

`NMPCSettings.qp_heats = "auto"` (the default) keeps the full QP while the POIs fit in
`AUTO_QP_HEATS` slots (every world with at most that many POIs flies the full QP, byte for byte)
and takes that many slots beyond; an integer K >= 1 fixes the slots; 0 keeps every heat.
"""

from __future__ import annotations

import os
import tempfile
import threading
import warnings
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from sandbox.control.hpipm_solver import CFunction, DirectRTISolver
from sandbox.control.nmpc_solvers import compiled_source, native_flags
from sandbox.control.solve import Guess, RealTimeMonitor, RealTimeWarning, SolveResult
from sandbox.model import heat as heat_law
from sandbox.model.layout import S, StageParamLayout
from sandbox.model.ocp import OCP
from sandbox.params import HeatParams

#: qp_heats = "auto": the most heats the QP holds, the real-time cap. The QP's Riccati recursion
#: costs about (12 + K)^3 a stage, so K is chosen by the measured step times at 50 and 100 POIs
#: against issue 16's budgets (docs/speed.md, "Many POIs": K = 10 meets them, K = 20 does not).
#: Worlds with at most this many POIs (the five paper scenarios have 5) keep the full QP.
AUTO_QP_HEATS = 10


def auto_qp_heats(n_poi: int) -> int:
    """The QP's heat slots that qp_heats = "auto" gives a world of n_poi POIs: n_poi (the full QP)
    while they fit in AUTO_QP_HEATS, else AUTO_QP_HEATS."""
    return min(int(n_poi), AUTO_QP_HEATS)


def _grid_l_m(l_max_m: np.ndarray, sigma_max_m: float) -> np.ndarray:
    """Distances (m) on which the radii below are found: 0 to past both laws' features, 2 cm apart."""
    top = max(float(np.max(l_max_m)) * 2.0, 8.0 * sigma_max_m)
    return np.linspace(0.0, top, int(top / 0.02) + 1)


def well_radius_m(
    k_inc: np.ndarray, k_dec: np.ndarray, k_sigma: np.ndarray, l_max_m: np.ndarray, heat: HeatParams, xi_hi: float
) -> np.ndarray:
    """Per POI, the distance (m) beyond which the cooling well's pull on the heat, |d h_dec / d l|
    at any heat in [0, xi_hi], is below the heating's largest pull max_l |d h_inc / d l|: beyond
    it the heat's sensitivity to the drone is the small, smooth heating term's (module docstring).
    From the model's own law (sandbox/model/heat.py), differentiated on a 2 cm grid."""
    k_inc, k_dec, k_sigma, l_max_m = (np.asarray(v, float).reshape(-1, 1, 1) for v in (k_inc, k_dec, k_sigma, l_max_m))
    ls = _grid_l_m(l_max_m, heat.sigma_max_m)
    xis = np.linspace(0.0, xi_hi, 21).reshape(1, -1, 1)
    dl = ls[1] - ls[0]
    inc = np.abs(np.gradient(heat_law.h_inc(ls[None, None, :], k_inc, l_max_m), dl, axis=-1)).max(axis=(1, 2))
    well = np.abs(np.gradient(heat_law.h_dec(ls[None, None, :], xis, k_dec, k_sigma, heat), dl, axis=-1)).max(axis=1)
    over = well >= inc[:, None]  # (n, len(ls)): where the well's pull is the larger
    last = np.where(over.any(axis=1), len(ls) - 1 - np.argmax(over[:, ::-1], axis=1), 0)
    return ls[last]


def heating_rise_per_s(k_inc: np.ndarray, l_max_m: np.ndarray, heat: HeatParams) -> np.ndarray:
    """Per POI, the fastest a heat can rise, 1/s: rate factor x max_l h_inc (the well only cools)."""
    k_inc, l_max_m = (np.asarray(v, float).reshape(-1, 1) for v in (k_inc, l_max_m))
    ls = _grid_l_m(l_max_m, heat.sigma_max_m)[None, :]
    return heat.rate_factor * heat_law.h_inc(ls, k_inc, l_max_m).max(axis=1)


@dataclass
class Selection:
    """One solve's choice of the QP's POIs (`HeatReducedRTI.select`).

    Attributes
    ----------
    sel : ndarray of int
        The POIs in the QP's slots, in POI order.
    in_reach : ndarray of bool (n,)
        POIs the drone can bring within its widest cooling well during the horizon.
    promoted : ndarray of bool (n,)
        POIs whose planned heat comes within one period's largest rise of its upper bound.
    reach_m : float
        The reach used, m (planar speed bound x horizon + the widest well radius); inf without
        the heat parameters (every POI in reach).
    """

    sel: np.ndarray
    in_reach: np.ndarray
    promoted: np.ndarray
    reach_m: float

    @property
    def needed(self) -> int:
        """How many POIs the rule asks to keep in the QP (in reach or promoted)."""
        return int(np.count_nonzero(self.in_reach | self.promoted))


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


class _CompileJob:
    """`fn` compiled into the cache in a thread (its C code generated here, in the caller's
    thread: only gcc runs beside it); `result()` waits and returns (library, was_cached) or
    raises the compiler's error, as `compiled_library` does."""

    def __init__(self, fn: ca.Function, cache) -> None:
        with tempfile.TemporaryDirectory() as tmp:
            cg = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
            cg.add(fn)
            source = Path(cg.generate(tmp + os.sep)).read_bytes()
        self._out: tuple[Path, bool] | None = None
        self._err: BaseException | None = None
        flags = native_flags()

        def run() -> None:
            try:
                self._out = compiled_source(fn.name(), source, cache, flags)
            except BaseException as exc:  # noqa: BLE001 - handed to the caller by result()
                self._err = exc

        self._thread = threading.Thread(target=run, name=f"compile-{fn.name()}", daemon=True)
        self._thread.start()

    def result(self) -> tuple[Path, bool]:
        self._thread.join()
        if self._err is not None:
            raise self._err
        assert self._out is not None
        return self._out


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
    compile_stage, cache, qp_tol, qp_iter_max, eliminate_d, sqp_iterations, cold_start_iterations, tol_comp, embed_x0
        As DirectRTISolver's.
    heat : HeatParams or None
        The heat law's parameters, for the reach and the promotion margin (`select`); None: every
        POI is in reach (the K nearest fill the slots) and none is promoted.
    what : str
        How K was chosen, for the warning (e.g. 'qp_heats = "auto"').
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
        heat: HeatParams | None = None,
        what: str = "",
        embed_x0: bool = False,
    ):
        m, mr = full.model, reduced.model
        if m.xi_index is None or mr.xi_index is None:
            raise ValueError("HeatReducedRTI needs models that name their heats (OCPModel.xi_index)")
        self.full, self.reduced = full, reduced
        self.n, self.K = m.params.n_poi, mr.params.n_poi
        if not 1 <= self.K <= self.n:  # K = n: no far heat, the full RTI through this class (tests)
            raise ValueError(f"HeatReducedRTI: K = {self.K} heats in the QP must lie in 1..{self.n}")
        self.xi, self.xi_r = m.xi_index, mr.xi_index
        # the heat rows' library compiles (gcc, a subprocess) while the K-POI RTI builds its own
        self._rows_fn, self._rows_c = self._heat_rows(), None
        job = _CompileJob(self._rows_fn, cache) if compile_stage else None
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
            embed_x0=embed_x0,
        )
        self.sqp_iterations, self.cold_start_iterations = sqp_iterations, cold_start_iterations
        self.compiled, self.compile_cached = self.inner.compiled, self.inner.compile_cached
        self.compile_flags = self.inner.compile_flags
        if job is not None:
            lib, cached = job.result()
            self._rows_c = CFunction(self._rows_fn, lib)
            self.compile_cached = bool(self.compile_cached and cached)
        c = full.cost
        s, w = c.scale, c.stage_factor
        self._q2 = 2 * s * w * c.q[self.xi]  # d(stage cost)/dh = q2 h
        self._qf2 = 2 * s * c.qf[self.xi]
        # the heats' soft bounds: bound, and the penalty's gradient 2 s w rho per unit of violation
        soft = full.constraints.soft
        on = (soft.index >= self.xi.start) & (soft.index < self.xi.stop)
        pos = soft.index[on] - self.xi.start
        self._xi_lo, self._xi_hi = np.full(self.n, -np.inf), np.full(self.n, np.inf)
        self._rho = np.zeros(self.n)
        self._xi_lo[pos], self._xi_hi[pos], self._rho[pos] = soft.lower[on], soft.upper[on], s * w * soft.weight[on]
        self._speed_m_s = float(np.hypot(self._upper(full, S.VX), self._upper(full, S.VY)))  # planar speed bound
        self.heat, self.what = heat, what or f"qp_heats = {self.K}"
        self._gains_key: bytes | None = None
        self.last: Selection | None = None
        self.capped_warned = False
        self.real_time = RealTimeMonitor(
            m.dt_s, f"HeatReducedRTI on {full.nz} states ({self.n} POIs, {self.K} in the QP), N = {full.N}"
        )

    @staticmethod
    def _upper(ocp: OCP, i: int) -> float:
        """State i's upper bound, hard (z_hi) or soft (the speed bounds are soft by default)."""
        c = ocp.constraints
        soft = c.soft.upper[c.soft.index == i]
        return float(min(c.z_hi[i], *soft)) if len(soft) else float(c.z_hi[i])

    # ---------------------------------------------------------------- construction -----------
    def _heat_rows(self) -> ca.Function:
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
        return ca.Function("heat_rows_all", [zb, ub, qb], [ca.densify(o) for o in outs])

    # ---------------------------------------------------------------- each solve --------------
    def _gains(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per POI, the reach (m) and the promotion margin (one period's largest heat rise) of the
        gains in q; recomputed only when the gains change."""
        lay = self.full.model.params
        gains = [q[lay.block(name)] for name in ("k_inc", "k_dec", "k_sigma", "l_max")]
        key = np.concatenate(gains).tobytes()
        if key != self._gains_key:
            if self.heat is None:
                self._reach, self._margin = np.full(self.n, np.inf), np.full(self.n, -np.inf)
            else:
                xi_hi = float(np.max(self._xi_hi[np.isfinite(self._xi_hi)], initial=1.0))
                horizon_s = self.full.N * self.full.model.dt_s
                k_inc, k_dec, k_sigma, l_max = gains
                well = well_radius_m(k_inc, k_dec, k_sigma, l_max, self.heat, xi_hi)
                self._reach = self._speed_m_s * horizon_s + well
                self._margin = self.full.model.dt_s * heating_rise_per_s(gains[0], gains[3], self.heat)
            self._gains_key = key
        return self._reach, self._margin

    def select(self, zeta0: np.ndarray, q: np.ndarray, plan_xi: np.ndarray | None = None) -> np.ndarray:
        """The K POIs of the QP's slots, in POI order: the promoted ones first (plan_xi (n, N+1),
        the planned heats: a heat within one period's largest rise of its upper bound), then by
        planar distance to the drone (POI positions in q). `self.last` keeps the Selection."""
        lay = self.full.model.params
        xy = q[lay.xy].reshape(-1, 2, order="F")
        dist = np.sqrt(np.sum((xy - zeta0[[S.X, S.Y]]) ** 2, axis=1))
        reach, margin = self._gains(q)
        promoted = np.zeros(self.n, bool)
        if plan_xi is not None:
            promoted = np.max(plan_xi[:, 1:], axis=1) >= self._xi_hi - margin
        order = np.lexsort((dist, ~promoted))
        sel = np.sort(order[: self.K])
        self.last = Selection(sel, dist <= reach, promoted, float(np.min(reach)))
        if self.heat is not None and self.last.needed > self.K and not self.capped_warned:
            self.capped_warned = True
            warnings.warn(
                f"{self.real_time.what}: {self.last.needed} POIs are within reach of the horizon "
                f"({self.last.reach_m:.1f} m) or near their heat bound, the QP holds {self.K} ({self.what}, "
                f"the cap for real time): the other {self.last.needed - self.K} enter by their cost's gradient "
                "without its curvature, an approximation (docs/speed.md, 'Many POIs'; qp_heats = 0 keeps every heat)",
                RealTimeWarning,
                stacklevel=3,
            )
        return sel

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
        # a broken soft bound adds its exact penalty's gradient, rho per unit of violation
        rho, lo, hi = self._rho[f, None], self._xi_lo[f, None], self._xi_hi[f, None]
        pen = rho * ((h[:, 1:] > hi).astype(float) - (h[:, 1:] < lo))  # d penalty / d h_k+1
        lam[:, N - 1] += pen[:, N - 1]
        for k in range(N - 1, 0, -1):
            lam[:, k - 1] = q2 * h[:, k] + pen[:, k - 1] + D[:, k] * lam[:, k]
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
        sel = self._sel = self.select(zeta0, stage_params, None if guess.cold else guess.Z[self.xi])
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


__all__ = [
    "AUTO_QP_HEATS",
    "HeatReducedRTI",
    "Selection",
    "auto_qp_heats",
    "heating_rise_per_s",
    "reduced_params",
    "well_radius_m",
]
