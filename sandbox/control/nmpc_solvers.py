"""Structure-exploiting solvers for the NMPC's OCP: real-time iteration (SQP-RTI) on a stage QP.

The OCP is the one of sandbox/control/nmpc.py (the same stage function F, cost, soft and hard
bounds); only the way it is solved differs. Each control period:

    1. linearise   (c_k, A_k, B_k) = F(zbar_k, ubar_k) linearised at the shifted previous plan,
                   all N stages in one call of a (compiled, cached) CasADi function F_lin.map(N);
    2. QP          the OCP with x_{k+1} = A_k x_k + B_k u_k + c_k and its exact quadratic cost
                   (Gauss-Newton is exact for (3), whose only non-quadratic part, rho . s, is
                   linear), solved by HPIPM's Riccati interior point (or OSQP/qrqp for
                   comparison, on the same QP);
    3. full step   the QP's solution is the new plan (`iterations` SQP steps; RTI = 1).

Stage-wise layout of the QP (what HPIPM needs: variables [x_0, u_0, x_1, u_1, ..., x_N]):

    x_k = zeta_k without d (nx = nz - N_d),   u_k = [u_k (4), s_{k+1} (one per slack group)]
    rows of stage k:     A_k x_k + B_k u_k - x_{k+1} = -c_k                     (dynamics)
                         lo - m0 <= M(A_k x_k + B_k u_k + c_k) + s_{k+1}         (soft, lower)
                         M(A_k x_k + B_k u_k + c_k) - s_{k+1} <= hi - m0         (soft, upper)

The slack of node k+1 rides with the input of stage k and its soft rows are written through the
linearised dynamics, so every row involves one stage only (CasADi's HPIPM interface has no
input at the last node and no soft constraints). x_0 is fixed by its bounds (lbx = ubx = zeta_0).
M x + m0 is each soft row's quantity: a state (M a unit row), or, for the ray distances d
eliminated from the state (exact with the rays' heading frozen: RK4 integrates d and the position
with the same velocities, and d drives nothing), d_i = d_i0 - [cos, sin](alpha_i + psi_0) . (p - p_0).
Soft bounds share one slack per group (StageOCP.soft_group): the same OCP while no soft bound is
broken, and HPIPM's cost per iteration grows like (nx + nu)^2 nx per stage (docs/speed.md).

Compiled stage functions: `compiled_function` writes a function's C code, compiles it with the
system C compiler into a cache folder (default ~/.cache/recon, or $RECON_CACHE_DIR) keyed by a
hash of the code, and loads it; only stage-sized functions are compiled, never the whole NLP.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from sandbox.model.distance import distances_moved

#: QP solvers of the stage QP: CasADi conic plugins. Only HPIPM uses the stage structure.
QP_SOLVERS = ("hpipm", "osqp", "qrqp")


# ================================================================================================
# Compiled functions, cached on disk
# ================================================================================================
def cache_dir(path: str | os.PathLike | None = None) -> Path:
    """The folder of compiled functions: `path`, else $RECON_CACHE_DIR, else ~/.cache/recon."""
    if path is None:
        path = os.environ.get("RECON_CACHE_DIR") or Path.home() / ".cache" / "recon"
    return Path(path)


def compiler_available() -> bool:
    return shutil.which(os.environ.get("CC", "gcc")) is not None


def compiled_function(fn: ca.Function, folder: str | os.PathLike | None = None,
                      flags: tuple[str, ...] = ("-O2",)) -> tuple[ca.Function, bool]:
    """`fn` compiled to a shared library (cached by a hash of its C code); (function, was_cached).

    Raises RuntimeError saying what failed if the compiler does; callers fall back to `fn`.
    """
    lib, cached = compiled_library(fn, folder, flags)
    return ca.external(fn.name(), str(lib)), cached


def compiled_library(fn: ca.Function, folder: str | os.PathLike | None = None,
                     flags: tuple[str, ...] = ("-O2",)) -> tuple[Path, bool]:
    """The shared library `compiled_function` loads: (path, was_cached); the same errors."""
    folder = cache_dir(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cc = os.environ.get("CC", "gcc")
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
        cg.add(fn)
        src_path = Path(cg.generate(tmp + os.sep))
        source = src_path.read_bytes()
        key = hashlib.sha256(source + " ".join((cc, *flags)).encode()).hexdigest()[:16]
        lib = folder / f"{fn.name()}_{key}.so"
        cached = lib.exists()
        if not cached:
            part = folder / f".{lib.name}.{os.getpid()}.part"
            cmd = [cc, *flags, "-fPIC", "-shared", str(src_path), "-o", str(part), "-lm"]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"compiling {fn.name()} failed ({' '.join(cmd)}): {proc.stderr.strip()[:300]}")
            part.replace(lib)  # atomic: a parallel process sees the whole library or none
    return lib, cached


# ================================================================================================
# The stage QP and its real-time iteration
# ================================================================================================
@dataclass
class StageOCP:
    """The OCP's data the stage QP needs (all from NMPC._build; cost weights in paper units)."""

    F: ca.Function  # (zeta, u, q) -> zeta_next: the RK4 stage function
    nz: int
    nu: int
    N: int
    n_q: int  # length of the stage parameter vector q; q[-1] is the rays' frozen heading psi_ray
    soft_idx: np.ndarray  # zeta index of each soft bound
    soft_lo: np.ndarray  # its lower bound (-inf: none)
    soft_hi: np.ndarray  # its upper bound (+inf: none)
    soft_rho: np.ndarray  # its exact-penalty weight
    soft_group: np.ndarray  # the QP slack each soft bound shares (see RTISolver)
    z_lo: np.ndarray  # hard state bounds at nodes 1..N (nz,), +-inf where none
    z_hi: np.ndarray
    u_lo: np.ndarray
    u_hi: np.ndarray
    q: np.ndarray  # diag Q, Q_f, R (paper units) and u_ref
    qf: np.ndarray
    r: np.ndarray
    u_ref: np.ndarray
    stage_factor: float  # w = dt / Ts
    scale: float  # the objective's divisor (NMPCSettings.objective_scale)
    # rays with a frozen heading: d_i = d_i0 - [cos, sin](alpha_i + psi_ray) . (p - p_0) exactly
    # (RK4 integrates d and the position with the same velocities), so d leaves the QP's state
    d_index: np.ndarray | None = None  # zeta indices of d to eliminate (None: keep d as states)
    ray_angles: np.ndarray | None = None
    x_index: int = 0  # zeta indices of the planar position x, y
    y_index: int = 1


class RTISolver:
    """SQP real-time iteration on the stage QP of a StageOCP (see the module docstring).

    QP state x_k = zeta_k without the eliminated d; QP input u_k = [u_k, s_{k+1}] with one slack
    per group of soft bounds (StageOCP.soft_group): the penalty rho . s then charges a group's
    largest violation instead of the sum, which is the same OCP whenever no soft bound is broken
    (exact penalty) and keeps HPIPM's Riccati blocks small (docs/speed.md).

    solve(zeta0, q, Z, U, iterations) -> (ok, status, Z, U, qp_iterations), where Z (nz, N+1)
    and U (nu, N) are the linearisation point in and the plan out (d rebuilt from the position).
    Never raises for a failed QP: ok is False and status says why.
    """

    def __init__(self, ocp: StageOCP, qp_solver: str = "hpipm", compile_stage: bool = True,
                 cache: str | os.PathLike | None = None, qp_tol: float = 1e-6, qp_iter_max: int = 50,
                 qp_inf: float = 1e8):
        if qp_solver not in QP_SOLVERS:
            raise ValueError(f"qp_solver must be one of {', '.join(QP_SOLVERS)}, got {qp_solver!r}")
        self.ocp, self.qp_solver = ocp, qp_solver
        nz, nu, N = ocp.nz, ocp.nu, ocp.N
        elim = np.array([], dtype=int) if ocp.d_index is None else np.asarray(ocp.d_index, dtype=int)
        self.elim = elim
        self.keep = keep = np.array([i for i in range(nz) if i not in set(elim.tolist())], dtype=int)
        nx = len(keep)
        self.nx = nx
        groups = np.unique(ocp.soft_group)
        self.ns = ns = len(groups)
        nuk = nu + ns  # QP input of a stage: u_k and the group slacks of node k+1

        # ---------------------------------------------------------------- soft rows ----------
        # one row per finite side of each soft bound: e_j(zeta_{k+1}) + s_g >= lo (lower rows) or
        # e_j(zeta_{k+1}) - s_g <= hi (upper rows), e_j = M_j x_{k+1} + m0_j (see row_map)
        rows = []  # (soft bound j, +1 lower / -1 upper)
        for side in (+1, -1):
            bound = ocp.soft_lo if side > 0 else ocp.soft_hi
            rows += [(j, side) for j in range(len(ocp.soft_idx)) if np.isfinite(bound[j])]
        self._row_bound = np.array([j for j, _ in rows], dtype=int)
        self._row_side = np.array([sd for _, sd in rows])
        self._row_group = np.searchsorted(groups, ocp.soft_group[self._row_bound])
        self._lo_rows = np.where(self._row_side > 0, ocp.soft_lo[self._row_bound], -np.inf)
        self._hi_rows = np.where(self._row_side < 0, ocp.soft_hi[self._row_bound], np.inf)
        self.n_sr = n_sr = len(rows)
        self._kpos = {int(i): p for p, i in enumerate(keep)}  # zeta index -> QP state index
        if len(elim):
            self._ray_of = {int(i): r for r, i in enumerate(elim)}

        # ---------------------------------------------------------------- linearisation ------
        zs, us, qs = ca.SX.sym("z", nz), ca.SX.sym("u", nu), ca.SX.sym("q", ocp.n_q)
        zn = ocp.F(zs, us, qs)[keep.tolist()]
        A = ca.jacobian(zn, zs)[:, keep.tolist()]  # d does not drive iota or xi: exact
        B = ca.jacobian(zn, us)
        lin = ca.Function("nmpc_stage_lin", [zs, us, qs],
                          [zn - A @ zs[keep.tolist()] - B @ us, ca.densify(A), ca.densify(B)])
        lin_all = lin.map(N, "serial")

        # ---------------------------------------------------------------- stage layout -------
        stage = nx + nuk
        self.nv = nv = N * stage + nx
        self.xpos = np.array([[k * stage + i for k in range(N + 1)] for i in range(nx)])
        self.upos = np.array([[k * stage + nx + i for k in range(N)] for i in range(nu)])
        self.spos = np.array([[k * stage + nx + nu + g for k in range(N)] for g in range(ns)])
        rows_k = nx + n_sr
        self.na = na = N * rows_k

        # ---------------------------------------------------------------- constraint matrix --
        # ids into src = [vec A_all, vec B_all, vec M A_all, vec M B_all, +1, -1]: A_qp's nonzeros
        sizes = [nx * nx * N, nx * nu * N, n_sr * nx * N, n_sr * nu * N]
        offs = np.concatenate([[0], np.cumsum(sizes)])
        ONE, MONE = offs[-1], offs[-1] + 1
        a_id = offs[0] + np.arange(sizes[0]).reshape((nx, nx * N), order="F")
        b_id = offs[1] + np.arange(sizes[1]).reshape((nx, nu * N), order="F")
        ma_id = offs[2] + np.arange(sizes[2]).reshape((n_sr, nx * N), order="F")
        mb_id = offs[3] + np.arange(sizes[3]).reshape((n_sr, nu * N), order="F")
        ids = np.full((na, nv), -1, dtype=np.int64)
        for k in range(N):
            r0, cx, cu = k * rows_k, k * stage, k * stage + nx
            ids[r0:r0 + nx, cx:cx + nx] = a_id[:, k * nx:(k + 1) * nx]
            ids[r0:r0 + nx, cu:cu + nu] = b_id[:, k * nu:(k + 1) * nu]
            ids[r0 + np.arange(nx), (k + 1) * stage + np.arange(nx)] = MONE
            rs = r0 + nx
            ids[rs:rs + n_sr, cx:cx + nx] = ma_id[:, k * nx:(k + 1) * nx]
            ids[rs:rs + n_sr, cu:cu + nu] = mb_id[:, k * nu:(k + 1) * nu]
            ids[rs + np.arange(n_sr), cu + nu + self._row_group] = np.where(self._row_side > 0, ONE, MONE)
        cols, rws = np.nonzero((ids >= 0).T)  # the nonzeros in column-major order
        colind = np.searchsorted(cols, np.arange(nv + 1))
        self.A_sp = ca.Sparsity(na, nv, colind.tolist(), rws.tolist())
        self._rows_k = rows_k

        # one function (Z, U, q, M) -> (c_all, M c_all, A_qp): the N linearisations and the QP's
        # sparse constraint matrix, compiled (when asked) and cached
        zb, ub = ca.MX.sym("Z", nz, N), ca.MX.sym("U", nu, N)
        qb, mb = ca.MX.sym("q", ocp.n_q), ca.MX.sym("M", n_sr, nx)
        c_all, A_all, B_all = lin_all(zb, ub, qb)
        src = ca.vertcat(ca.vec(A_all), ca.vec(B_all), ca.vec(mb @ A_all), ca.vec(mb @ B_all), 1.0, -1.0)
        a_qp = ca.MX(self.A_sp, src[ids[rws, cols].tolist()])
        fn = ca.Function("nmpc_rti_qp", [zb, ub, qb, mb], [c_all, mb @ c_all, a_qp],
                         ["Z", "U", "q", "M"], ["c", "Mc", "A_qp"])
        self.compiled, self.compile_cached = False, False
        if compile_stage:
            fn, self.compile_cached = compiled_function(fn, cache)
            self.compiled = True
        self.lin = fn

        # ---------------------------------------------------------------- cost ---------------
        w, sc = ocp.stage_factor, ocp.scale
        hv, gv = np.zeros(nv), np.zeros(nv)
        for k in range(N + 1):
            hv[self.xpos[:, k]] = 2 * sc * (w * ocp.q if k < N else ocp.qf)[keep]
        rho_g = np.array([ocp.soft_rho[ocp.soft_group == g].max() for g in groups])
        for k in range(N):
            hv[self.upos[:, k]] = 2 * sc * w * ocp.r
            gv[self.upos[:, k]] = -2 * sc * w * ocp.r * ocp.u_ref
            gv[self.spos[:, k]] = sc * w * rho_g
            hv[self.spos[:, k]] = 1e-9  # keeps the slack block regular; the penalty stays exact
        self.H = ca.DM(ca.Sparsity.diag(nv), hv)
        self.g = gv

        # ---------------------------------------------------------------- bounds -------------
        lbx, ubx = np.full(nv, -np.inf), np.full(nv, np.inf)
        for k in range(1, N + 1):
            lbx[self.xpos[:, k]], ubx[self.xpos[:, k]] = ocp.z_lo[keep], ocp.z_hi[keep]
        for k in range(N):
            lbx[self.upos[:, k]], ubx[self.upos[:, k]] = ocp.u_lo, ocp.u_hi
            lbx[self.spos[:, k]] = 0.0
        self._lbx, self._ubx = lbx, ubx

        # ---------------------------------------------------------------- QP solver ----------
        opts: dict = {"print_time": False, "error_on_fail": False}
        if qp_solver == "hpipm":
            opts.update({"N": N, "nx": [nx] * (N + 1), "nu": [nuk] * N + [0], "ng": [n_sr] * N + [0],
                         "inf": float(qp_inf),
                         # speed_abs with the shifted plan as the primal guess: 6-8 iterations
                         # where "speed" without a guess takes 25 (docs/speed.md)
                         "hpipm": {"mode": "speed_abs", "warm_start": 1, "iter_max": int(qp_iter_max),
                                   "res_g_max": qp_tol, "res_b_max": qp_tol, "res_d_max": qp_tol,
                                   "res_m_max": qp_tol}})
        elif qp_solver == "osqp":
            opts.update({"osqp": {"verbose": False, "eps_abs": qp_tol, "eps_rel": qp_tol, "max_iter": 20000,
                                  "polish": True}, "warm_start_primal": True})
        else:  # qrqp
            opts.update({"print_iter": False, "print_header": False, "print_info": False,
                         "max_iter": int(qp_iter_max) * 20})
        self.qp = ca.conic("nmpc_stage_qp", qp_solver, {"h": self.H.sparsity(), "a": self.A_sp}, opts)

    # -------------------------------------------------------------------------------------------
    def row_map(self, zeta0: np.ndarray, psi_ray: float) -> tuple[np.ndarray, np.ndarray]:
        """(M, m0): each soft row's zeta expression as M x + m0 in the QP state x."""
        ocp = self.ocp
        M, m0 = np.zeros((self.n_sr, self.nx)), np.zeros(self.n_sr)
        for r, j in enumerate(self._row_bound):
            i = int(ocp.soft_idx[j])
            if i in self._kpos:
                M[r, self._kpos[i]] = 1.0
            else:  # an eliminated ray distance: d0 - [cos h, sin h] . (p - p0)
                h = ocp.ray_angles[self._ray_of[i]] + psi_ray
                ch, sh = math.cos(h), math.sin(h)
                M[r, self._kpos[ocp.x_index]], M[r, self._kpos[ocp.y_index]] = -ch, -sh
                m0[r] = zeta0[i] + ch * zeta0[ocp.x_index] + sh * zeta0[ocp.y_index]
        return M, m0

    def distances(self, zeta0: np.ndarray, psi_ray: float, Z: np.ndarray) -> np.ndarray:
        """The eliminated d over the plan, from its position (exact for frozen rays)."""
        ocp = self.ocp
        return distances_moved(zeta0[self.elim], Z[ocp.x_index] - zeta0[ocp.x_index],
                               Z[ocp.y_index] - zeta0[ocp.y_index], psi_ray, ocp.ray_angles)

    def qp_data(self, zeta0: np.ndarray, q: np.ndarray, Z: np.ndarray, U: np.ndarray) -> dict:
        """The stage QP linearised at (Z, U): the arguments of the conic solver."""
        N, nx = self.ocp.N, self.nx
        M, m0 = self.row_map(zeta0, float(q[-1]))
        c, Mc, a = self.lin(Z[:, :N], U, q, M)
        c, Mc = np.asarray(c), np.asarray(Mc)
        lba, uba = np.empty((self._rows_k, N)), np.empty((self._rows_k, N))
        lba[:nx], uba[:nx] = -c, -c
        lba[nx:] = (self._lo_rows - m0)[:, None] - Mc
        uba[nx:] = (self._hi_rows - m0)[:, None] - Mc
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        lbx[self.xpos[:, 0]] = zeta0[self.keep]
        ubx[self.xpos[:, 0]] = zeta0[self.keep]
        return {"h": self.H, "g": self.g, "a": a, "lba": lba.ravel("F"), "uba": uba.ravel("F"),
                "lbx": lbx, "ubx": ubx, "M": M, "m0": m0}

    def guess(self, Z: np.ndarray, U: np.ndarray, M: np.ndarray, m0: np.ndarray) -> np.ndarray:
        """The QP vector of a plan, with each group slack at its largest violation."""
        v = np.zeros(self.nv)
        X = Z[self.keep]
        v[self.xpos], v[self.upos] = X, U
        e = M @ X[:, 1:] + m0[:, None]  # soft rows at nodes 1..N
        viol = np.maximum(0.0, np.where(self._row_side[:, None] > 0, self._lo_rows[:, None] - e,
                                        e - self._hi_rows[:, None]))
        for g in range(self.ns):
            v[self.spos[g]] = viol[self._row_group == g].max(axis=0, initial=0.0)
        return v

    def solve(self, zeta0: np.ndarray, q: np.ndarray, Z: np.ndarray, U: np.ndarray, iterations: int = 1):
        Z, U = Z.copy(), U.copy()
        Z[:, 0] = zeta0
        qp_iters = 0
        for _ in range(max(1, int(iterations))):
            data = self.qp_data(zeta0, q, Z, U)
            M, m0 = data.pop("M"), data.pop("m0")
            sol = self.qp(x0=self.guess(Z, U, M, m0), **data)
            stats = self.qp.stats()
            qp_iters += int(stats.get("iter_count", 0) or 0)
            v = np.asarray(sol["x"]).ravel()
            if not stats.get("success", False) or not np.all(np.isfinite(v)):
                status = stats.get("return_status", stats.get("unified_return_status", "unknown"))
                return False, f"{self.qp_solver} failed: {status}", Z, U, qp_iters
            Z = np.zeros_like(Z)
            Z[self.keep] = v[self.xpos]
            if len(self.elim):
                Z[self.elim] = self.distances(zeta0, float(q[-1]), Z)
            U = v[self.upos]
        return True, "Solve_Succeeded", Z, U, qp_iters


__all__ = ["RTISolver", "StageOCP", "QP_SOLVERS", "compiled_function", "cache_dir", "compiler_available"]
