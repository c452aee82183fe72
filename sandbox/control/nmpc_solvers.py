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

    x_k = zeta_k (nz),   u_k = [u_k (4), s_{k+1} (n_soft)]  for k = 0..N-1
    rows of stage k:     A_k x_k + B_k u_k - x_{k+1} = -c_k                     (dynamics)
                         lo <= sel(A_k x_k + B_k u_k + c_k) + s_{k+1}            (soft, lower)
                         sel(A_k x_k + B_k u_k + c_k) - s_{k+1} <= hi            (soft, upper)

The slack of node k+1 rides with the input of stage k and its soft rows are written through the
linearised dynamics, so every row involves one stage only (CasADi's HPIPM interface has no
input at the last node). x_0 is fixed by its bounds (lbx = ubx = zeta_0).

Compiled stage functions: `compiled_function` writes a function's C code, compiles it with the
system C compiler into a cache folder (default ~/.cache/recon, or $RECON_CACHE_DIR) keyed by a
hash of the code, and loads it; only stage-sized functions are compiled, never the whole NLP.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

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
    return ca.external(fn.name(), str(lib)), cached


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
    n_q: int  # length of the stage parameter vector q
    soft_idx: np.ndarray  # zeta index of each soft bound
    soft_lo: np.ndarray  # its lower bound (-inf: none)
    soft_hi: np.ndarray  # its upper bound (+inf: none)
    soft_rho: np.ndarray  # its exact-penalty weight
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


class RTISolver:
    """SQP real-time iteration on the stage QP of a StageOCP (see the module docstring).

    solve(zeta0, q, Z, U, S, iterations) -> (ok, status, Z, U, S, qp_iterations), where Z
    (nz, N+1), U (nu, N), S (n_soft, N) are the linearisation point in and the plan out.
    Never raises for a failed QP: ok is False and status says why.
    """

    def __init__(self, ocp: StageOCP, qp_solver: str = "hpipm", compile_stage: bool = True,
                 cache: str | os.PathLike | None = None, qp_tol: float = 1e-6, qp_iter_max: int = 50):
        if qp_solver not in QP_SOLVERS:
            raise ValueError(f"qp_solver must be one of {', '.join(QP_SOLVERS)}, got {qp_solver!r}")
        self.ocp, self.qp_solver = ocp, qp_solver
        nz, nu, N = ocp.nz, ocp.nu, ocp.N
        self.n_soft = ns = len(ocp.soft_idx)
        has_lo, has_hi = np.flatnonzero(np.isfinite(ocp.soft_lo)), np.flatnonzero(np.isfinite(ocp.soft_hi))
        self._has_lo, self._has_hi = has_lo, has_hi
        n_sr = len(has_lo) + len(has_hi)  # soft rows per stage
        nuk = nu + ns  # QP input of a stage: u_k and s_{k+1}

        # ---------------------------------------------------------------- linearisation ------
        zs, us, qs = ca.SX.sym("z", nz), ca.SX.sym("u", nu), ca.SX.sym("q", ocp.n_q)
        zn = ocp.F(zs, us, qs)
        A, B = ca.jacobian(zn, zs), ca.jacobian(zn, us)
        lin = ca.Function("nmpc_stage_lin", [zs, us, qs], [zn - A @ zs - B @ us, ca.densify(A), ca.densify(B)])
        lin_all = lin.map(N, "serial")

        # ---------------------------------------------------------------- stage layout -------
        # position of each entry of Z, U, S in the stage-ordered QP vector v
        stage = nz + nuk
        self.nv = nv = N * stage + nz
        self.zpos = np.array([[k * stage + i for k in range(N + 1)] for i in range(nz)])
        self.upos = np.array([[k * stage + nz + i for k in range(N)] for i in range(nu)])
        # S[:, k] is the slack of node k+1 (as NMPC's S), carried by stage k
        self.spos = np.array([[k * stage + nz + nu + j for k in range(N)] for j in range(ns)])
        rows_k = nz + n_sr
        self.na = na = N * rows_k

        # ---------------------------------------------------------------- constraint matrix --
        # ids into src = [vec(A_all), vec(B_all), +1, -1]: the nonzeros of the QP's A matrix
        nA, nB = nz * nz * N, nz * nu * N
        ONE, MONE = nA + nB, nA + nB + 1
        ids = np.full((na, nv), -1, dtype=np.int64)
        a_id = np.arange(nA).reshape((nz, nz * N), order="F")
        b_id = nA + np.arange(nB).reshape((nz, nu * N), order="F")
        sel = np.concatenate([ocp.soft_idx[has_lo], ocp.soft_idx[has_hi]])
        for k in range(N):
            r0, cx, cu = k * rows_k, k * stage, k * stage + nz
            ak, bk = a_id[:, k * nz:(k + 1) * nz], b_id[:, k * nu:(k + 1) * nu]
            ids[r0:r0 + nz, cx:cx + nz] = ak
            ids[r0:r0 + nz, cu:cu + nu] = bk
            ids[r0 + np.arange(nz), (k + 1) * stage + np.arange(nz)] = MONE
            rs = r0 + nz
            ids[rs:rs + n_sr, cx:cx + nz] = ak[sel, :]
            ids[rs:rs + n_sr, cu:cu + nu] = bk[sel, :]
            ids[rs + np.arange(len(has_lo)), cu + nu + has_lo] = ONE
            ids[rs + len(has_lo) + np.arange(len(has_hi)), cu + nu + has_hi] = MONE
        cols, rows = np.nonzero((ids >= 0).T)  # the nonzeros in column-major order
        colind = np.searchsorted(cols, np.arange(nv + 1))
        self.A_sp = ca.Sparsity(na, nv, colind.tolist(), rows.tolist())
        self._sel = sel
        self._rows_k, self._n_sr = rows_k, n_sr

        # one function (Z, U, q) -> (c_all, A_qp): the N linearisations and the QP's sparse
        # constraint matrix, compiled (when asked) and cached
        zb, ub = ca.MX.sym("Z", nz, N), ca.MX.sym("U", nu, N)
        qb = ca.MX.sym("q", ocp.n_q)
        c_all, A_all, B_all = lin_all(zb, ub, qb)
        src = ca.vertcat(ca.vec(A_all), ca.vec(B_all), 1.0, -1.0)
        a_qp = ca.MX(self.A_sp, src[ids[rows, cols].tolist()])
        fn = ca.Function("nmpc_rti_qp", [zb, ub, qb], [c_all, a_qp], ["Z", "U", "q"], ["c", "A_qp"])
        self.compiled, self.compile_cached = False, False
        if compile_stage:
            fn, self.compile_cached = compiled_function(fn, cache)
            self.compiled = True
        self.lin = fn

        # ---------------------------------------------------------------- cost ---------------
        w, sc = ocp.stage_factor, ocp.scale
        hv, gv = np.zeros(nv), np.zeros(nv)
        for k in range(N + 1):
            hv[self.zpos[:, k]] = 2 * sc * (w * ocp.q if k < N else ocp.qf)
        for k in range(N):
            hv[self.upos[:, k]] = 2 * sc * w * ocp.r
            gv[self.upos[:, k]] = -2 * sc * w * ocp.r * ocp.u_ref
            gv[self.spos[:, k]] = sc * w * ocp.soft_rho
            hv[self.spos[:, k]] = 1e-9  # keeps the slack block regular; the penalty stays exact
        self.H = ca.DM(ca.Sparsity.diag(nv), hv)
        self.g = gv

        # ---------------------------------------------------------------- bounds -------------
        lbx, ubx = np.full(nv, -np.inf), np.full(nv, np.inf)
        for k in range(1, N + 1):
            lbx[self.zpos[:, k]], ubx[self.zpos[:, k]] = ocp.z_lo, ocp.z_hi
        for k in range(N):
            lbx[self.upos[:, k]], ubx[self.upos[:, k]] = ocp.u_lo, ocp.u_hi
            lbx[self.spos[:, k]] = 0.0
        self._lbx, self._ubx = lbx, ubx
        lo_rows = np.concatenate([ocp.soft_lo[has_lo], np.full(len(has_hi), -np.inf)])
        hi_rows = np.concatenate([np.full(len(has_lo), np.inf), ocp.soft_hi[has_hi]])
        self._lo_rows, self._hi_rows = lo_rows, hi_rows

        # ---------------------------------------------------------------- QP solver ----------
        opts: dict = {"print_time": False, "error_on_fail": False}
        if qp_solver == "hpipm":
            opts.update({"N": N, "nx": [nz] * (N + 1), "nu": [nuk] * N + [0], "ng": [n_sr] * N + [0],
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
    def pack(self, Z: np.ndarray, U: np.ndarray, S: np.ndarray) -> np.ndarray:
        v = np.zeros(self.nv)
        v[self.zpos], v[self.upos], v[self.spos] = Z, U, S
        return v

    def unpack(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return v[self.zpos], v[self.upos], v[self.spos]

    def qp_data(self, zeta0: np.ndarray, q: np.ndarray, Z: np.ndarray, U: np.ndarray) -> dict:
        """The stage QP linearised at (Z, U): the arguments of the conic solver."""
        N, nz = self.ocp.N, self.ocp.nz
        c, a = self.lin(Z[:, :N], U, q)
        c = np.asarray(c)
        cs = c[self._sel, :]  # (n_sr, N): the soft rows' constant part
        lba = np.empty((self._rows_k, N))
        uba = np.empty((self._rows_k, N))
        lba[:nz], uba[:nz] = -c, -c
        lba[nz:] = self._lo_rows[:, None] - cs
        uba[nz:] = self._hi_rows[:, None] - cs
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        lbx[self.zpos[:, 0]] = zeta0
        ubx[self.zpos[:, 0]] = zeta0
        return {"h": self.H, "g": self.g, "a": a, "lba": lba.ravel("F"), "uba": uba.ravel("F"),
                "lbx": lbx, "ubx": ubx}

    def solve(self, zeta0: np.ndarray, q: np.ndarray, Z: np.ndarray, U: np.ndarray, S: np.ndarray,
              iterations: int = 1):
        Z, U, S = Z.copy(), U.copy(), S.copy()
        Z[:, 0] = zeta0
        qp_iters = 0
        for _ in range(max(1, int(iterations))):
            data = self.qp_data(zeta0, q, Z, U)
            sol = self.qp(x0=self.pack(Z, U, S), **data)
            stats = self.qp.stats()
            qp_iters += int(stats.get("iter_count", 0) or 0)
            v = np.asarray(sol["x"]).ravel()
            if not stats.get("success", False) or not np.all(np.isfinite(v)):
                status = stats.get("return_status", stats.get("unified_return_status", "unknown"))
                return False, f"{self.qp_solver} failed: {status}", Z, U, S, qp_iters
            Z, U, S = self.unpack(v)
        return True, "Solve_Succeeded", Z, U, S, qp_iters


__all__ = ["RTISolver", "StageOCP", "QP_SOLVERS", "compiled_function", "cache_dir", "compiler_available"]
