"""Real-time iteration with HPIPM called directly (ctypes on libhpipm: the one built for this CPU
when `hpipm_lib` finds it, else the one CasADi ships).

The same OCP and stage QP as `nmpc_solvers.RTISolver` (read its docstring first; the SQP loop,
state reduction and linearisation are `nmpc_solvers.RTIBase`'s), without the CasADi conic
layer, whose cost per call docs/speed.md measures (it allocates HPIPM's workspace every time,
boxes every variable at +-1e8 and has no soft constraints). Here:

- HPIPM's memory (dims, QP, solution, arguments, workspace) is created once, in `__init__`;
- the bounds are HPIPM boxes on the states and inputs that have them (`idxbx`, `idxbu`);
- the soft bounds are HPIPM's own soft constraints (`idxs`, `Zl`, `zl`, ...): one slack per
  side of each soft bound, as the NLP (the exact L1 penalty rho . s, no slack inputs), so the
  Riccati blocks are nx = 17 by nu = 4;
- the ray-distance rows (d eliminated from the state, d_i = d_i0 - [cos, sin] . (p - p_0)) are
  general constraints C x >= lg, soft as well;
- the map's half-spaces (OCPConstraints.halfspaces) are general rows too, after the rays', with
  their own C_k, lg_k at every node (set per solve), soft with one slack each;
- the previous plan, shifted, is the primal guess (`warm_start`);
- with a C compiler and the compiled linearisation, one QP solve is one compiled call (`GLUE_C`'s
  `recon_solve`, `OneCallSolve`: every setter, the guess, the solve and the solution); with the
  glue alone, one compiled call per field; without a compiler, one ctypes call per stage.

HPIPM's C API used here (hpipm/include/hpipm_d_ocp_qp*.h): d_ocp_qp_dim_set, d_ocp_qp_set_*,
d_ocp_qp_ipm_arg_set_* (mu0, var_init_scheme, tolerances), d_ocp_qp_sol_set_x/u and get_x/u, d_ocp_qp_ipm_solve,
get_status/iter.
"""

from __future__ import annotations

import ctypes
import os
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from sandbox.control import hpipm_lib
from sandbox.control.nmpc_solvers import HPIPM_STATUS, RTIBase
from sandbox.control.solve import SolveStatus
from sandbox.model.ocp import OCP

_c_double_p = ctypes.POINTER(ctypes.c_double)
_LIB = None
#: hpipm_mode: SPEED_ABS, SPEED, BALANCE, ROBUST
MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}
BIG = 1e8  # stands for an infinite side of a box or row HPIPM must see as finite
#: CasADi versions whose bundled libhpipm this binding was tested against: HPIPM's C API has
#: changed between releases (field names; an unknown one makes HPIPM exit the process), so on
#: any other version the NMPC uses the CasADi conic layer instead (`available`).
TESTED_CASADI = ("3.8.2",)


def available() -> bool:
    """True when this CasADi is a tested one and ships libhpipm and libblasfeo."""
    folder = Path(ca.__file__).parent
    version = getattr(ca, "__version__", "")  # set by CasADi at import; not in its stubs
    return version in TESTED_CASADI and all((folder / n).exists() for n in ("libblasfeo.so", "libhpipm.so"))


def fallback_message() -> str:
    """Why the default solver cannot run here and what runs instead (the NMPC warns with it)."""
    from importlib import metadata

    tested = ", ".join(TESTED_CASADI)
    return (
        f"the NMPC's default solver rti-hpipm-direct is tested on CasADi {tested} only and this is "
        f"{metadata.version('casadi')} (or its libhpipm is missing): it falls back to rti-hpipm, the same RTI "
        f"through CasADi's conic layer, slower (docs/speed.md); pip install 'casadi=={TESTED_CASADI[-1]}' "
        "for the fast one"
    )


def _lib() -> ctypes.CDLL:
    """libhpipm: the one built for this CPU when there is one, else CasADi's (hpipm_lib.load);
    OSError with what is missing."""
    global _LIB
    if _LIB is None:
        lib, _ = hpipm_lib.load()
        for f in (
            "d_ocp_qp_dim_strsize",
            "d_ocp_qp_strsize",
            "d_ocp_qp_sol_strsize",
            "d_ocp_qp_ipm_arg_strsize",
            "d_ocp_qp_ipm_ws_strsize",
            "d_ocp_qp_dim_memsize",
            "d_ocp_qp_memsize",
            "d_ocp_qp_sol_memsize",
            "d_ocp_qp_ipm_arg_memsize",
            "d_ocp_qp_ipm_ws_memsize",
        ):
            getattr(lib, f).restype = ctypes.c_uint64
        lib.d_ocp_qp_dim_memsize.argtypes = [ctypes.c_int]
        lib.d_ocp_qp_dim_set.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_int, ctypes.c_void_p]
        _LIB = lib
    return _LIB


def _size(v: int) -> int:
    return int(v) & 0xFFFFFFFF  # hpipm_size_t is a 32- or 64-bit integer depending on the version


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_c_double_p)


def _blasfeo_dvecs(base: int, sizes: list[int]) -> list[np.ndarray]:
    """numpy views on an array of struct blasfeo_dvec {double *mem, *pa; int m; ...} (32 bytes
    each) at `base`; m is checked against `sizes`, so another layout raises before any write."""
    out = []
    for k, n in enumerate(sizes):
        pa = ctypes.c_void_p.from_address(base + 32 * k + 8).value
        m = ctypes.c_int.from_address(base + 32 * k + 16).value
        if m != n or (n and not pa):
            raise RuntimeError(f"unexpected blasfeo_dvec layout (size {m}, expected {n})")
        out.append(np.ctypeslib.as_array((ctypes.c_double * max(n, 1)).from_address(pa or 0))[:n] if n else np.zeros(0))
    return out


class HpipmQP:
    """One HPIPM OCP QP of fixed dimensions, its solution, arguments and workspace."""

    def __init__(
        self,
        N: int,
        nx: list[int],
        nu: list[int],
        idxbx: list[np.ndarray],
        idxbu: list[np.ndarray],
        ng: list[int],
        idxs: list[np.ndarray],
        mode: str = "speed_abs",
        tol: float = 1e-6,
        iter_max: int = 50,
        warm_start: int = 1,
        mu0: float | None = None,
        var_init_scheme: int | None = None,
        tol_comp: float | None = None,
    ):
        lib = self.lib = _lib()
        self.N = N
        self._keep: list[object] = []  # every buffer HPIPM points into must outlive it

        def buf(n: int):
            b = ctypes.create_string_buffer(max(_size(n), 8))
            self._keep.append(b)
            return ctypes.cast(b, ctypes.c_void_p)

        self.dim = buf(lib.d_ocp_qp_dim_strsize())
        lib.d_ocp_qp_dim_create(ctypes.c_int(N), self.dim, buf(lib.d_ocp_qp_dim_memsize(N)))
        nbx = [len(i) for i in idxbx]
        nbu = [len(i) for i in idxbu]
        ns = [len(s) for s in idxs]  # soft constraints: indices into [bu, bx, g] of their stage
        for k in range(N + 1):
            for field, vals in (("nx", nx), ("nu", nu), ("nbx", nbx), ("nbu", nbu), ("ng", ng), ("ns", ns)):
                lib.d_ocp_qp_dim_set(field.encode(), k, int(vals[k]), self.dim)
        self.qp = buf(lib.d_ocp_qp_strsize())
        lib.d_ocp_qp_create(self.dim, self.qp, buf(lib.d_ocp_qp_memsize(self.dim)))
        self.sol = buf(lib.d_ocp_qp_sol_strsize())
        lib.d_ocp_qp_sol_create(self.dim, self.sol, buf(lib.d_ocp_qp_sol_memsize(self.dim)))
        self.arg = buf(lib.d_ocp_qp_ipm_arg_strsize())
        lib.d_ocp_qp_ipm_arg_create(self.dim, self.arg, buf(lib.d_ocp_qp_ipm_arg_memsize(self.dim)))
        lib.d_ocp_qp_ipm_arg_set_default(ctypes.c_int(MODES[mode]), self.arg)
        for setter, value in (
            ("iter_max", ctypes.c_int(int(iter_max))),
            ("warm_start", ctypes.c_int(warm_start)),
            ("tol_stat", ctypes.c_double(tol)),
            ("tol_eq", ctypes.c_double(tol)),
            ("tol_ineq", ctypes.c_double(tol)),
            ("tol_comp", ctypes.c_double(tol if tol_comp is None else tol_comp)),
        ):
            getattr(lib, f"d_ocp_qp_ipm_arg_set_{setter}")(ctypes.byref(value), self.arg)
        if mu0 is not None:
            lib.d_ocp_qp_ipm_arg_set_mu0(ctypes.byref(ctypes.c_double(mu0)), self.arg)
        if var_init_scheme is not None:
            lib.d_ocp_qp_ipm_arg_set_var_init_scheme(ctypes.byref(ctypes.c_int(int(var_init_scheme))), self.arg)
        self.ws = buf(lib.d_ocp_qp_ipm_ws_strsize())
        lib.d_ocp_qp_ipm_ws_create(self.dim, self.arg, self.ws, buf(lib.d_ocp_qp_ipm_ws_memsize(self.dim, self.arg)))
        # index vectors are copied by HPIPM at set time
        for k in range(N + 1):
            if nbx[k]:
                lib.d_ocp_qp_set_idxbx(
                    k,
                    np.ascontiguousarray(idxbx[k], dtype=np.int32).ctypes.data_as(ctypes.POINTER(ctypes.c_int)),
                    self.qp,
                )
            if nbu[k]:
                lib.d_ocp_qp_set_idxbu(
                    k,
                    np.ascontiguousarray(idxbu[k], dtype=np.int32).ctypes.data_as(ctypes.POINTER(ctypes.c_int)),
                    self.qp,
                )
            if len(idxs[k]):
                lib.d_ocp_qp_set_idxs(
                    k,
                    np.ascontiguousarray(idxs[k], dtype=np.int32).ctypes.data_as(ctypes.POINTER(ctypes.c_int)),
                    self.qp,
                )
                zeros = np.zeros(len(idxs[k]))
                lib.d_ocp_qp_set_lls(k, _ptr(zeros), self.qp)
                lib.d_ocp_qp_set_lus(k, _ptr(zeros), self.qp)
        self.nx, self.nu = nx, nu
        self._status, self._iter = ctypes.c_int(0), ctypes.c_int(0)
        self._setters: dict[str, Any] = {}  # ctypes function pointers
        # The solution's primal vectors ux[k] = [u_k, x_k, slacks], written and read as numpy views
        # (no ctypes call per stage): struct d_ocp_qp_sol {d_ocp_qp_dim *dim; blasfeo_dvec *ux; ...}.
        # The layout is checked (dim pointer, vector sizes) and cross-checked against HPIPM's own
        # d_ocp_qp_sol_set_x/get_x; on any mismatch the setters are used instead.
        self._ux = None
        self.glue: Glue | None = None
        self._ux_ptrs: ctypes.Array[ctypes.c_void_p] | None = None
        try:
            ptrs = (ctypes.c_void_p * 2).from_address(self.sol.value)
            if ptrs[0] == self.dim.value and ptrs[1] is not None:
                ux = _blasfeo_dvecs(ptrs[1], [nu[k] + nx[k] + 2 * ns[k] for k in range(N + 1)])
                probe = np.arange(1.0, nx[N] + 1)
                lib.d_ocp_qp_sol_set_x(N, _ptr(probe), self.sol)
                if np.array_equal(ux[N][nu[N] : nu[N] + nx[N]], probe):
                    self._ux = ux
        except (RuntimeError, ValueError, OSError):
            self._ux = None

    def attach(self, glue: Glue) -> None:
        """Use the compiled glue for the per-stage setters and the primal copies (see `GLUE_C`)."""
        self.glue = glue
        self._fp: dict[str, int] = {}
        # the same blocks at every stage, but stage 0 may have no state (x_0 embedded)
        same = len(set(self.nx[1:])) == 1 and self.nx[0] in (0, self.nx[1]) and len(set(self.nu[: self.N])) == 1
        self._ux_ptrs = None
        if self._ux is not None and same:
            self._ux_ptrs = (ctypes.c_void_p * (self.N + 1))(*[v.ctypes.data for v in self._ux])

    def set_range(self, field: str, k0: int, k1: int, address: int, stride: int) -> None:
        """d_ocp_qp_set_<field>(k, address + 8 (k - k0) stride) for k0 <= k < k1 (stride in doubles):
        one compiled call with the glue, else one ctypes call per stage."""
        if self.glue is not None:
            fp = self._fp.get(field)
            if fp is None:
                fp = self._fp[field] = int(
                    ctypes.cast(getattr(self.lib, f"d_ocp_qp_set_{field}"), ctypes.c_void_p).value or 0
                )
            self.glue.set_stages(fp, self.qp, k0, k1, address, stride)
            return
        f, qp = self.setter(field), self.qp
        for k in range(k0, k1):
            f(k, address + 8 * stride * (k - k0), qp)

    def function_address(self, name: str) -> int:
        """The address of HPIPM's function `name` (for the compiled glue)."""
        return int(ctypes.cast(getattr(self.lib, name), ctypes.c_void_p).value or 0)

    def one_call(
        self, ranges: list[tuple[str, int, int, np.ndarray, int]], plan: PlanLayout | None = None
    ) -> OneCallSolve | None:
        """A `OneCallSolve` setting `ranges` (field, k0, k1, buffer, stride in doubles) before each
        solve (and assembling the plan with `plan`), or None without the compiled glue or the
        solution's numpy views."""
        if self.glue is None or self._ux_ptrs is None:
            return None
        return OneCallSolve(self, ranges, plan)

    def setter(self, field: str):
        """d_ocp_qp_set_<field>, typed (stage, address of the column-major data, qp)."""
        fn = self._setters.get(field)
        if fn is None:
            fn = getattr(self.lib, f"d_ocp_qp_set_{field}")
            fn.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
            fn.restype = None
            self._setters[field] = fn
        return fn

    def set(self, field: str, stage: int, value: np.ndarray) -> None:
        """d_ocp_qp_set_<field>(stage, value): matrices column-major (Fortran order)."""
        a = np.asfortranarray(value, dtype=float)
        self.setter(field)(stage, a.ctypes.data, self.qp)

    def set_guess(self, X: np.ndarray, U: np.ndarray) -> None:
        """The primal starting point (X (nx, N+1), U (nu, N)) for warm_start = 1."""
        if self._ux_ptrs is not None and self.glue is not None:
            X, U = np.asfortranarray(X, dtype=float), np.asfortranarray(U, dtype=float)
            self.glue.ux(self.N, self._ux_ptrs, self.nu[0], self.nx[-1], self.nx[0], X.ctypes.data, U.ctypes.data, 1)
            return
        if self._ux is not None:
            for k, v in enumerate(self._ux):
                nu, nx = self.nu[k], self.nx[k]
                if nu:
                    v[:nu] = U[:, k]
                v[nu : nu + nx] = X[:nx, k]
            return
        lib = self.lib
        X, U = np.asfortranarray(X, dtype=float), np.asfortranarray(U, dtype=float)
        for k in range(self.N + 1):
            if self.nx[k]:
                lib.d_ocp_qp_sol_set_x(k, _ptr(X[:, k]), self.sol)
            if k < self.N:
                lib.d_ocp_qp_sol_set_u(k, _ptr(U[:, k]), self.sol)

    def solve(self) -> tuple[int, int]:
        """(status, iterations); status 0 is success (1 max iterations, 2 min step, 3 NaN)."""
        lib = self.lib
        lib.d_ocp_qp_ipm_solve(self.qp, self.sol, self.arg, self.ws)
        lib.d_ocp_qp_ipm_get_status(self.ws, ctypes.byref(self._status))
        lib.d_ocp_qp_ipm_get_iter(self.ws, ctypes.byref(self._iter))
        return self._status.value, self._iter.value

    def solution(self) -> tuple[np.ndarray, np.ndarray]:
        """X (nx, N+1), U (nu, N) of the last solve; with x_0 embedded (no state at stage 0)
        X's column 0 is zero: the caller knows x_0."""
        lib = self.lib
        X = np.zeros((self.nx[-1], self.N + 1), order="F")
        U = np.zeros((self.nu[0], self.N), order="F")
        if self._ux_ptrs is not None and self.glue is not None:
            self.glue.ux(self.N, self._ux_ptrs, self.nu[0], self.nx[-1], self.nx[0], X.ctypes.data, U.ctypes.data, 0)
            return X, U
        if self._ux is not None:
            for k, v in enumerate(self._ux):
                nu, nx = self.nu[k], self.nx[k]
                if nu:
                    U[:, k] = v[:nu]
                X[:nx, k] = v[nu : nu + nx]
            return X, U
        for k in range(self.N + 1):
            if self.nx[k]:
                lib.d_ocp_qp_sol_get_x(k, self.sol, _ptr(X[:, k]))
            if k < self.N:
                lib.d_ocp_qp_sol_get_u(k, self.sol, _ptr(U[:, k]))
        return X, U


_vp, _ci = ctypes.c_void_p, ctypes.c_int


class _Problem(ctypes.Structure):
    """`recon_problem` of GLUE_C, field for field (pointers as void *)."""

    _fields_ = [
        (name, kind)
        for names, kind in (
            (("n_set",), _ci),
            (("f", "k0", "k1", "data", "stride", "qp", "sol", "arg", "ws", "solve", "status", "iter"), _vp),
            (("N",), _ci),
            (("ux",), _vp),
            (("nu", "nx"), _ci),
            (("Xg", "Ug", "Xo", "Uo", "out"), _vp),
            (("nz",), _ci),
            (("keep",), _vp),
            (("nr",), _ci),
            (("elim",), _vp),
            (("x_pos", "y_pos", "x_row", "y_row"), _ci),
            (("z0", "ch", "sh", "Zo", "x0"), _vp),
            (("ng", "g0", "nh", "hs_x", "hs_y"), _ci),
            (("rows", "Cg", "lg"), _vp),
            (("nx0",), _ci),
            (("A0", "c0", "b0"), _vp),
        )
        for name in names
    ]


class PlanLayout:
    """How `OneCallSolve` assembles the plan Z (nz, N+1) from the QP's solution: the QP's state p is
    zeta row keep[p]; the eliminated ray distances (zeta rows elim) are rebuilt from the position
    (QP rows x_pos, y_pos; zeta rows x_row, y_row) with the rays' cos and sin in ch, sh and the
    measured zeta in z0, buffers the caller fills before each solve."""

    def __init__(self, nz: int, keep: np.ndarray, elim: np.ndarray, pos: tuple[int, int, int, int], N: int):
        #: with `stage_data`: x_0 and the half-space rows written by the compiled call (`recon_stage_data`)
        self.stage: tuple[np.ndarray, int, int, int, int, int, np.ndarray, np.ndarray] | None = None
        self.nz = nz
        self.keep = np.ascontiguousarray(keep, dtype=np.intc)
        self.elim = np.ascontiguousarray(elim, dtype=np.intc)
        self.pos = pos  # x_pos, y_pos, x_row, y_row
        self.z0 = np.zeros(nz)
        self.ch = np.zeros(max(len(elim), 1))
        self.sh = np.zeros(max(len(elim), 1))
        self.Zo = np.zeros((nz, N + 1))  # numpy's C order, as RTIBase's plans
        #: with `embed`: (A_0, c_0, b_0) of a QP whose x_0 is embedded (b_0 = c_0 + A_0 x_0)
        self.embedded: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def stage_data(self, x0: np.ndarray, ng: int, g0: int, nh: int, hs: tuple[int, int], C, lg) -> None:
        """x_0's buffer, and the half-space rows' place: nh rows from general row g0 of the ng
        rows of every stage, on the QP states hs = (x, y), in the buffers C (ng, nx, N), lg (ng, N)."""
        self.stage = (x0, ng, g0, nh, hs[0], hs[1], C, lg)

    def embed(self, A0: np.ndarray, c0: np.ndarray, b0: np.ndarray) -> None:
        """x_0 embedded in stage 0 (no state there): the compiled call writes b_0 = c_0 + A_0 x_0
        into b0 before the setters, from A0 (nx, nx, column-major) and c0 (nx,), the
        linearisation's buffers (views: they must stay where they are)."""
        self.embedded = (A0, c0, b0)


class OneCallSolve:
    """One QP solve as one compiled call (`recon_solve` of `GLUE_C`): the per-stage setters of the
    fixed buffers given at construction (their addresses are taken once: the buffers must be
    filled in place), the primal guess, HPIPM's interior point, its status and iterations, and
    the solution, instead of some fourteen ctypes calls a solve (docs/speed.md)."""

    def __init__(
        self, hp: HpipmQP, ranges: list[tuple[str, int, int, np.ndarray, int]], plan: PlanLayout | None = None
    ):
        assert hp.glue is not None and hp._ux_ptrs is not None
        self.hp, n = hp, len(ranges)
        self._buffers = [b for _, _, _, b, _ in ranges]  # kept alive: their addresses are in _data
        self._f = (ctypes.c_void_p * n)(*[hp.function_address(f"d_ocp_qp_set_{f}") for f, *_ in ranges])
        self._k0 = (ctypes.c_int * n)(*[k0 for _, k0, _, _, _ in ranges])
        self._k1 = (ctypes.c_int * n)(*[k1 for _, _, k1, _, _ in ranges])
        self._data = (ctypes.c_void_p * n)(*[b.ctypes.data for b in self._buffers])
        self._stride = (ctypes.c_long * n)(*[st for *_, st in ranges])
        self._n = n
        self._fns = [hp.function_address(f"d_ocp_qp_ipm_{f}") for f in ("solve", "get_status", "get_iter")]
        self._out = np.zeros(3, dtype=np.intc)  # status, iterations, the solution finite (with a plan)
        N, nx, nu = hp.N, hp.nx[-1], hp.nu[0]
        self.Xg = np.zeros((nx, N + 1), order="F")  # the primal guess, filled by the caller
        self.Ug = np.zeros((nu, N), order="F")
        self._X = np.zeros((nx, N + 1), order="F")  # the solution, overwritten by every call
        self._U = np.zeros((nu, N), order="F")
        self._fixed = (self.Xg.ctypes.data, self.Ug.ctypes.data, self._out.ctypes.data)  # taken once
        self._fixed_out = (self._X.ctypes.data, self._U.ctypes.data)
        # with a plan layout: every argument in one struct, one pointer a call (recon_solve_plan),
        # and the plan Z assembled in C
        self.plan = plan
        self.X_out, self.U_out = self._X, self._U  # solve_plan's solution (U_out a copy a call)
        self._problem: _Problem | None = None
        if plan is not None:
            x_pos, y_pos, x_row, y_row = plan.pos
            self._problem = _Problem(
                n, *(ctypes.cast(a, _vp) for a in (self._f, self._k0, self._k1, self._data, self._stride)),
                hp.qp, hp.sol, hp.arg, hp.ws, *self._fns, N, ctypes.cast(hp._ux_ptrs, _vp), nu, nx,
                self.Xg.ctypes.data, self.Ug.ctypes.data, self._X.ctypes.data, self._U.ctypes.data,
                self._out.ctypes.data, plan.nz, plan.keep.ctypes.data, len(plan.elim), plan.elim.ctypes.data,
                x_pos, y_pos, x_row, y_row, plan.z0.ctypes.data, plan.ch.ctypes.data, plan.sh.ctypes.data,
                plan.Zo.ctypes.data,
            )  # fmt: skip
            pr = self._problem
            pr.nx0 = hp.nx[0]
            if plan.stage is not None:
                x0, ng, g0, nh, hs_x, hs_y, C, lg = plan.stage
                pr.x0, pr.ng, pr.g0, pr.nh, pr.hs_x, pr.hs_y = x0.ctypes.data, ng, g0, nh, hs_x, hs_y
                pr.Cg, pr.lg = C.ctypes.data, lg.ctypes.data
            if plan.embedded is not None:  # x_0 embedded: b_0 = c_0 + A_0 x_0 written in C
                A0, c0, b0 = plan.embedded
                pr.A0, pr.c0, pr.b0 = A0.ctypes.data, c0.ctypes.data, b0.ctypes.data
            elif not hp.nx[0]:
                raise ValueError("OneCallSolve: a QP with x_0 embedded needs PlanLayout.embed(A_0, c_0, b_0)")
            self._problem_address = ctypes.addressof(self._problem)

    def set_rows(self, rows: np.ndarray) -> None:
        """The half-space rows (N, nh, 3), C-contiguous, of the next `solve_plan` (with stage data;
        the caller keeps `rows` alive until then)."""
        assert self._problem is not None
        self._problem.rows = rows.ctypes.data

    def solve_plan(self) -> tuple[int, int, bool, np.ndarray]:
        """(status, iterations, finite, Z) of a solve from the guess Xg, Ug with the plan layout:
        Z (nz, N+1) the plan (a new array), `finite` whether every entry of the solution is; the
        solution's U is `U_out` (a copy)."""
        hp = self.hp
        assert hp.glue is not None and self.plan is not None
        hp.glue.solve_plan(self._problem_address)
        out = self._out
        self.X_out, self.U_out = self._X, self._U.copy()
        return int(out[0]), int(out[1]), bool(out[2]), self.plan.Zo.copy()

    def __call__(self) -> tuple[int, int, np.ndarray, np.ndarray]:
        """(status, iterations, X (nx, N+1), U (nu, N)) of a solve from the guess Xg, Ug; X is this
        object's buffer (overwritten by the next call), U a copy."""
        hp = self.hp
        assert hp.glue is not None
        N, nx, nu = hp.N, hp.nx[-1], hp.nu[0]
        solve, status, it = self._fns
        hp.glue.solve(
            self._n,
            self._f,
            self._k0,
            self._k1,
            self._data,
            self._stride,
            hp.qp,
            hp.sol,
            hp.arg,
            hp.ws,
            solve,
            status,
            it,
            N,
            hp._ux_ptrs,
            nu,
            nx,
            hp.nx[0],
            self._fixed[0],
            self._fixed[1],
            self._fixed_out[0],
            self._fixed_out[1],
            self._fixed[2],
        )
        return int(self._out[0]), int(self._out[1]), self._X, self._U.copy()


class CFunction:
    """A compiled CasADi function called through its C API (`name(arg, res, iw, w, mem)`) on
    numpy buffers: no DM conversion of the inputs or the outputs (what that saves: docs/speed.md).

    Dense inputs and outputs only (checked); outputs are written into preallocated Fortran-order
    arrays, returned by `__call__` (overwritten by the next call).
    """

    def __init__(self, fn: ca.Function, lib_path: str | os.PathLike):
        name = fn.name()
        for i in range(fn.n_in()):
            if not fn.sparsity_in(i).is_dense():
                raise ValueError(f"{name}: input {i} is not dense")
        for i in range(fn.n_out()):
            if not fn.sparsity_out(i).is_dense():
                raise ValueError(f"{name}: output {i} is not dense")
        self.lib = lib = ctypes.CDLL(str(lib_path))
        cint = ctypes.c_longlong  # casadi_int
        work = getattr(lib, f"{name}_work")
        work.argtypes = [ctypes.POINTER(cint)] * 4
        work.restype = ctypes.c_int
        sz = [cint(0) for _ in range(4)]
        if work(*[ctypes.byref(v) for v in sz]) != 0:
            raise RuntimeError(f"{name}_work failed")
        n_arg, n_res, n_iw, n_w = (max(int(v.value), 1) for v in sz)
        if n_arg < fn.n_in() or n_res < fn.n_out():
            raise RuntimeError(f"{name}: unexpected work sizes")
        for hook in ("incref",):
            f = getattr(lib, f"{name}_{hook}", None)
            if f is not None:
                f.restype = None
                f()
        self._mem = 0
        checkout = getattr(lib, f"{name}_checkout", None)
        if checkout is not None:
            checkout.restype = ctypes.c_int
            self._mem = int(checkout())
        self._f = getattr(lib, name)
        self._f.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        self._f.restype = ctypes.c_int
        self._arg = (ctypes.c_void_p * n_arg)()
        self._res = (ctypes.c_void_p * n_res)()
        self._iw = np.zeros(n_iw, dtype=np.int64)
        self._w = np.zeros(n_w)
        self.out = [np.zeros(fn.size_out(i), order="F") for i in range(fn.n_out())]
        for i, o in enumerate(self.out):
            self._res[i] = o.ctypes.data
        self._in_shapes = [fn.size_in(i) for i in range(fn.n_in())]
        # fixed input buffers for `call_fixed` (the caller copies into them: no address look-up)
        self.inp = [np.zeros(shape, order="F") for shape in self._in_shapes]
        self._arg_fixed = (ctypes.c_void_p * n_arg)(*[a.ctypes.data for a in self.inp])
        self._call_fixed = (self._arg_fixed, self._res, self._iw.ctypes.data, self._w.ctypes.data, self._mem)

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        keep = []
        for i, (a, shape) in enumerate(zip(args, self._in_shapes, strict=True)):
            a = np.asfortranarray(a, dtype=float)
            if a.size != shape[0] * shape[1]:
                raise ValueError(f"input {i}: size {a.size}, expected {shape}")
            keep.append(a)
            self._arg[i] = a.ctypes.data
        if self._f(self._arg, self._res, self._iw.ctypes.data, self._w.ctypes.data, self._mem) != 0:
            raise RuntimeError("compiled stage function failed")
        return self.out

    def call_fixed(self) -> list[np.ndarray]:
        """The function on the inputs copied into `inp`; the outputs as `__call__`'s."""
        if self._f(*self._call_fixed) != 0:
            raise RuntimeError("compiled stage function failed")
        return self.out


#: The per-step glue in C (compiled once into the verified cache, `Glue`): one call sets a field of
#: every stage in a range, one copies the primal guess in or the solution out. The setters are
#: HPIPM's own (passed as function pointers, so the same glue serves either HPIPM of hpipm_lib).
GLUE_C = b"""
#include <math.h>

typedef void (*recon_setter)(int, double *, void *);

void recon_set_stages(recon_setter f, void *qp, int k0, int k1, double *data, long stride)
{
    for (int k = k0; k < k1; k++)
        f(k, data + (long)(k - k0) * stride, qp);
}

/* ux[k] = [u_k (nu, none at k = N), x_k (nx; nx0 at k = 0: 0 with x_0 embedded), slacks];
   X (nx, N+1), U (nu, N) column-major. into = 1: X, U -> ux (the primal guess); into = 0: ux ->
   X, U (the solution; X's column 0 is left alone when nx0 = 0). */
void recon_ux(int N, double **ux, int nu, int nx, int nx0, double *X, double *U, int into)
{
    for (int k = 0; k <= N; k++) {
        double *v = ux[k];
        int m = k < N ? nu : 0, n = k ? nx : nx0;
        for (int i = 0; i < m; i++) {
            if (into) v[i] = U[(long)k * nu + i]; else U[(long)k * nu + i] = v[i];
        }
        for (int i = 0; i < n; i++) {
            if (into) v[m + i] = X[(long)k * nx + i]; else X[(long)k * nx + i] = v[m + i];
        }
    }
}

typedef void (*recon_ipm)(void *, void *, void *, void *);
typedef void (*recon_get)(void *, int *);

/* One QP solve in one call: the n_set field ranges (setter f[i] on stages k0[i] <= k < k1[i], data
   data[i] + (k - k0[i]) stride[i]), the primal guess Xg, Ug, HPIPM's interior point, its status and
   iterations (out[0], out[1]) and the solution Xo, Uo. */
void recon_solve(int n_set, recon_setter *f, int *k0, int *k1, double **data, long *stride,
                 void *qp, void *sol, void *arg, void *ws, recon_ipm solve, recon_get status,
                 recon_get iter, int N, double **ux, int nu, int nx, int nx0, double *Xg, double *Ug,
                 double *Xo, double *Uo, int *out)
{
    for (int i = 0; i < n_set; i++)
        recon_set_stages(f[i], qp, k0[i], k1[i], data[i], stride[i]);
    recon_ux(N, ux, nu, nx, nx0, Xg, Ug, 1);
    solve(qp, sol, arg, ws);
    status(ws, out);
    iter(ws, out + 1);
    recon_ux(N, ux, nu, nx, nx0, Xo, Uo, 0);
}

/* recon_solve's arguments, and the plan it assembles (`OneCallSolve`: built once, one pointer a
   call). Zo (nz, N+1), numpy's C order: the QP's state p is zeta row keep[p]; the eliminated ray
   distance j (zeta row elim[j]) is (d0_j - ch_j dx) - sh_j dy with dx, dy the plan's position
   minus z0's, numpy's operations in numpy's order (compiled without contraction: the same bits
   as RTIBase.distances). out[2] = 1 when every entry of the plan Zo and of Uo is finite. */
typedef struct {
    int n_set; recon_setter *f; int *k0; int *k1; double **data; long *stride;
    void *qp; void *sol; void *arg; void *ws; recon_ipm solve; recon_get status; recon_get iter;
    int N; double **ux; int nu; int nx; double *Xg; double *Ug; double *Xo; double *Uo; int *out;
    int nz; int *keep; int nr; int *elim; int x_pos; int y_pos; int x_row; int y_row;
    double *z0; double *ch; double *sh; double *Zo;
    double *x0; int ng; int g0; int nh; int hs_x; int hs_y; double *rows; double *Cg; double *lg;
    int nx0; double *A0; double *c0; double *b0;
} recon_problem;

/* Before the setters: x_0 = z0[keep] (stage 0's box) and node k+1's half-space rows j (rows[k][j]
   = [n_x, n_y, b], numpy's C order) into the general rows g0 + j of the stage's C (ng, nx) and
   lg (Fortran order, as DirectRTISolver._row_buffers): copies, as `_prepare`'s numpy. */
static void recon_stage_data(recon_problem *p)
{
    int nx = p->nx, ng = p->ng;
    if (!p->x0)  /* no stage data (PlanLayout.stage_data not given): the caller set them */
        return;
    for (int i = 0; i < nx; i++)
        p->x0[i] = p->z0[p->keep[i]];
    if (p->b0)  /* x_0 embedded: b_0 = c_0 + A_0 x_0 (A_0 column-major) */
        for (int i = 0; i < nx; i++) {
            double b = p->c0[i];
            for (int j = 0; j < nx; j++)
                b += p->A0[i + (long)nx * j] * p->x0[j];
            p->b0[i] = b;
        }
    if (!p->nh || !p->rows)
        return;
    for (int k = 0; k < p->N; k++)
        for (int j = 0; j < p->nh; j++) {
            const double *r = p->rows + 3 * ((long)k * p->nh + j);
            long g = p->g0 + j;
            p->Cg[g + (long)ng * p->hs_x + (long)ng * nx * k] = r[0];
            p->Cg[g + (long)ng * p->hs_y + (long)ng * nx * k] = r[1];
            p->lg[g + (long)ng * k] = r[2];
        }
}

void recon_solve_plan(recon_problem *p)
{
    int N = p->N, nx = p->nx, nu = p->nu, nz = p->nz, finite = 1;
    recon_stage_data(p);
    recon_solve(p->n_set, p->f, p->k0, p->k1, p->data, p->stride, p->qp, p->sol, p->arg, p->ws,
                p->solve, p->status, p->iter, N, p->ux, nu, nx, p->nx0, p->Xg, p->Ug, p->Xo, p->Uo, p->out);
    if (!p->nx0)  /* x_0 embedded: not a QP variable, the plan's node 0 is the measured x_0 */
        for (int i = 0; i < nx; i++)
            p->Xo[i] = p->x0[i];
    for (int k = 0; k <= N; k++) {
        const double *x = p->Xo + (long)k * nx;
        for (int i = 0; i < nx; i++)
            p->Zo[(long)p->keep[i] * (N + 1) + k] = x[i];
        if (p->nr) {
            double dx = x[p->x_pos] - p->z0[p->x_row], dy = x[p->y_pos] - p->z0[p->y_row];
            for (int j = 0; j < p->nr; j++)
                p->Zo[(long)p->elim[j] * (N + 1) + k] = (p->z0[p->elim[j]] - p->ch[j] * dx) - p->sh[j] * dy;
        }
    }
    for (long i = 0; i < (long)nz * (N + 1); i++)
        if (!isfinite(p->Zo[i])) finite = 0;
    for (long i = 0; i < (long)nu * N; i++)
        if (!isfinite(p->Uo[i])) finite = 0;
    p->out[2] = finite;
}
"""


class Glue:
    """`GLUE_C` compiled and typed; raises RuntimeError/OSError when it cannot be (no compiler)."""

    def __init__(self, cache=None):
        from sandbox.control.nmpc_solvers import compiled_source

        path, _ = compiled_source("recon_hpipm_glue", GLUE_C, cache, ("-O2", "-ffp-contract=off"))
        lib = ctypes.CDLL(str(path))
        vp, ci, cl = ctypes.c_void_p, ctypes.c_int, ctypes.c_long
        self.set_stages = lib.recon_set_stages
        self.set_stages.argtypes = [vp, vp, ci, ci, vp, cl]
        self.set_stages.restype = None
        self.ux = lib.recon_ux
        self.ux.argtypes = [ci, vp, ci, ci, ci, vp, vp, ci]
        self.ux.restype = None
        self.solve = lib.recon_solve
        self.solve.argtypes = [ci] + [vp] * 9 + [vp, vp, vp, ci, vp, ci, ci, ci, vp, vp, vp, vp, vp]
        self.solve.restype = None
        self.solve_plan = lib.recon_solve_plan
        self.solve_plan.argtypes = [vp]
        self.solve_plan.restype = None
        self.lib = lib


class DirectRTISolver(RTIBase):
    """`RTIBase`'s real-time iteration with HPIPM called directly (see the module docstring).

    With the rays' distances eliminated their bounds are soft general rows; kept as states, their
    bounds are soft boxes like the others. HPIPM's own soft constraints: one slack per side of
    each soft bound, as the NLP (SoftBounds.group is not used).
    """

    def __init__(
        self,
        ocp: OCP,
        compile_stage: bool = True,
        cache=None,
        qp_tol: float = 1e-6,
        qp_iter_max: int = 50,
        *,
        eliminate_d: bool = True,
        sqp_iterations: int = 1,
        cold_start_iterations: int = 30,
        tol_comp: float | None = None,
        embed_x0: bool = False,
    ):
        super().__init__(
            ocp, compile_stage, cache, qp_tol, qp_iter_max, eliminate_d, sqp_iterations, cold_start_iterations
        )
        self.tol_comp = tol_comp  # HPIPM's exit test in speed_abs mode (None: qp_tol)
        # x_0 embedded (NMPCSettings.qp_x0 "embedded"): stage 0 has no state, b_0 = c_0 + A_0 x_0
        self.embed_x0 = bool(embed_x0)
        self._b0 = np.zeros(self.nx)
        self._linearisation()
        self._boxes()
        self._hpipm()
        if compile_stage:
            try:
                self.hp.attach(Glue(cache))
            except (RuntimeError, OSError, AttributeError):
                pass  # no compiler: the same setters, one ctypes call per stage
        self._cost()
        r = self.rays
        self._x_pos = None if r is None else self._kpos.get(r.x_index)
        self._y_pos = None if r is None else self._kpos.get(r.y_index)
        self._ray_angles = None if r is None else np.asarray(r.angles_rad, dtype=float)
        hs = self.ocp.constraints.halfspaces
        self._hs_x = None if hs is None else self._kpos[hs.x_index]
        self._hs_y = None if hs is None else self._kpos[hs.y_index]
        self._row_data: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # _prepare's buffers
        self._x0 = np.zeros(self.nx)  # x_0 = zeta_0 without d, HPIPM's box of stage 0
        self._ray_trig: tuple[float, np.ndarray, np.ndarray] | None = None  # _prepare's (psi, cos, sin)
        self._one: OneCallSolve | bool | None = None  # _one_call(): None not built yet, False none
        pos = (self._x_pos or 0, self._y_pos or 0, 0 if r is None else r.x_index, 0 if r is None else r.y_index)
        self._plan_layout = PlanLayout(self.ocp.nz, self.keep, self.elim, pos, self.ocp.N)
        self._finite, self._Z = False, np.zeros((0, 0))  # the last one-call solve's (`_plan`)
        self._rows_c = np.zeros((0, 0, 3))  # the half-space rows the one-call solve reads

    # ---------------------------------------------------------------- construction -----------
    def _linearisation(self) -> None:
        """The N stage linearisations in one function; compiled, it is called through ctypes."""
        (zb, ub, qb), lin_all = self.mapped_linearisation("nmpc_stage_lin_dense")
        fn = ca.Function("nmpc_rti_lin_dense", [zb, ub, qb], lin_all, ["Z", "U", "q"], ["c", "A", "B"])
        self._lin_c = None  # the compiled library called directly (CFunction), else the Function
        lib_path = self.compile(fn)
        if lib_path is not None:
            try:
                self._lin_c = CFunction(fn, lib_path)
            except (OSError, AttributeError, ValueError, RuntimeError):
                self._lin_c = None
            fn = ca.external(fn.name(), str(lib_path))
        self.lin = fn

    def _boxes(self) -> None:
        """Boxes on the kept states (hard bounds and the soft non-d bounds, nodes 1..N) and the
        eliminated rays' rows."""
        c, kpos = self.ocp.constraints, self._kpos
        lo, hi = c.z_lo.copy(), c.z_hi.copy()
        soft_box, self.d_rows = {}, []  # zeta index -> (lo, hi, rho); the eliminated rays' rows
        for i, l, h, rho in zip(c.soft.index, c.soft.lower, c.soft.upper, c.soft.weight, strict=True):
            i = int(i)
            if i in kpos:
                soft_box[i] = (l, h, rho)
                lo[i], hi[i] = l, h
            else:
                self.d_rows.append((i, l, h, rho))
        bx = [i for i in self.keep if np.isfinite(lo[i]) or np.isfinite(hi[i])]
        self.idxbx = np.array([kpos[int(i)] for i in bx], dtype=int)
        self.lbx = np.where(np.isfinite(lo[bx]), lo[bx], -BIG)
        self.ubx = np.where(np.isfinite(hi[bx]), hi[bx], BIG)
        self._soft_bx = [p for p, i in enumerate(bx) if int(i) in soft_box]  # positions in the stage's bx
        hs = c.halfspaces
        self.n_hs = 0 if hs is None else hs.n_rows
        self._rho_soft = np.concatenate(
            [
                [soft_box[int(bx[p])][2] for p in self._soft_bx],
                [r[3] for r in self.d_rows],
                np.full(self.n_hs, 0.0 if hs is None else hs.weight),
            ]
        )
        self.lg_d = np.array([r[1] if np.isfinite(r[1]) else -BIG for r in self.d_rows])
        self.ug_d = np.array([r[2] if np.isfinite(r[2]) else BIG for r in self.d_rows])

    def _hpipm(self) -> None:
        """HPIPM's QP: x_0 fixed by its box, boxes on u and x_1..N, rows for the rays, soft
        constraints indexed into [bu, bx, g] of each stage (stage N has no bu)."""
        nx, nu, N, nd = self.nx, self.ocp.nu, self.ocp.N, len(self.d_rows) + self.n_hs
        nx0 = 0 if self.embed_x0 else nx  # embedded: x_0 is data (in b_0), not a variable pinned by a box
        idxbx = [np.arange(nx0)] + [self.idxbx] * N
        idxbu = [np.arange(nu)] * N + [np.array([], dtype=int)]
        idxs = [np.array([], dtype=int)]
        for k in range(1, N + 1):
            nbu_k = nu if k < N else 0
            idxs.append(
                np.concatenate(
                    [nbu_k + np.array(self._soft_bx, dtype=int), nbu_k + len(self.idxbx) + np.arange(nd)]
                ).astype(int)
            )
        # HPIPM's second initialisation scheme (var_init_scheme = 1) with mu0 = 10: the fewest
        # interior-point iterations on the recorded states (docs/speed.md has the comparison)
        self.hp = HpipmQP(
            N,
            [nx0] + [nx] * N,
            [nu] * N + [0],
            idxbx,
            idxbu,
            [0] + [nd] * N,
            idxs,
            "speed_abs",
            self.qp_tol,
            self.qp_iter_max,
            mu0=10.0,
            var_init_scheme=1,
            tol_comp=self.tol_comp,
        )

    def _cost(self) -> None:
        """(3) scaled: Q, R, r per stage; the exact L1 penalty on HPIPM's slacks."""
        cost, c, hp, keep = self.ocp.cost, self.ocp.constraints, self.hp, self.keep
        nx, nu, N, nd = self.nx, self.ocp.nu, self.ocp.N, len(self.d_rows) + self.n_hs
        w, sc = cost.stage_factor, cost.scale
        z_soft = sc * w * self._rho_soft
        Zs = np.full(len(z_soft), 1e-9)  # keeps the slacks' block regular; the penalty stays exact
        for k in range(N + 1):
            has_x = k > 0 or not self.embed_x0  # x_0 embedded: its cost is a constant (S = 0)
            if has_x:
                hp.set("Q", k, np.diag(2 * sc * (w * cost.q if k < N else cost.qf)[keep]))
                hp.set("q", k, np.zeros(nx))
            if k < N:
                hp.set("R", k, np.diag(2 * sc * w * cost.r))
                hp.set("r", k, -2 * sc * w * cost.r * cost.u_ref)
                if has_x:
                    hp.set("S", k, np.zeros((nu, nx)))
                hp.set("lbu", k, c.u_lo)
                hp.set("ubu", k, c.u_hi)
            if k >= 1:
                hp.set("lbx", k, self.lbx)
                hp.set("ubx", k, self.ubx)
                for f in ("Zl", "Zu"):
                    hp.set(f, k, Zs)
                for f in ("zl", "zu"):
                    hp.set(f, k, z_soft)
                if nd and k < N:
                    hp.set("D", k, np.zeros((nd, nu)))

    # ---------------------------------------------------------------- each solve --------------
    def _prepare(self, zeta0: np.ndarray, q: np.ndarray) -> None:
        """x_0 = zeta_0; the rays' rows d_i = d_i0 - [cos h, sin h] . (p - p0) >= lg at every node,
        then node k's half-spaces n_x x + n_y y >= b."""
        hp, N, nx = self.hp, self.ocp.N, self.nx
        one = self._one_call()  # it sets every field below in its own call (x_0 and the half-spaces
        lay = self._plan_layout  # written there, from zeta_0 and the rows: `recon_stage_data`)
        if one is None:
            np.take(zeta0, self.keep, out=self._x0)
            if not self.embed_x0:  # embedded: x_0 goes into b_0 (`_linearise`)
                hp.set("lbx", 0, self._x0)
                hp.set("ubx", 0, self._x0)
        else:
            np.copyto(lay.z0, zeta0)
        if self._ray_angles is not None:  # the rays' cos and sin of this solve's heading
            psi = float(q[-1])
            h = self._ray_angles + psi
            ch, sh = np.cos(h, out=lay.ch), np.sin(h, out=lay.sh)  # the plan's rays in C read them
            self._ray_trig = (psi, ch[:, None], sh[:, None])  # for `distances` after the QP
        nr, nh = len(self.d_rows), self.n_hs
        if not nr + nh:
            return
        if self._row_data is None:
            self._row_data = self._row_buffers()
        C, lg, ug = self._row_data  # HPIPM copies them at set time: the buffers are reused
        if nr:
            r = self.rays
            assert r is not None  # nr counts the eliminated rays
            assert self._ray_trig is not None  # set above: the rows exist with the rays
            _, ch, sh = self._ray_trig
            ch, sh = ch[:, 0], sh[:, 0]
            C[:nr, self._x_pos, :] = -ch[:, None]
            C[:nr, self._y_pos, :] = -sh[:, None]
            off = zeta0[self.elim] + ch * zeta0[r.x_index] + sh * zeta0[r.y_index]
            lg[:nr] = (self.lg_d - off)[:, None]
            ug[:nr] = np.minimum(self.ug_d - off, BIG)[:, None]
        if nh:
            rows = self.rows
            assert rows is not None  # nh counts their rows
            if one is not None:
                self._rows_c = np.ascontiguousarray(rows)  # kept until the solve reads it
                one.set_rows(self._rows_c)
            else:
                C[nr:, self._hs_x, :] = rows[:, :, 0].T
                C[nr:, self._hs_y, :] = rows[:, :, 1].T
                lg[nr:] = rows[:, :, 2].T
        if one is not None:
            return
        n = nr + nh
        hp.set_range("C", 1, N + 1, C.ctypes.data, n * nx)
        hp.set_range("lg", 1, N + 1, lg.ctypes.data, n)
        hp.set_range("ug", 1, N + 1, ug.ctypes.data, n)

    def distances(self, zeta0: np.ndarray, psi_ray: float, Z: np.ndarray) -> np.ndarray:
        """RTIBase.distances (sandbox.model.distance.distances_moved: the same operations) with the
        rays' cos and sin of the heading computed once a solve (here or in `_prepare`)."""
        r = self.rays
        if r is None or self._ray_angles is None:
            return super().distances(zeta0, psi_ray, Z)
        trig = self._ray_trig
        if trig is None or trig[0] != psi_ray:
            h = self._ray_angles + psi_ray
            trig = self._ray_trig = (psi_ray, np.cos(h)[:, None], np.sin(h)[:, None])
        _, ch, sh = trig
        dx = Z[r.x_index] - zeta0[r.x_index]
        dy = Z[r.y_index] - zeta0[r.y_index]
        return zeta0[self.elim][:, None] - ch * dx[None] - sh * dy[None]

    def _row_buffers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """C (rows, nx, N), lg, ug (rows, N), Fortran order: C[:, :, k-1] is node k's; only the
        entries `_prepare` sets ever change."""
        n, nx, N = len(self.d_rows) + self.n_hs, self.nx, self.ocp.N
        return np.zeros((n, nx, N), order="F"), np.zeros((n, N), order="F"), np.full((n, N), BIG, order="F")

    def _one_call(self) -> OneCallSolve | None:
        """The one-call solve over this solver's fixed buffers (x_0, the rows, the compiled
        linearisation's outputs), built once; None where a buffer is not fixed (no compiled
        linearisation or glue): then the per-field calls below."""
        if self._one is None and self._lin_c is not None:
            N, nx, nu = self.ocp.N, self.nx, self.ocp.nu
            c, A, B = self._lin_c.out
            ranges: list[tuple[str, int, int, np.ndarray, int]] = []
            if not self.embed_x0:
                ranges += [("lbx", 0, 1, self._x0, nx), ("ubx", 0, 1, self._x0, nx)]
            n = len(self.d_rows) + self.n_hs
            hs = (self._hs_x or 0, self._hs_y or 0)
            if n:
                if self._row_data is None:
                    self._row_data = self._row_buffers()
                C, lg, ug = self._row_data
                ranges += [("C", 1, N + 1, C, n * nx), ("lg", 1, N + 1, lg, n), ("ug", 1, N + 1, ug, n)]
                self._plan_layout.stage_data(self._x0, n, len(self.d_rows), self.n_hs, hs, C, lg)
            else:
                self._plan_layout.stage_data(self._x0, 0, 0, 0, hs, self._x0, self._x0)
            if self.embed_x0:  # stage 0: B_0 and b_0 = c_0 + A_0 x_0 (written by the compiled call)
                self._plan_layout.embed(A[:, :nx], c[:, 0], self._b0)
                ranges += [("A", 1, N, A[:, nx:], nx * nx), ("B", 0, N, B, nx * nu)]
                ranges += [("b", 0, 1, self._b0, nx), ("b", 1, N, c[:, 1:], nx)]
            else:
                ranges += [("A", 0, N, A, nx * nx), ("B", 0, N, B, nx * nu), ("b", 0, N, c, nx)]
            self._one = self.hp.one_call(ranges, self._plan_layout) or False
        return self._one if isinstance(self._one, OneCallSolve) else None

    def _linearise(self, zeta0, q, Z, U) -> None:
        """(c, A, B) at every node, passed to HPIPM by address (stage k's blocks are contiguous in
        the Fortran-order outputs); with the one-call solve, HPIPM reads them in `_solve_qp`."""
        hp, N, nx = self.hp, self.ocp.N, self.nx
        if self._one_call() is not None:
            lin = self._lin_c
            assert lin is not None
            z_in, u_in, q_in = lin.inp
            np.copyto(z_in, Z[:, :N])
            np.copyto(u_in, U)
            q_in[:, 0] = q
            lin.call_fixed()  # into the buffers the one-call solve reads
            return
        if self._lin_c is not None:
            c, A, B = self._lin_c(Z[:, :N], U, q)
        else:
            c, A, B = (np.asfortranarray(np.asarray(m)) for m in self.lin(Z[:, :N], U, q))
        c, A, B = (np.asfortranarray(m, dtype=float) for m in (c, A, B))
        hp.set_range("B", 0, N, B.ctypes.data, nx * self.ocp.nu)
        if self.embed_x0:  # stage 0 has no state: b_0 = c_0 + A_0 x_0
            b0, A0, x0 = self._b0, A[:, :nx], self._x0
            b0[:] = c[:, 0]
            for j in range(nx):  # GLUE_C's order of operations (recon_stage_data): the same bits
                b0 += A0[:, j] * x0[j]
            hp.set_range("A", 1, N, A[:, nx:].ctypes.data, nx * nx)
            hp.set_range("b", 0, 1, self._b0.ctypes.data, nx)
            hp.set_range("b", 1, N, c[:, 1:].ctypes.data, nx)
        else:
            hp.set_range("A", 0, N, A.ctypes.data, nx * nx)
            hp.set_range("b", 0, N, c.ctypes.data, nx)
        self._lin_data = (c, A, B)

    def _plan_finite(self, X: np.ndarray, Un: np.ndarray) -> bool:
        if self._one_call() is not None:  # the whole plan Z and U, checked in the compiled call
            return self._finite
        return super()._plan_finite(X, Un)

    def _plan_checked(self) -> bool:
        return self._one_call() is not None

    def _plan(self, zeta0: np.ndarray, q: np.ndarray, X: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        if self._one_call() is not None:
            return self._Z
        return super()._plan(zeta0, q, X, shape)

    def _solve_qp(self, zeta0, Z, U):
        one = self._one_call()
        if one is not None:  # the plan assembled in C (`_plan`), its finiteness checked there
            np.take(Z, self.keep, axis=0, out=one.Xg)
            one.Ug[:] = U
            status, it, self._finite, self._Z = one.solve_plan()
            X, Un = one.X_out, one.U_out
        else:
            self.hp.set_guess(Z[self.keep], U)
            status, it = self.hp.solve()
            X, Un = self.hp.solution()
            if self.embed_x0:  # not a QP variable: the plan's node 0 is the measured x_0
                X[:, 0] = self._x0
        return (
            HPIPM_STATUS.get(status, SolveStatus.NUMERICAL),
            "" if status == 0 else f"hpipm failed: status {status}",
            X,
            Un,
            it,
        )


__all__ = [
    "Glue",
    "OneCallSolve",
    "PlanLayout",
    "fallback_message",
    "DirectRTISolver",
    "HpipmQP",
    "CFunction",
    "HPIPM_STATUS",
    "available",
    "TESTED_CASADI",
]
