"""Structure-exploiting solvers for the NMPC's OCP: real-time iteration (SQP-RTI) on a stage QP.

The OCP is an `OCP` description (sandbox/model/ocp.py; the NMPC's is built by
sandbox/control/ocp.py): the same stage function F, cost, soft and hard bounds as the IPOPT
backend; only the way it is solved differs. `RTIBase` holds what every RTI backend shares (the
state reduction, the stage linearisation, the rebuilt ray distances, the SQP loop); `RTISolver`
solves the stage QP through CasADi's conic interface, `hpipm_solver.DirectRTISolver` calls HPIPM
directly. Each control period:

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
Soft bounds share one slack per group (SoftBounds.group): the same OCP while no soft bound is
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
import time
from pathlib import Path

import casadi as ca
import numpy as np

from sandbox.control.solve import Guess, RealTimeMonitor, SolveResult, SolveStatus
from sandbox.model.distance import distances_moved
from sandbox.model.ocp import OCP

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


def compiled_function(
    fn: ca.Function, folder: str | os.PathLike | None = None, flags: tuple[str, ...] = ("-O2",)
) -> tuple[ca.Function, bool]:
    """`fn` compiled to a shared library (cached by a hash of its C code); (function, was_cached).

    Raises RuntimeError saying what failed if the compiler does; callers fall back to `fn`.
    """
    lib, cached = compiled_library(fn, folder, flags)
    return ca.external(fn.name(), str(lib)), cached


def compiled_library(
    fn: ca.Function, folder: str | os.PathLike | None = None, flags: tuple[str, ...] = ("-O2",)
) -> tuple[Path, bool]:
    """The shared library `compiled_function` loads: (path, was_cached); the same errors.

    Every entry is verified before it is used: its size and SHA-256 are written beside it
    (`<lib>.sha256`) when it is built, both by write-to-temp-then-rename, and an entry whose
    record is missing or disagrees (a truncated or overwritten file, which would otherwise kill
    the process with SIGBUS when loaded) is rebuilt. The key hashes the C code, the compiler
    command and, when the flags tune for the CPU (-march=native), the CPU (`cpu_signature`).
    """
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
        cg.add(fn)
        src_path = Path(cg.generate(tmp + os.sep))
        return compiled_source(fn.name(), src_path.read_bytes(), folder, flags)


def compiled_source(
    name: str, source: bytes, folder: str | os.PathLike | None = None, flags: tuple[str, ...] = ("-O2",)
) -> tuple[Path, bool]:
    """C `source` compiled to a verified shared library in the cache: (path, was_cached)."""
    folder = cache_dir(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cc = os.environ.get("CC", "gcc")
    tuned = any(f.startswith(("-march=", "-mtune=", "-mcpu=")) for f in flags)
    salt = " ".join((cc, *flags, cpu_signature() if tuned else ""))
    key = hashlib.sha256(source + salt.encode()).hexdigest()[:16]
    lib = folder / f"{name}_{key}.so"
    cached = verify_entry(lib)
    if not cached:
        with tempfile.TemporaryDirectory() as tmp:
            src_path = Path(tmp) / f"{name}.c"
            src_path.write_bytes(source)
            part = folder / f".{lib.name}.{os.getpid()}.part"
            cmd = [cc, *flags, "-fPIC", "-shared", str(src_path), "-o", str(part), "-lm"]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                part.unlink(missing_ok=True)
                raise RuntimeError(f"compiling {name} failed ({' '.join(cmd)}): {proc.stderr.strip()[:300]}")
            record = _record_path(lib)
            rec_part = folder / f".{record.name}.{os.getpid()}.part"
            rec_part.write_text(_digest(part))
            part.replace(lib)  # atomic: a parallel process sees the whole library or none
            rec_part.replace(record)
    return lib, cached


_NATIVE: tuple[str, ...] | None = None


def native_flags() -> tuple[str, ...]:
    """("-O3", "-march=native") when the C compiler accepts them (checked once per process),
    else ("-O2",): what the RTI backends compile their stage functions with."""
    global _NATIVE
    if _NATIVE is None:
        _NATIVE = ("-O2",)
        cc = os.environ.get("CC", "gcc")
        with tempfile.TemporaryDirectory() as tmp:
            src = Path(tmp) / "probe.c"
            src.write_text("int recon_probe(int x) { return x + 1; }\n")
            try:
                cmd = [cc, "-O3", "-march=native", "-fPIC", "-shared", str(src), "-o", str(Path(tmp) / "p.so")]
                if subprocess.run(cmd, capture_output=True).returncode == 0:
                    _NATIVE = ("-O3", "-march=native")
            except OSError:
                pass
    return _NATIVE


def _record_path(lib: Path) -> Path:
    return lib.with_name(lib.name + ".sha256")


def _digest(path: Path) -> str:
    """'<size in bytes> <sha256>' of a file."""
    data = path.read_bytes()
    return f"{len(data)} {hashlib.sha256(data).hexdigest()}"


def verify_entry(lib: Path) -> bool:
    """True when the cached library `lib` exists and matches the size and SHA-256 recorded when it
    was built; False for a missing, truncated or altered entry (or one without a record), which
    the caller rebuilds."""
    record = _record_path(lib)
    try:
        expected = record.read_text().strip()
        size = lib.stat().st_size
    except OSError:
        return False
    if not expected.startswith(f"{size} "):
        return False  # the size differs: no need to read the file
    try:
        return _digest(lib) == expected
    except OSError:
        return False


_CPU: str | None = None


def cpu_signature() -> str:
    """The CPU's model name and feature flags (Linux /proc/cpuinfo; else the platform's processor
    string): a library built with -march=native is only reused on the CPU it was built for."""
    global _CPU
    if _CPU is None:
        import platform

        text = ""
        try:
            with open("/proc/cpuinfo") as f:
                for line in f:
                    if line.startswith(("model name", "flags")):
                        text += line.split(":", 1)[1].strip() + ";"
                    if line.strip() == "":
                        break  # the first processor is enough
        except OSError:
            pass
        _CPU = text or platform.processor() or platform.machine()
    return _CPU


# ================================================================================================
# The plan's slacks and cost in one compiled call
# ================================================================================================
#: `PlanCheck`'s C: a plan's per-bound slacks (OCPConstraints.violations) and its unscaled cost
#: (OCPCost.plan_cost) in one call. The same elementwise operations as numpy's, in the same order,
#: compiled without fused multiply-adds; the sums are numpy's own pairwise summation (add.reduce of
#: a contiguous array: 0 + the pairwise sum, blocks of 8 below 128 elements), and numpy's maximum
#: (NaN first, the second argument on a tie). `PlanCheck` checks once per process that this
#: summation gives numpy's sums, and stays in numpy where it does not.
PLAN_C = b"""
#include <math.h>

static double recon_pairwise(const double *a, long n)
{
    if (n < 8) {
        double res = 0.;
        for (long i = 0; i < n; i++)
            res += a[i];
        return res;
    }
    if (n <= 128) {
        double r[8], res;
        long i;
        for (int j = 0; j < 8; j++)
            r[j] = a[j];
        for (i = 8; i < n - (n % 8); i += 8)
            for (int j = 0; j < 8; j++)
                r[j] += a[i + j];
        res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; i++)
            res += a[i];
        return res;
    }
    long n2 = n / 2;
    n2 -= n2 % 8;
    return recon_pairwise(a, n2) + recon_pairwise(a + n2, n - n2);
}

double recon_sum(const double *a, long n) { return 0. + recon_pairwise(a, n); }

static double recon_max(double a, double b) { return isnan(a) ? a : (a > b ? a : b); }

/* Z (nz, N+1), U (nu, N), rows (N, nh, 3), S (n_soft + nh, N): row-major. work: nz N doubles. */
double recon_plan(int nz, int nu, int N, const double *Z, const double *U, int n_soft, const long *idx,
                  const double *lo, const double *hi, int nh, long hx, long hy, const double *rows,
                  const double *q, const double *r, const double *qf, const double *uref,
                  const double *rho, double stage_factor, double *S, double *work)
{
    long M = N + 1;
    for (int i = 0; i < n_soft; i++)
        for (int k = 0; k < N; k++) {
            double z = Z[idx[i] * M + k + 1];
            S[(long)i * N + k] = recon_max(0.0, recon_max(lo[i] - z, z - hi[i]));
        }
    for (int k = 0; k < N; k++)
        for (int j = 0; j < nh; j++) {
            const double *row = rows + ((long)k * nh + j) * 3;
            double lhs = row[0] * Z[hx * M + k + 1];
            lhs += row[1] * Z[hy * M + k + 1];
            S[(long)(n_soft + j) * N + k] = recon_max(0.0, row[2] - lhs);
        }
    for (int i = 0; i < nz; i++)
        for (int k = 0; k < N; k++) {
            double z = Z[i * M + k];
            work[(long)i * N + k] = (z * z) * q[i];
        }
    double s1 = recon_sum(work, (long)nz * N);
    for (int j = 0; j < nu; j++)
        for (int k = 0; k < N; k++) {
            double d = U[(long)j * N + k] - uref[j];
            d *= d;
            work[(long)j * N + k] = d * r[j];
        }
    double stage = s1 + recon_sum(work, (long)nu * N);
    long ns = (long)(n_soft + nh) * N;
    for (long i = 0; i < ns; i++)
        work[i] = rho[i / N] * S[i];
    double slack = recon_sum(work, ns);
    for (int i = 0; i < nz; i++) {
        double z = Z[i * M + N];
        work[i] = qf[i] * (z * z);
    }
    return stage_factor * (stage + slack) + recon_sum(work, nz);
}

/* recon_plan's arguments in one struct (PlanCheck: built once, one pointer a call) */
typedef struct {
    int nz; int nu; int N; const double *Z; const double *U; int n_soft; const long *idx;
    const double *lo; const double *hi; int nh; long hx; long hy; const double *rows;
    const double *q; const double *r; const double *qf; const double *uref; const double *rho;
    double stage_factor; double *S; double *work; double cost;
} recon_plan_args;

void recon_plan_packed(recon_plan_args *a)
{
    a->cost = recon_plan(a->nz, a->nu, a->N, a->Z, a->U, a->n_soft, a->idx, a->lo, a->hi, a->nh, a->hx,
                         a->hy, a->rows, a->q, a->r, a->qf, a->uref, a->rho, a->stage_factor, a->S, a->work);
}
"""
_PLAN_LIB: list = []  # [the compiled PLAN_C or None], filled on first use


def _plan_lib():
    """The compiled `PLAN_C`, or None without a compiler or where its sums are not numpy's."""
    if not _PLAN_LIB:
        import ctypes

        fn = None
        if compiler_available():
            try:
                path, _ = compiled_source("recon_plan_check", PLAN_C, None, ("-O2", "-ffp-contract=off"))
                lib = ctypes.CDLL(str(path))
                total = lib.recon_sum
                total.argtypes, total.restype = [ctypes.c_void_p, ctypes.c_long], ctypes.c_double
                rng = np.random.default_rng(0)  # numpy's summation, checked on sizes around its blocks
                same = all(
                    total(a.ctypes.data, n) == np.add.reduce(a, axis=None)
                    for n in (1, 7, 8, 9, 100, 128, 129, 630, 1000)
                    for a in [rng.standard_normal(n) * 10.0 ** rng.uniform(-6, 6, n)]
                )
                if same:
                    fn = lib.recon_plan_packed
                    fn.argtypes, fn.restype = [ctypes.c_void_p], None
            except (RuntimeError, OSError):
                fn = None
        _PLAN_LIB.append(fn)
    return _PLAN_LIB[0]


def _plan_args_type():
    """The ctypes mirror of PLAN_C's `recon_plan_args`."""
    import ctypes

    ci, cl, cd, vp = ctypes.c_int, ctypes.c_long, ctypes.c_double, ctypes.c_void_p
    fields = [("nz", ci), ("nu", ci), ("N", ci), ("Z", vp), ("U", vp), ("n_soft", ci), ("idx", vp)]
    fields += [("lo", vp), ("hi", vp), ("nh", ci), ("hx", cl), ("hy", cl), ("rows", vp)]
    fields += [(n, vp) for n in ("q", "r", "qf", "uref", "rho")]
    fields += [("stage_factor", cd), ("S", vp), ("work", vp), ("cost", cd)]
    return type("recon_plan_args", (ctypes.Structure,), {"_fields_": fields})


class PlanCheck:
    """A plan's per-bound slacks S (n_slack, N) (OCPConstraints.violations) and its unscaled cost
    (OCPCost.plan_cost with the slacks' weights) in one compiled call (`PLAN_C`), equal to numpy's
    to the last bit. `PlanCheck.build(ocp)` is None without a compiler (the caller uses numpy)."""

    def __init__(self, ocp: OCP, fn):
        import ctypes

        con, cost = ocp.constraints, ocp.cost
        soft, hs = con.soft, con.halfspaces
        self.N, self.nz, self.nu = ocp.N, ocp.nz, ocp.nu
        self.n_slack, self.nh = con.n_slack, 0 if hs is None else hs.n_rows
        self._hs = hs
        self._fn = fn
        f64 = [np.ascontiguousarray(a, dtype=float) for a in (soft.lower, soft.upper, cost.q, cost.r, cost.qf)]
        f64 += [np.ascontiguousarray(a, dtype=float) for a in (cost.u_ref, con.slack_weights())]
        self._idx = np.ascontiguousarray(soft.index, dtype=np.int64)
        self._work = np.zeros(max(self.nz, self.nu, self.n_slack) * self.N + 1)
        self._keep = (*f64, self._idx, self._work)  # their addresses are taken below
        lo, hi, q, r, qf, uref, rho = (a.ctypes.data for a in f64)
        hx, hy = (0, 0) if hs is None else (hs.x_index, hs.y_index)
        # the plan in, the slacks out: buffers whose addresses are taken once (copies in and out)
        N = self.N
        self._Z, self._U = np.zeros((self.nz, N + 1)), np.zeros((self.nu, N))
        self._rows = np.zeros((N, self.nh, 3))
        self._S = np.zeros((self.n_slack, N))
        self._empty = None if hs is None else hs.empty(N)
        self._buffers = (self._Z, self._U, self._rows, self._S)
        self._struct = _plan_args_type()(
            self.nz,
            self.nu,
            N,
            self._Z.ctypes.data,
            self._U.ctypes.data,
            len(soft),
            self._idx.ctypes.data,
            lo,
            hi,
            self.nh,
            int(hx),
            int(hy),
            self._rows.ctypes.data,
            q,
            r,
            qf,
            uref,
            rho,
            float(cost.stage_factor),
            self._S.ctypes.data,
            self._work.ctypes.data,
            0.0,
        )
        self._address = ctypes.addressof(self._struct)

    @classmethod
    def build(cls, ocp: OCP) -> PlanCheck | None:
        fn = _plan_lib()
        return None if fn is None else cls(ocp, fn)

    def __call__(self, Z: np.ndarray, U: np.ndarray, rows: np.ndarray | None) -> tuple[np.ndarray, float]:
        """(S (n_slack, N), unscaled cost) of the plan Z (nz, N+1), U (nu, N) under `rows`."""
        np.copyto(self._Z, Z)
        np.copyto(self._U, U)
        if self.nh:
            src = self._empty if rows is None else rows
            assert src is not None  # nh rows: the half-spaces exist
            np.copyto(self._rows, src)
        self._fn(self._address)
        return self._S.copy(), float(self._struct.cost)


def _runs(index: np.ndarray) -> list[tuple[slice, slice]]:
    """(rows of zeta, positions in `index`) of each run of consecutive entries of `index`."""
    runs: list[tuple[slice, slice]] = []
    start = 0
    for p in range(1, len(index) + 1):
        if p == len(index) or index[p] != index[p - 1] + 1:
            runs.append((slice(int(index[start]), int(index[p - 1]) + 1), slice(start, p)))
            start = p
    return runs


# ================================================================================================
# The stage linearisation by the chain rule through RK4's stages
# ================================================================================================
#: RK4 steps per interval tried when matching F to RK4 of the model's f (`rk4_chain_rule`)
RK4_SUBSTEPS_TRIED = (1, 2, 3, 4)


def _rk4_lin(f_lin, x, dx, h: float):
    """One step of sandbox.model.quadrotor.rk4 on x (the same operations in the same order) with
    the derivative dx = d x / d(z_0[keep], u) of the kept rows carried along; f_lin(x, dx) ->
    (f(x), J_f dx) (dx None: the value alone)."""
    k1, d1 = f_lin(x, dx)
    k2, d2 = f_lin(x + h / 2 * k1, None if dx is None else dx + h / 2 * d1)
    k3, d3 = f_lin(x + h / 2 * k2, None if dx is None else dx + h / 2 * d2)
    k4, d4 = f_lin(x + h * k3, None if dx is None else dx + h * d3)
    x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x_next, None if dx is None else dx + h / 6 * (d1 + 2 * d2 + 2 * d3 + d4)


def _same_values(fa: ca.Function, fb: ca.Function, ocp: OCP, n_points: int = 4) -> bool:
    """fa and fb give the same bits at seeded points around hover (finite outputs only)."""
    rng = np.random.default_rng(16)
    for _ in range(n_points):
        z = rng.normal(0.0, 0.3, ocp.nz)
        u = 1.0 + rng.normal(0.0, 0.2, ocp.nu)
        q = rng.uniform(0.5, 1.5, ocp.model.params.size)
        a, b = np.asarray(fa(z, u, q)), np.asarray(fb(z, u, q))
        if not (np.isfinite(a).all() and np.array_equal(a, b)):
            return False
    return True


def rk4_chain_rule(ocp: OCP, keep: np.ndarray, zs, us, qs) -> tuple[ca.SX, ca.SX, ca.SX] | None:
    """(F(z, u, q)[keep], A, B), A = dF[keep]/dz[keep] and B = dF[keep]/du by the chain rule
    through RK4's stages (SX in zs, us, qs), or None where F is not RK4 of `ocp.model.f`.

    CasADi's Jacobian of F carries each of the drone's 16 directions through every RK4 stage's
    whole expression (the attitude dynamics and every POI's heat law). Here each stage evaluates
    f's Jacobian J_f once and multiplies the carried derivative by it, which only touches J_f's
    structural non-zeros (the heats depend on the position and their own value, the position's
    rate is the velocity): about 40 % fewer instructions (docs/speed.md, "fourth pass"). The
    value is F's own operations in F's order (the same bits, checked below); A and B equal
    CasADi's to rounding (the same sums in another order).

    F is matched at seeded points against RK4 of f with 1-4 steps an interval, bit for bit;
    no match, or an eliminated state (a ray distance) that drives a kept one: None (the caller
    differentiates F itself).
    """
    model = ocp.model
    f = model.f
    if f is None:
        return None
    nz, nu = model.nz, model.nu
    keep_l = [int(i) for i in keep]
    kept = set(keep_l)
    elim = [i for i in range(nz) if i not in kept]
    fz = f(zs, us, qs)
    Jf = ca.jacobian(fz, ca.vertcat(zs, us))
    if elim and Jf[keep_l, elim].nnz():
        return None
    nk = len(keep_l)
    f_jac = ca.Function("rk4_stage_jac", [zs, us, qs], [fz, Jf[keep_l, keep_l + list(range(nz, nz + nu))]])
    du = ca.horzcat(ca.SX(nu, nk), ca.SX.eye(nu))  # d u / d(z_0[keep], u): u is held over the step

    def f_lin(x, dx):
        if dx is None:
            return f(x, us, qs), None
        k, J = f_jac(x, us, qs)
        return k, J @ ca.vertcat(dx, du)

    F_keep = ca.Function("F_keep", [zs, us, qs], [model.F(zs, us, qs)[keep_l]])
    for substeps in RK4_SUBSTEPS_TRIED:
        h = model.dt_s / substeps
        x = zs
        for _ in range(substeps):
            x, _ = _rk4_lin(f_lin, x, None, h)
        if _same_values(ca.Function("rk4_keep", [zs, us, qs], [x[keep_l]]), F_keep, ocp):
            break
    else:
        return None
    x, dx = zs, ca.horzcat(ca.SX.eye(nk), ca.SX(nk, nu))
    for _ in range(substeps):
        x, dx = _rk4_lin(f_lin, x, dx, h)
    return x[keep_l], dx[:, :nk], dx[:, nk:]


# ================================================================================================
# What every RTI backend shares
# ================================================================================================
class RTIBase:
    """SQP real-time iteration on the stage QP of an `OCP` (see the module docstring).

    The QP state is x_k = zeta_k without the ray distances d when they are eliminated (rays
    frozen and `eliminate_d`): they are rebuilt from the position after each QP. Subclasses
    implement `_prepare` (per solve), `_linearise` and `_solve_qp` (per SQP step).

    `solve(zeta0, q, guess)` follows the Backend protocol (sandbox/control/solve.py): it takes
    `sqp_iterations` SQP steps from a warm guess, `cold_start_iterations` from a cold one. Never
    raises for a failed QP: the SolveResult's status says why.
    """

    def __init__(
        self,
        ocp: OCP,
        compile_stage: bool = True,
        cache: str | os.PathLike | None = None,
        qp_tol: float = 1e-6,
        qp_iter_max: int = 50,
        eliminate_d: bool = True,
        sqp_iterations: int = 1,
        cold_start_iterations: int = 30,
        chain_rule: bool = True,
    ):
        self.ocp = ocp
        self.chain_rule = chain_rule  # stage_linearisation by rk4_chain_rule where F allows it
        self.rays = ocp.model.rays if eliminate_d else None
        self.elim = np.array([], dtype=int) if self.rays is None else np.asarray(self.rays.index, dtype=int)
        self.keep = np.array([i for i in range(ocp.nz) if i not in set(self.elim.tolist())], dtype=int)
        self.nx = len(self.keep)
        self._kpos = {int(i): p for p, i in enumerate(self.keep)}  # zeta index -> QP state index
        # the kept states' and the eliminated d's rows of zeta as runs of slices (zeta rows, QP rows):
        # the plan is assembled by a few slice copies instead of fancy indexing
        self._keep_runs = _runs(self.keep)
        self._elim_runs = _runs(self.elim)
        self.compile_stage, self.cache = compile_stage, cache
        self.compiled, self.compile_cached = False, False
        self.compile_flags: tuple[str, ...] = ()
        self.qp_tol, self.qp_iter_max = qp_tol, qp_iter_max
        self.sqp_iterations, self.cold_start_iterations = sqp_iterations, cold_start_iterations
        self.real_time = RealTimeMonitor(
            ocp.model.dt_s, f"{type(self).__name__} on {ocp.nz} states ({ocp.model.params.n_poi} POIs), N = {ocp.N}"
        )

    # -------------------------------------------------------------------------------------------
    def stage_linearisation(self, name: str) -> ca.Function:
        """(z, u, q) -> (c, A, B): F's kept states linearised, F(z, u)[keep] ~ A z[keep] + B u + c.

        A drops the columns of the eliminated d: d drives neither iota nor xi (exact)."""
        ocp, keep = self.ocp, self.keep.tolist()
        lin = ocp.model.linearisation
        if lin is not None:  # the model's own, from F's structure (heats mapped over the POIs)
            zm, um, qm = ca.MX.sym("z", ocp.nz), ca.MX.sym("u", ocp.nu), ca.MX.sym("q", ocp.model.params.size)
            zn_m, A_m, B_m = lin(zm, um, qm)
            zn_m, A_m, B_m = zn_m[keep], A_m[keep, keep], B_m[keep, :]
            return ca.Function(name, [zm, um, qm], [zn_m - A_m @ zm[keep] - B_m @ um, ca.densify(A_m), ca.densify(B_m)])
        zs, us, qs = ca.SX.sym("z", ocp.nz), ca.SX.sym("u", ocp.nu), ca.SX.sym("q", ocp.model.params.size)
        chain = rk4_chain_rule(ocp, self.keep, zs, us, qs) if self.chain_rule else None
        if chain is not None:  # F is RK4 of ocp.model.f: A, B by the chain rule through its stages
            zn, A, B = chain
        else:  # any other F: CasADi's own Jacobian of it
            zn = ocp.model.F(zs, us, qs)[keep]
            A = ca.jacobian(zn, zs)[:, keep]
            B = ca.jacobian(zn, us)
        return ca.Function(name, [zs, us, qs], [zn - A @ zs[keep] - B @ us, ca.densify(A), ca.densify(B)])

    def mapped_linearisation(self, name: str):
        """Symbols (Z, U, q) of the N linearisation points and the mapped (c_all, A_all, B_all)."""
        ocp = self.ocp
        zb, ub, qb = ca.MX.sym("Z", ocp.nz, ocp.N), ca.MX.sym("U", ocp.nu, ocp.N), ca.MX.sym("q", ocp.model.params.size)
        return (zb, ub, qb), self.stage_linearisation(name).map(ocp.N, "serial")(zb, ub, qb)

    def compile(self, fn: ca.Function) -> Path | None:
        """The shared library of `fn` when compiling is on (cached), else None."""
        if not self.compile_stage:
            return None
        self.compile_flags = native_flags()
        lib, self.compile_cached = compiled_library(fn, self.cache, self.compile_flags)
        self.compiled = True
        return lib

    def distances(self, zeta0: np.ndarray, psi_ray: float, Z: np.ndarray) -> np.ndarray:
        """The eliminated d over the plan, from its position (exact for frozen rays)."""
        r = self.rays
        assert r is not None, "distances() needs eliminated rays (eliminate_d)"
        return distances_moved(
            zeta0[self.elim], Z[r.x_index] - zeta0[r.x_index], Z[r.y_index] - zeta0[r.y_index], psi_ray, r.angles_rad
        )

    # -------------------------------------------------------------------------------------------
    def solve(
        self, zeta0: np.ndarray, stage_params: np.ndarray, guess: Guess, rows: np.ndarray | None = None
    ) -> SolveResult:
        """The Backend protocol: `solve(zeta0, q, guess, rows) -> SolveResult` (cold guesses take
        `cold_start_iterations` SQP steps, warm ones `sqp_iterations`)."""
        n = self.cold_start_iterations if guess.cold else self.sqp_iterations
        res = self.iterate(zeta0, stage_params, guess.Z, guess.U, n, rows)
        self.real_time.record(res.total_s, guess.cold)
        return res

    def iterate(
        self,
        zeta0: np.ndarray,
        q: np.ndarray,
        Z: np.ndarray,
        U: np.ndarray,
        iterations: int = 1,
        rows: np.ndarray | None = None,
    ) -> SolveResult:
        """SQP steps from a linearisation point, each a full step to the stage QP's solution.

        Parameters
        ----------
        zeta0 : ndarray (nz,)
            The measured state; node 0 of the plan.
        q : ndarray
            The stage parameters (StageParamLayout); q[-1] is the rays' frozen heading.
        Z, U : ndarray (nz, N+1), (nu, N)
            The first linearisation point.
        iterations : int
            SQP steps (RTI: 1).
        rows : ndarray (N, n_rows, 3) or None
            The half-spaces of this solve (OCPConstraints.halfspaces; None: inactive).

        Returns
        -------
        SolveResult
            SOLVED with the plan (the eliminated d rebuilt from the position), or the QP's
            failure status with the last linearisation point.
        """
        t0 = time.perf_counter()
        Z, U = Z.copy(), U.copy()
        Z[:, 0] = zeta0
        res = SolveResult(SolveStatus.SOLVED, message="converged" if iterations > 1 else "one SQP step")
        hs = self.ocp.constraints.halfspaces
        self.rows = None if hs is None else hs.check(rows, self.ocp.N)
        self._prepare(zeta0, q)
        for _ in range(max(1, int(iterations))):
            t1 = time.perf_counter()
            self._linearise(zeta0, q, Z, U)
            t2 = time.perf_counter()
            status, message, X, Un, it = self._solve_qp(zeta0, Z, U)
            res.linearise_s += t2 - t1
            res.qp_s += time.perf_counter() - t2
            res.iterations += it
            if status is not SolveStatus.SOLVED or not self._plan_finite(X, Un):
                res.status = SolveStatus.NUMERICAL if status is SolveStatus.SOLVED else status
                res.message = message
                break
            Z = self._plan(zeta0, q, X, Z.shape)
            U = np.asarray(Un)
        else:  # every SQP step solved: the plan's finiteness is known where the backend checked it all
            if self._plan_checked():
                res.finite_plan = (Z, U)
        res.Z, res.U = Z, U
        res.total_s = time.perf_counter() - t0
        return res

    def _plan_finite(self, X: np.ndarray, Un: np.ndarray) -> bool:
        """Whether the QP's solution X (nx, N+1), U (nu, N) is finite."""
        return bool(np.isfinite(X).all() and np.isfinite(Un).all())

    def _plan_checked(self) -> bool:
        """True when `_plan_finite` covered every entry of the plan `_plan` assembles (here the
        rebuilt distances are not checked: SolveResult.ok checks the whole plan)."""
        return False

    def _plan(self, zeta0: np.ndarray, q: np.ndarray, X: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """The plan Z (nz, N+1) of the QP's states X: the kept rows, then the eliminated d rebuilt
        from the position (`distances`)."""
        Z = np.empty(shape)  # every row is written: the kept states, then the eliminated d
        for zs, xs in self._keep_runs:
            Z[zs] = X[xs]
        if len(self.elim):
            D = self.distances(zeta0, float(q[-1]), Z)
            for zs, xs in self._elim_runs:
                Z[zs] = D[xs]
        return Z

    def _prepare(self, zeta0: np.ndarray, q: np.ndarray) -> None:
        """Per-solve data that depends on zeta0 and q only."""

    def _linearise(self, zeta0: np.ndarray, q: np.ndarray, Z: np.ndarray, U: np.ndarray) -> None:
        raise NotImplementedError

    def _solve_qp(self, zeta0: np.ndarray, Z: np.ndarray, U: np.ndarray):
        """(status, message, X (nx, N+1), U (nu, N), iterations) of the QP last linearised."""
        raise NotImplementedError


# ================================================================================================
# The stage QP through CasADi's conic interface
# ================================================================================================
#: HPIPM's return status -> SolveStatus (0 success, 1 max iterations, 2 minimum step, 3 NaN)
HPIPM_STATUS = {0: SolveStatus.SOLVED, 1: SolveStatus.MAX_ITER, 2: SolveStatus.NUMERICAL, 3: SolveStatus.NUMERICAL}


def _conic_status(qp_solver: str, stats: dict) -> tuple[SolveStatus, str]:
    """A conic solver's outcome as a SolveStatus and its own words."""
    if stats.get("success", False):
        return SolveStatus.SOLVED, ""
    text = str(stats.get("return_status", stats.get("unified_return_status", "unknown")))
    if qp_solver == "hpipm" and text.isdigit():  # CasADi passes HPIPM's own status code
        return HPIPM_STATUS.get(int(text), SolveStatus.NUMERICAL), f"hpipm failed: status {text}"
    low = text.lower()
    status = (
        SolveStatus.MAX_ITER if "iter" in low else SolveStatus.INFEASIBLE if "infeas" in low else SolveStatus.NUMERICAL
    )
    return status, f"{qp_solver} failed: {text}"


class RTISolver(RTIBase):
    """The real-time iteration with the stage QP solved through CasADi's conic interface.

    QP input u_k = [u_k, s_{k+1}] with one slack per group of soft bounds (SoftBounds.group;
    `shared_slacks=False`: one per bound): the penalty rho . s then charges a group's largest
    violation instead of the sum, which is the same OCP whenever no soft bound is broken (exact
    penalty) and keeps HPIPM's Riccati blocks small (docs/speed.md).

    The map's half-spaces (OCPConstraints.halfspaces) are nh more rows per stage, written through
    the linearised dynamics like the soft rows, with node k+1's normals H_k (nh, 2) as data:
    H_k (A_k x_k + B_k u_k + c_k)[x, y] + s_h >= b_k, one shared slack (grouped) or one each.
    """

    def __init__(
        self,
        ocp: OCP,
        qp_solver: str = "hpipm",
        compile_stage: bool = True,
        cache: str | os.PathLike | None = None,
        qp_tol: float = 1e-6,
        qp_iter_max: int = 50,
        qp_inf: float = 1e8,
        *,
        eliminate_d: bool = True,
        shared_slacks: bool = True,
        sqp_iterations: int = 1,
        cold_start_iterations: int = 30,
    ):
        if qp_solver not in QP_SOLVERS:
            raise ValueError(f"qp_solver must be one of {', '.join(QP_SOLVERS)}, got {qp_solver!r}")
        super().__init__(
            ocp, compile_stage, cache, qp_tol, qp_iter_max, eliminate_d, sqp_iterations, cold_start_iterations
        )
        self.qp_solver = qp_solver
        self.soft_group = ocp.constraints.soft.group_ids(shared_slacks)
        self._shared = shared_slacks
        self._soft_rows()
        self._stage_layout()
        self.lin = self._linearisation_qp()
        self._cost()
        self._box_bounds()
        self.qp = self._conic(qp_inf)

    # ---------------------------------------------------------------- construction -----------
    def _soft_rows(self) -> None:
        """One row per finite side of each soft bound: e_j(zeta_{k+1}) + s_g >= lo (lower rows) or
        e_j(zeta_{k+1}) - s_g <= hi (upper rows), e_j = M_j x_{k+1} + m0_j (see row_map)."""
        soft = self.ocp.constraints.soft
        groups = np.unique(self.soft_group)
        self.ns = len(groups)
        rows = []  # (soft bound j, +1 lower / -1 upper)
        for side in (+1, -1):
            bound = soft.lower if side > 0 else soft.upper
            rows += [(j, side) for j in range(len(soft)) if np.isfinite(bound[j])]
        self._row_bound = np.array([j for j, _ in rows], dtype=int)
        self._row_side = np.array([sd for _, sd in rows])
        self._row_group = np.searchsorted(groups, self.soft_group[self._row_bound])
        self._lo_rows = np.where(self._row_side > 0, soft.lower[self._row_bound], -np.inf)
        self._hi_rows = np.where(self._row_side < 0, soft.upper[self._row_bound], np.inf)
        self.n_sr = len(rows)
        self._ray_of = {int(i): r for r, i in enumerate(self.elim)}
        self._rho_g = np.array([soft.weight[self.soft_group == g].max() for g in groups])
        hs = self.ocp.constraints.halfspaces
        self.nh = 0 if hs is None else hs.n_rows
        if hs is not None and self.nh:
            n_hs_slacks = 1 if self._shared else self.nh
            self._hs_group = self.ns + (np.zeros(self.nh, dtype=int) if self._shared else np.arange(self.nh))
            self.ns += n_hs_slacks
            self._rho_g = np.concatenate([self._rho_g, np.full(n_hs_slacks, hs.weight)])
            self._hs_xy = [self._kpos[hs.x_index], self._kpos[hs.y_index]]

    def _stage_layout(self) -> None:
        """Where x_k, u_k and the group slacks sit in the QP vector [x_0, u_0, s_1, x_1, ...]."""
        nx, nu, N, ns = self.nx, self.ocp.nu, self.ocp.N, self.ns
        self._stage = stage = nx + nu + ns
        self.nv = N * stage + nx
        self.xpos = np.array([[k * stage + i for k in range(N + 1)] for i in range(nx)])
        self.upos = np.array([[k * stage + nx + i for k in range(N)] for i in range(nu)])
        self.spos = np.array([[k * stage + nx + nu + g for k in range(N)] for g in range(ns)])
        self._rows_k = nx + self.n_sr + self.nh
        self.na = N * self._rows_k

    def _matrix_ids(self) -> np.ndarray:
        """ids (na, nv) into src = [vec A_all, vec B_all, vec M A_all, vec M B_all, +1, -1]: where
        each nonzero of the QP's constraint matrix comes from (-1: a structural zero)."""
        nx, nu, N, n_sr, stage, rows_k = self.nx, self.ocp.nu, self.ocp.N, self.n_sr, self._stage, self._rows_k
        nh = self.nh
        sizes = [nx * nx * N, nx * nu * N, n_sr * nx * N, n_sr * nu * N, nh * nx * N, nh * nu * N]
        offs = np.concatenate([[0], np.cumsum(sizes)])
        ONE, MONE = offs[-1], offs[-1] + 1
        a_id = offs[0] + np.arange(sizes[0]).reshape((nx, nx * N), order="F")
        b_id = offs[1] + np.arange(sizes[1]).reshape((nx, nu * N), order="F")
        ma_id = offs[2] + np.arange(sizes[2]).reshape((n_sr, nx * N), order="F")
        mb_id = offs[3] + np.arange(sizes[3]).reshape((n_sr, nu * N), order="F")
        ha_id = offs[4] + np.arange(sizes[4]).reshape((nh, nx * N), order="F")
        hb_id = offs[5] + np.arange(sizes[5]).reshape((nh, nu * N), order="F")
        ids = np.full((self.na, self.nv), -1, dtype=np.int64)
        for k in range(N):
            r0, cx, cu = k * rows_k, k * stage, k * stage + nx
            ids[r0 : r0 + nx, cx : cx + nx] = a_id[:, k * nx : (k + 1) * nx]
            ids[r0 : r0 + nx, cu : cu + nu] = b_id[:, k * nu : (k + 1) * nu]
            ids[r0 + np.arange(nx), (k + 1) * stage + np.arange(nx)] = MONE
            rs = r0 + nx
            ids[rs : rs + n_sr, cx : cx + nx] = ma_id[:, k * nx : (k + 1) * nx]
            ids[rs : rs + n_sr, cu : cu + nu] = mb_id[:, k * nu : (k + 1) * nu]
            ids[rs + np.arange(n_sr), cu + nu + self._row_group] = np.where(self._row_side > 0, ONE, MONE)
            if nh:
                rh = rs + n_sr
                ids[rh : rh + nh, cx : cx + nx] = ha_id[:, k * nx : (k + 1) * nx]
                ids[rh : rh + nh, cu : cu + nu] = hb_id[:, k * nu : (k + 1) * nu]
                ids[rh + np.arange(nh), cu + nu + self._hs_group] = ONE
        return ids

    def _linearisation_qp(self) -> ca.Function:
        """One function (Z, U, q, M, H) -> (c_all, M c_all, A_qp, Hc): the N linearisations, the
        QP's sparse constraint matrix and the half-spaces' offsets H_k c_k (nh, N), compiled (when
        asked) and cached. H (nh, 2N): node k+1's normals in columns 2k, 2k+1."""
        ids = self._matrix_ids()
        cols, rws = np.nonzero((ids >= 0).T)  # the nonzeros in column-major order
        colind = np.searchsorted(cols, np.arange(self.nv + 1))
        self.A_sp = ca.Sparsity(self.na, self.nv, colind.tolist(), rws.tolist())
        (zb, ub, qb), (c_all, A_all, B_all) = self.mapped_linearisation("nmpc_stage_lin")
        mb = ca.MX.sym("M", self.n_sr, self.nx)
        nh, nx, nu, N = self.nh, self.nx, self.ocp.nu, self.ocp.N
        hb = ca.MX.sym("H", nh, 2 * N)
        parts = [ca.vec(A_all), ca.vec(B_all), ca.vec(mb @ A_all), ca.vec(mb @ B_all)]
        hc = ca.MX(nh, N)
        if nh:
            xy = self._hs_xy
            blocks = [
                (
                    hb[:, 2 * k : 2 * k + 2],
                    A_all[xy, k * nx : (k + 1) * nx],
                    B_all[xy, k * nu : (k + 1) * nu],
                    c_all[xy, k],
                )
                for k in range(N)
            ]
            parts += [
                ca.vec(ca.horzcat(*[h @ a for h, a, _, _ in blocks])),
                ca.vec(ca.horzcat(*[h @ b for h, _, b, _ in blocks])),
            ]
            hc = ca.horzcat(*[h @ c for h, _, _, c in blocks])
        src = ca.vertcat(*parts, 1.0, -1.0)
        a_qp = ca.MX(self.A_sp, src[ids[rws, cols].tolist()])
        fn = ca.Function(
            "nmpc_rti_qp",
            [zb, ub, qb, mb, hb],
            [c_all, mb @ c_all, a_qp, hc],
            ["Z", "U", "q", "M", "H"],
            ["c", "Mc", "A_qp", "Hc"],
        )
        lib = self.compile(fn)
        return fn if lib is None else ca.external(fn.name(), str(lib))

    def _cost(self) -> None:
        """The QP's diagonal Hessian and gradient: (3) scaled, the penalty on the group slacks."""
        cost, N, keep = self.ocp.cost, self.ocp.N, self.keep
        w, sc = cost.stage_factor, cost.scale
        hv, gv = np.zeros(self.nv), np.zeros(self.nv)
        for k in range(N + 1):
            hv[self.xpos[:, k]] = 2 * sc * (w * cost.q if k < N else cost.qf)[keep]
        for k in range(N):
            hv[self.upos[:, k]] = 2 * sc * w * cost.r
            gv[self.upos[:, k]] = -2 * sc * w * cost.r * cost.u_ref
            gv[self.spos[:, k]] = sc * w * self._rho_g
            hv[self.spos[:, k]] = 1e-9  # keeps the slack block regular; the penalty stays exact
        self.H = ca.DM(ca.Sparsity.diag(self.nv), hv)
        self.g = gv

    def _box_bounds(self) -> None:
        """Hard boxes of the QP vector (x_0's are set per solve to zeta_0); slacks >= 0."""
        c, N, keep = self.ocp.constraints, self.ocp.N, self.keep
        lbx, ubx = np.full(self.nv, -np.inf), np.full(self.nv, np.inf)
        for k in range(1, N + 1):
            lbx[self.xpos[:, k]], ubx[self.xpos[:, k]] = c.z_lo[keep], c.z_hi[keep]
        for k in range(N):
            lbx[self.upos[:, k]], ubx[self.upos[:, k]] = c.u_lo, c.u_hi
            lbx[self.spos[:, k]] = 0.0
        self._lbx, self._ubx = lbx, ubx

    def _conic(self, qp_inf: float) -> ca.Function:
        """The conic solver of the stage QP (HPIPM with its stage structure, or OSQP / qrqp)."""
        nx, N, tol, it = self.nx, self.ocp.N, self.qp_tol, int(self.qp_iter_max)
        opts: dict = {"print_time": False, "error_on_fail": False}
        if self.qp_solver == "hpipm":
            # speed_abs with the shifted plan as the primal guess (docs/speed.md has the figures)
            opts.update(
                {
                    "N": N,
                    "nx": [nx] * (N + 1),
                    "nu": [self.ocp.nu + self.ns] * N + [0],
                    "ng": [self.n_sr + self.nh] * N + [0],
                    "inf": float(qp_inf),
                    "hpipm": {
                        "mode": "speed_abs",
                        "warm_start": 1,
                        "iter_max": it,
                        "res_g_max": tol,
                        "res_b_max": tol,
                        "res_d_max": tol,
                        "res_m_max": tol,
                    },
                }
            )
        elif self.qp_solver == "osqp":
            opts.update(
                {
                    "osqp": {"verbose": False, "eps_abs": tol, "eps_rel": tol, "max_iter": 20000, "polish": True},
                    "warm_start_primal": True,
                }
            )
        else:  # qrqp
            opts.update({"print_iter": False, "print_header": False, "print_info": False, "max_iter": it * 20})
        return ca.conic("nmpc_stage_qp", self.qp_solver, {"h": self.H.sparsity(), "a": self.A_sp}, opts)

    # ---------------------------------------------------------------- each solve --------------
    def row_map(self, zeta0: np.ndarray, psi_ray: float) -> tuple[np.ndarray, np.ndarray]:
        """(M, m0): each soft row's zeta expression as M x + m0 in the QP state x."""
        soft, r = self.ocp.constraints.soft, self.rays
        M, m0 = np.zeros((self.n_sr, self.nx)), np.zeros(self.n_sr)
        for row, j in enumerate(self._row_bound):
            i = int(soft.index[j])
            if i in self._kpos:
                M[row, self._kpos[i]] = 1.0
            else:  # an eliminated ray distance: d0 - [cos h, sin h] . (p - p0)
                assert r is not None  # only eliminated rays are missing from the QP state
                h = r.angles_rad[self._ray_of[i]] + psi_ray
                ch, sh = math.cos(h), math.sin(h)
                M[row, self._kpos[r.x_index]], M[row, self._kpos[r.y_index]] = -ch, -sh
                m0[row] = zeta0[i] + ch * zeta0[r.x_index] + sh * zeta0[r.y_index]
        return M, m0

    def qp_data(self, zeta0: np.ndarray, q: np.ndarray, Z: np.ndarray, U: np.ndarray) -> dict:
        """The stage QP linearised at (Z, U): the arguments of the conic solver."""
        N, nx = self.ocp.N, self.nx
        M, m0 = self.row_map(zeta0, float(q[-1]))
        nh, n_sr = self.nh, self.n_sr
        H = np.zeros((nh, 2 * N))
        if nh:
            assert self.rows is not None  # set with the half-spaces
            H[:, 0::2], H[:, 1::2] = self.rows[:, :, 0].T, self.rows[:, :, 1].T
        c, Mc, a, Hc = self.lin(Z[:, :N], U, q, M, H)
        c, Mc = np.asarray(c), np.asarray(Mc)
        lba, uba = np.empty((self._rows_k, N)), np.empty((self._rows_k, N))
        lba[:nx], uba[:nx] = -c, -c
        lba[nx : nx + n_sr] = (self._lo_rows - m0)[:, None] - Mc
        uba[nx : nx + n_sr] = (self._hi_rows - m0)[:, None] - Mc
        if nh:
            assert self.rows is not None
            lba[nx + n_sr :] = self.rows[:, :, 2].T - np.asarray(Hc)
            uba[nx + n_sr :] = np.inf
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        lbx[self.xpos[:, 0]] = zeta0[self.keep]
        ubx[self.xpos[:, 0]] = zeta0[self.keep]
        return {
            "h": self.H,
            "g": self.g,
            "a": a,
            "lba": lba.ravel("F"),
            "uba": uba.ravel("F"),
            "lbx": lbx,
            "ubx": ubx,
            "M": M,
            "m0": m0,
        }

    def guess(self, Z: np.ndarray, U: np.ndarray, M: np.ndarray, m0: np.ndarray) -> np.ndarray:
        """The QP vector of a plan, with each group slack at its largest violation."""
        v = np.zeros(self.nv)
        X = Z[self.keep]
        v[self.xpos], v[self.upos] = X, U
        e = M @ X[:, 1:] + m0[:, None]  # soft rows at nodes 1..N
        viol = np.maximum(
            0.0, np.where(self._row_side[:, None] > 0, self._lo_rows[:, None] - e, e - self._hi_rows[:, None])
        )
        for g in range(self.ns):
            v[self.spos[g]] = viol[self._row_group == g].max(axis=0, initial=0.0)
        hs = self.ocp.constraints.halfspaces
        if self.nh and hs is not None and self.rows is not None:
            hv = hs.violations(Z, self.rows)  # (nh, N)
            for g in np.unique(self._hs_group):
                v[self.spos[g]] = hv[self._hs_group == g].max(axis=0)
        return v

    def _linearise(self, zeta0, q, Z, U) -> None:
        self._data = self.qp_data(zeta0, q, Z, U)

    def _solve_qp(self, zeta0, Z, U):
        data = dict(self._data)
        M, m0 = data.pop("M"), data.pop("m0")
        sol = self.qp(x0=self.guess(Z, U, M, m0), **data)
        stats = self.qp.stats()
        v = np.asarray(sol["x"]).ravel()
        status, message = _conic_status(self.qp_solver, stats)
        return status, message, v[self.xpos], v[self.upos], int(stats.get("iter_count", 0) or 0)


__all__ = [
    "PLAN_C",
    "PlanCheck",
    "RTIBase",
    "RTISolver",
    "HPIPM_STATUS",
    "QP_SOLVERS",
    "compiled_function",
    "compiled_library",
    "compiled_source",
    "native_flags",
    "verify_entry",
    "cache_dir",
    "compiler_available",
]
