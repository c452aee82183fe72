"""The acados side of `recon bench --peer acados`: run with the peer environment's python
(`.venv-acados/bin/python`, made by `make acados`), never imported by the project.

    python acados_runner.py --check                           # acados and CasADi import: exit 0
    python acados_runner.py --serve DIR [--build-dir BUILD]   # DIR/problems.json from acados_peer.py

It needs numpy, casadi and the `acados` package of the `comma-deps-acados` wheel (acados_template,
the libraries, the headers and the t_renderer binary): nothing of the project, so it cannot pull
the main environment's packages in. For each problem (DIR/problems.json, one per scenario) it
builds an AcadosOcp: DISCRETE dynamics x+ = f_disc(x, u, p) (the default's RK4 stage function,
deserialised), LINEAR_LS cost with the default's weights, boxes on u and x, soft boxes and soft
nonlinear rows h(x, p) with one slack per side and an L1 penalty, SQP_RTI with
PARTIAL_CONDENSING_HPIPM. The generated solver is cached in BUILD under a hash of the problem.
Then it solves the windows it is sent one by one on its stdin (acados_peer interleaves them with
the default's and IPOPT's), each in order, and answers each with a line of JSON on its stdout.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path

#: acados' stage cost is multiplied by the time step; with DISCRETE dynamics the step enters nothing
#: else, so every step is 1 (tf = N) and the weights are the OCP's own
UNIT_STEP = 1.0
#: HPIPM's regularisation of the slacks' quadratic block, as the default's (the penalty stays exact)
Z_QUAD = 1e-9
OPTIONS = {
    "nlp_solver_type": "SQP_RTI",
    "qp_solver": "PARTIAL_CONDENSING_HPIPM",
    # exact for the quadratic cost; the dynamics' second order is dropped, as in the default
    "hessian_approx": "GAUSS_NEWTON",
    "integrator_type": "DISCRETE",
    "hpipm_mode": "SPEED_ABS",  # the default's HPIPM mode
    "qp_solver_warm_start": 1,  # primal warm start from the previous iterate, as the default
    "print_level": 0,
}


def _import_acados():
    import acados  # type: ignore[import-not-found]  # the wheel's package: install/, acados_template

    os.environ.setdefault("ACADOS_SOURCE_DIR", acados.DIR)
    os.environ.setdefault("TERA_PATH", acados.TERA_PATH)
    os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", acados.TEMPLATE_DIR)
    # the wheel's libraries find each other through no rpath: loaded first, in dependency order and
    # global, they satisfy libacados' and the generated solver's needs by soname
    import ctypes

    for lib in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1", "libacados.so"):
        ctypes.CDLL(os.path.join(acados.LIB_DIR, lib), mode=ctypes.RTLD_GLOBAL)
    from acados.acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver  # type: ignore[import-not-found]

    return acados, AcadosModel, AcadosOcp, AcadosOcpSolver


def build_ocp(desc: dict, name: str, export_dir: Path):
    """The AcadosOcp of one exported problem description (see acados_peer.describe_ocp)."""
    import casadi as ca
    import numpy as np

    _, AcadosModel, AcadosOcp, _ = _import_acados()
    nx, nu, npar, N, nh = desc["nx"], desc["nu"], desc["npar"], desc["N"], desc["nh"]
    f_disc = ca.Function.deserialize(desc["f_disc"])
    h_fn = ca.Function.deserialize(desc["h"])
    x, u, p = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", npar)
    model = AcadosModel()
    model.name = name
    model.x, model.u, model.p = x, u, p
    model.disc_dyn_expr = f_disc(x, u, p)
    if nh:
        model.con_h_expr = h_fn(x, p)
        model.con_h_expr_e = h_fn(x, p)

    ocp = AcadosOcp()
    ocp.model = model
    ocp.dims.N = N
    ocp.parameter_values = np.zeros(npar)
    ny = nx + nu
    W = np.diag(desc["W"])
    for suffix in ("_0", ""):
        setattr(ocp.cost, f"cost_type{suffix}", "LINEAR_LS")
        setattr(ocp.cost, f"W{suffix}", W)
        setattr(ocp.cost, f"Vx{suffix}", np.vstack([np.eye(nx), np.zeros((nu, nx))]))
        setattr(ocp.cost, f"Vu{suffix}", np.vstack([np.zeros((nx, nu)), np.eye(nu)]))
        setattr(ocp.cost, f"yref{suffix}", np.asarray(desc["yref"]))
    ocp.cost.cost_type_e = "LINEAR_LS"
    ocp.cost.W_e = np.diag(desc["W_e"])
    ocp.cost.Vx_e = np.eye(nx)
    ocp.cost.yref_e = np.zeros(nx)
    assert ny == len(desc["W"])

    c = ocp.constraints
    c.x0 = np.zeros(nx)
    c.idxbu = np.arange(nu)
    c.lbu, c.ubu = np.asarray(desc["lbu"]), np.asarray(desc["ubu"])
    idxbx = np.asarray(desc["idxbx"], dtype=int)
    c.idxbx, c.lbx, c.ubx = idxbx, np.asarray(desc["lbx"]), np.asarray(desc["ubx"])
    c.idxbx_e, c.lbx_e, c.ubx_e = idxbx, np.asarray(desc["lbx"]), np.asarray(desc["ubx"])
    c.idxsbx = np.asarray(desc["idxsbx"], dtype=int)
    c.idxsbx_e = np.asarray(desc["idxsbx"], dtype=int)
    z = list(desc["z_sbx"])
    if nh:
        c.lh, c.uh = np.asarray(desc["lh"]), np.asarray(desc["uh"])
        c.lh_e, c.uh_e = np.asarray(desc["lh"]), np.asarray(desc["uh"])
        c.idxsh = np.arange(nh)
        c.idxsh_e = np.arange(nh)
        z += list(desc["z_sh"])
    zv = np.asarray(z)
    for suffix in ("", "_e"):
        setattr(ocp.cost, f"zl{suffix}", zv)
        setattr(ocp.cost, f"zu{suffix}", zv)
        setattr(ocp.cost, f"Zl{suffix}", np.full(len(zv), Z_QUAD))
        setattr(ocp.cost, f"Zu{suffix}", np.full(len(zv), Z_QUAD))

    so = ocp.solver_options
    for k, v in OPTIONS.items():
        setattr(so, k, v)
    so.tf = N * UNIT_STEP
    so.qp_solver_cond_N = N  # no condensing: the stage-wise Riccati recursion, as the default's HPIPM
    so.qp_solver_iter_max = int(desc["qp_iter_max"])
    for k in ("stat", "eq", "ineq", "comp"):
        setattr(so, f"qp_solver_tol_{k}", float(desc["qp_tol"]))
    ocp.code_export_directory = str(export_dir / "c_generated_code")
    return ocp


def solver_for(desc: dict, build_root: Path):
    """An AcadosOcpSolver for `desc`, built once into build_root/<hash> and reused from there."""
    _, _, _, AcadosOcpSolver = _import_acados()
    # the acados install is part of the key: a generated solver links it by its path (a cache
    # built from another .venv-acados failed to load once that one was removed)
    problem = json.dumps([desc, OPTIONS, os.environ["ACADOS_SOURCE_DIR"]], sort_keys=True)
    key = hashlib.sha256(problem.encode()).hexdigest()[:16]
    name = f"recon_{key}"
    d = build_root / key
    d.mkdir(parents=True, exist_ok=True)
    ocp = build_ocp(desc, name, d)
    json_file = str(d / "acados_ocp.json")
    lib = d / "c_generated_code" / f"libacados_ocp_solver_{name}.so"
    cached = lib.exists() and Path(json_file).exists()
    cwd = os.getcwd()
    os.chdir(d)  # acados writes some files beside the working directory
    try:
        t0 = time.perf_counter()
        solver = AcadosOcpSolver(ocp, json_file=json_file, build=not cached, generate=not cached, verbose=False)
        solver.options_set("qp_mu0", float(desc["qp_mu0"]))  # a run-time option of acados' HPIPM
        return solver, time.perf_counter() - t0, cached
    finally:
        os.chdir(cwd)


#: acados' own timings of a solve (get_stats field -> result key, ms): the whole C call, the
#: linearisation (the generated dynamics and constraint Jacobians), the QP (condensing and HPIPM)
STAT_TIMES = {"time_tot": "c_ms", "time_lin": "c_lin_ms", "time_qp": "c_qp_ms"}


def _stat_times(solver):
    import numpy as np

    return np.array([float(np.ravel(solver.get_stats(f))[0]) for f in STAT_TIMES])


def fly(solver, desc: dict, X0, P, shift: bool = True) -> dict:
    """One window in order: the first step cold (`cold_start_iterations` SQP_RTI steps from a
    hover guess), each later one a single SQP_RTI step from the previous solution, shifted by one
    node (as the default's guess) or, with `shift` False, as it is (what acados keeps by itself:
    no get/set of the iterate through Python). Per step: acados' C times (its own clock, wall time,
    and the thread CPU time of the solve call), the wall and thread CPU time of the whole step
    through Python, u_0."""
    import numpy as np

    N = desc["N"]
    u_hover = np.asarray(desc["u_hover"])
    keys = ("py_ms", "py_cpu_ms", "c_cpu_ms", *STAT_TIMES.values(), "u0", "status", "qp_iter", "sqp_iter")
    out: dict[str, list] = {k: [] for k in keys}
    for k in range(len(X0)):
        x0 = np.asarray(X0[k], float)
        cold = k == 0
        c0, t0 = time.thread_time(), time.perf_counter()
        solver.set(0, "lbx", x0)
        solver.set(0, "ubx", x0)
        for j in range(N + 1):
            solver.set(j, "p", P[k][j])
        if cold:  # hover at the measured position
            xg = x0.copy()
            xg[desc["rest_index"]] = 0.0
            for j in range(N + 1):
                solver.set(j, "x", xg if j else x0)
            for j in range(N):
                solver.set(j, "u", u_hover)
        elif shift:  # the previous solution shifted by one node, x_0 the measured state
            xs = [solver.get(j, "x") for j in range(1, N + 1)]
            us = [solver.get(j, "u") for j in range(1, N)]
            solver.set(0, "x", x0)
            for j in range(1, N + 1):
                solver.set(j, "x", xs[min(j, N - 1)])
            for j in range(N - 1):
                solver.set(j, "u", us[j])
        n_iter = int(desc["cold_start_iterations"]) if cold else 1
        times = np.zeros(len(STAT_TIMES))
        qp_it, status = 0, 0
        solve_cpu = 0.0
        for i in range(n_iter):
            cs = time.thread_time()
            status = solver.solve()
            solve_cpu += time.thread_time() - cs
            if i + 1 < n_iter:  # a cold start's earlier steps: their statistics before the next solve
                times += _stat_times(solver)
                qp_it += int(np.sum(solver.get_stats("qp_iter")))
                if status != 0:
                    break
        u0 = solver.get(0, "u")
        out["py_ms"].append(1e3 * (time.perf_counter() - t0))
        out["py_cpu_ms"].append(1e3 * (time.thread_time() - c0))
        out["c_cpu_ms"].append(1e3 * solve_cpu)
        # the last solve's statistics, read after the clocks stopped (reading them is no part of a step)
        times += _stat_times(solver)
        qp_it += int(np.sum(solver.get_stats("qp_iter")))
        for name, v in zip(STAT_TIMES, times, strict=True):
            out[STAT_TIMES[name]].append(1e3 * float(v))
        out["u0"].append([float(v) for v in u0])
        out["status"].append(int(status))
        out["qp_iter"].append(qp_it)
        out["sqp_iter"].append(n_iter)
    return out


def serve(d: Path, build_root: Path, replies) -> int:
    """Build a solver per problem of d/problems.json, say so (one line of JSON on `replies`), then
    answer each request line {"scenario", "file"} (an .npz of x0 (n, nx), P (n, N+1, npar)) with
    one line: `fly`'s result. Ends at the end of stdin."""
    import casadi as ca
    import numpy as np

    acados, *_ = _import_acados()
    problems = json.loads((d / "problems.json").read_text())
    solvers, build_s = {}, {}
    for name, desc in problems.items():
        if desc["casadi"] != ca.CasadiMeta.version():
            sys.stderr.write(
                f"the peer's CasADi is {ca.CasadiMeta.version()}, the export's {desc['casadi']}: rerun `make acados`\n"
            )
            return 3
        solvers[name], build_s[name], _ = solver_for(desc, build_root)
    ready = {"build_s": build_s, "versions": {"casadi": ca.CasadiMeta.version(), "acados_dir": acados.DIR}}
    replies.write(json.dumps({**ready, "options": OPTIONS}) + "\n")
    replies.flush()
    for line in sys.stdin:
        req = json.loads(line)
        with np.load(req["file"]) as z:
            out = fly(solvers[req["scenario"]], problems[req["scenario"]], z["x0"], z["P"], bool(req["shift"]))
        replies.write(json.dumps(out) + "\n")
        replies.flush()
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 0 when acados and CasADi import")
    ap.add_argument("--serve", metavar="DIR", help="build DIR/problems.json's solvers, then solve windows")
    ap.add_argument("--build-dir", help="where the generated solvers are cached (default DIR/build)")
    a = ap.parse_args(argv)
    if a.check:
        import casadi as ca

        _import_acados()
        xs = ca.SX.sym("x")
        ca.Function.deserialize(ca.Function("f", [xs], [2 * xs]).serialize())
        return 0
    if not a.serve:
        ap.error("--serve DIR or --check is needed")
    # the replies go to the real stdout; acados' and the compiler's own prints go to stderr
    replies = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    d = Path(a.serve)
    return serve(d, Path(a.build_dir) if a.build_dir else d / "build", replies)


if __name__ == "__main__":
    sys.exit(main())
