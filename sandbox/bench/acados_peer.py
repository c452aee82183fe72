"""acados as a peer of `recon bench` (`recon bench --peer acados`): the same OCP solved by acados'
SQP_RTI with PARTIAL_CONDENSING_HPIPM on the same recorded states, in the same bench run.

acados lives in an environment of its own (`make acados`: `.venv-acados`, git-ignored) because
the wheel that ships it, `comma-deps-acados`, installs a top-level `casadi` of its own that would
replace the project's (docs/speed.md). The peer environment gets the project's CasADi release over
it, so the CasADi functions exported here deserialise there unchanged.

What is shared with the peer, and how (this module, the main environment):

- the OCP of each scenario, from `NMPC(solver="rti-hpipm-direct")` (the default): the stage
  function F with the eliminated ray distances removed from the state exactly as the default
  does (they drive neither iota nor xi; `FrozenRays`), and the constraint function h (the rays'
  bounds rebuilt from the position, and the map's half-spaces), both as serialised CasADi
  functions; the costs, boxes, soft bounds and penalties as arrays;
- every solve's data as the default computed it (zeta_0, the stage parameters q, the half-space
  rows of each node), captured from the default's own backend call while it flies the recorded
  windows in order. So the peer solves the default's problem step for step, and agreement with
  IPOPT is measured as the bench measures it for the other solvers.

The runner (`sandbox/bench/acados_runner.py`, run with the peer environment's python) builds one
acados solver per problem (cached on disk under a hash of the description), flies the windows in
order (a window's first step cold: `cold_start_iterations` SQP_RTI steps from a hover guess, then
one per step from the shifted previous solution) and returns, per step, acados' own C time
(`time_tot`), the wall time through its Python interface (setting x_0 and the parameters, the
shift, the solve, reading the first input) and the first input.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from sandbox.bench.states import Segment

#: the peers `recon bench --peer` knows
PEERS = ("acados",)
#: the NMPC configuration whose OCP and per-solve data the peer is given
SOURCE_CONFIG = {"solver": "rti-hpipm-direct"}
#: where `make acados` puts the peer environment, relative to the project's root
PEER_VENV = ".venv-acados"
#: the default's HPIPM starts its barrier at mu0 = 10 (sandbox/control/hpipm_solver.py, `_hpipm`);
#: acados is given the same (its own default takes more QP iterations a step: docs/speed.md)
DEFAULT_MU0 = 10.0
#: acados' warm start in the measured runs: label -> shift (the previous solution shifted by one node
#: through the Python interface, as the default's guess) or not (the iterate acados keeps)
ACADOS_VARIANTS = {"acados": True, "acados unshifted": False}
INSTALL_HINT = "acados is not installed: run `make acados` (a separate .venv-acados; docs/speed.md)"


class PeerUnavailable(RuntimeError):
    """The peer's environment is missing or broken; the message says how to install it."""


def check_peer(name: str) -> str:
    """`name` if it is a known peer, else ValueError listing the allowed ones."""
    if name not in PEERS:
        raise ValueError(f"unknown --peer {name!r}; choose from: {', '.join(PEERS)}")
    return name


def peer_python() -> Path:
    """The peer environment's python: `$RECON_ACADOS_PYTHON`, else `.venv-acados/bin/python` beside
    the project's own virtualenv (or in the project's root)."""
    env = os.environ.get("RECON_ACADOS_PYTHON")
    if env:
        return Path(env)
    root = Path(__file__).resolve().parents[2]
    for base in (root, Path(sys.prefix).resolve().parent):
        p = base / PEER_VENV / "bin" / "python"
        if p.exists():
            return p
    return root / PEER_VENV / "bin" / "python"


def runner_path() -> Path:
    """The peer-side script (run with `peer_python()`)."""
    return Path(__file__).with_name("acados_runner.py")


def check_installed(python: Path | None = None) -> Path:
    """The peer's python when acados and CasADi import there; PeerUnavailable (INSTALL_HINT) else."""
    py = peer_python() if python is None else python
    if not py.exists():
        raise PeerUnavailable(f"{INSTALL_HINT} (no {py})")
    r = subprocess.run(
        [str(py), str(runner_path()), "--check"], capture_output=True, text=True, timeout=120, check=False
    )
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["no output"])[-1]
        raise PeerUnavailable(f"{INSTALL_HINT} ({py} --check failed: {last})")
    return py


# ================================================================================================
# The OCP, exported
# ================================================================================================
def describe_ocp(ctrl) -> dict[str, Any]:
    """The OCP of a reset `NMPC` in the form the runner builds acados' problem from.

    The acados state is x = zeta[keep] (the default's QP state: the eliminated ray distances
    removed); the stage parameters p = [q, d_0, (x_0, y_0), rows of the node (n_rows x 3)]; h(x, p)
    = [the bounded rays' d_i = d_i0 - [cos, sin](alpha_i + psi_ray) . (p - p_0), then each
    half-space's n_x x + n_y y - b] with soft bounds [lower, upper] and one slack per side, as the
    default's HPIPM (the exact L1 penalty rho, times the stage factor and the scale).
    """
    from sandbox.control.hpipm_solver import BIG
    from sandbox.model.layout import S

    ocp, rti = ctrl.ocp, ctrl.rti
    if rti is None:
        raise ValueError("describe_ocp needs an NMPC with a real-time-iteration backend (rti-hpipm-direct)")
    m, c, cost = ocp.model, ocp.constraints, ocp.cost
    keep = np.asarray(rti.keep, dtype=int)
    kpos = {int(i): p for p, i in enumerate(keep)}
    nx, nu, nz, N = len(keep), ocp.nu, ocp.nz, ocp.N
    lay = m.params
    nq = lay.size
    n_d = 0 if m.rays is None else len(m.rays.index)
    hs = c.halfspaces
    n_rows = 0 if hs is None else hs.n_rows
    npar = nq + n_d + 2 + 3 * n_rows

    x, u, p = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", npar)
    zeta = ca.SX.zeros(nz)
    for pos, i in enumerate(keep):
        zeta[int(i)] = x[pos]
    # the eliminated d enter F as 0: they drive neither iota nor xi (the default's premise, which
    # the agreement of the first inputs checks)
    f_disc = ca.Function("f_disc", [x, u, p], [m.F(zeta, u, p[:nq])[keep.tolist()]], ["x", "u", "p"], ["x_next"])

    # boxes and soft boxes on x (nodes 1..N), as the default's HPIPM sets them
    lo, hi = c.z_lo.copy(), c.z_hi.copy()
    soft_rho: dict[int, float] = {}
    d_rows = []  # (index into d, lower, upper, rho) of the eliminated rays' soft bounds
    for i, lo_i, hi_i, rho in zip(c.soft.index, c.soft.lower, c.soft.upper, c.soft.weight, strict=True):
        i = int(i)
        if i in kpos:
            soft_rho[i] = float(rho)
            lo[i], hi[i] = lo_i, hi_i
        else:
            assert m.rays is not None
            d_rows.append((int(np.flatnonzero(m.rays.index == i)[0]), lo_i, hi_i, float(rho)))
    bx = [int(i) for i in keep if np.isfinite(lo[i]) or np.isfinite(hi[i])]
    h_parts, h_lo, h_hi, h_rho = [], [], [], []
    if d_rows:
        assert m.rays is not None
        d0, p0 = p[nq : nq + n_d], p[nq + n_d : nq + n_d + 2]
        psi = p[lay.psi_ray]
        for j, lo_j, hi_j, rho in d_rows:
            a = float(m.rays.angles_rad[j])
            dxy = ca.vertcat(x[kpos[m.rays.x_index]] - p0[0], x[kpos[m.rays.y_index]] - p0[1])
            h_parts.append(d0[j] - (ca.cos(a + psi) * dxy[0] + ca.sin(a + psi) * dxy[1]))
            h_lo.append(lo_j)
            h_hi.append(hi_j)
            h_rho.append(rho)
    if hs is not None:
        rows = ca.reshape(p[nq + n_d + 2 :], 3, n_rows)  # row j: [n_x, n_y, b]
        xk, yk = x[kpos[hs.x_index]], x[kpos[hs.y_index]]
        for j in range(n_rows):
            h_parts.append(rows[0, j] * xk + rows[1, j] * yk - rows[2, j])
            h_lo.append(0.0)
            h_hi.append(np.inf)
            h_rho.append(hs.weight)
    h_fn = ca.Function("h", [x, p], [ca.vertcat(*h_parts) if h_parts else ca.SX.zeros(0)], ["x", "p"], ["h"])

    def fin(a):
        a = np.asarray(a, float)
        return np.clip(np.where(np.isfinite(a), a, np.sign(a) * BIG), -BIG, BIG).tolist()

    w, sc = cost.stage_factor, cost.scale
    return {
        "N": N,
        "nx": nx,
        "nu": nu,
        "npar": npar,
        "nq": nq,
        "n_d": n_d,
        "n_rows": n_rows,
        "keep": keep.tolist(),
        "f_disc": f_disc.serialize(),
        "h": h_fn.serialize(),
        "nh": len(h_parts),
        # LINEAR_LS on y = [x, u]: 0.5 ||y - yref||_W^2 is the default's Q, R (times 2: HPIPM's 1/2)
        "W": (2 * sc * w * np.concatenate([cost.q[keep], cost.r])).tolist(),
        "yref": np.concatenate([np.zeros(nx), cost.u_ref]).tolist(),
        "W_e": (2 * sc * cost.qf[keep]).tolist(),
        "idxbx": [kpos[i] for i in bx],
        "lbx": fin(lo[bx]),
        "ubx": fin(hi[bx]),
        "idxsbx": [pos for pos, i in enumerate(bx) if i in soft_rho],
        "z_sbx": [sc * w * soft_rho[i] for i in bx if i in soft_rho],
        "lh": fin(h_lo),
        "uh": fin(h_hi),
        "z_sh": [sc * w * r for r in h_rho],
        "lbu": fin(c.u_lo),
        "ubu": fin(c.u_hi),
        "u_hover": ctrl.u_hover.tolist(),
        # the hover guess of a cold start: these x entries (velocities and rates) at rest, as the default's
        "rest_index": [kpos[i] for i in range(int(S.VX), int(S.PSI_DOT) + 1)],
        "qp_tol": ctrl.settings.qp_tol,
        "qp_mu0": DEFAULT_MU0,
        "qp_iter_max": ctrl.settings.max_iter,
        "cold_start_iterations": ctrl.settings.cold_start_iterations,
        "psi_index_q": int(lay.psi_ray),
        "casadi": ca.CasadiMeta.version(),
    }


def stage_parameters(desc: dict[str, Any], zeta0: np.ndarray, q: np.ndarray, rows: np.ndarray | None, ctrl):
    """The acados parameters (N + 1, npar) of one solve: [q, d_0, (x_0, y_0), node k's rows]; node 0
    has no half-spaces in the OCP (inactive rows: 0 . p - INACTIVE_B_M >= 0 holds)."""
    from sandbox.model.ocp import INACTIVE_B_M

    N, nq, n_d, n_rows = desc["N"], desc["nq"], desc["n_d"], desc["n_rows"]
    P = np.zeros((N + 1, desc["npar"]))
    P[:, :nq] = q
    m = ctrl.ocp.model
    if n_d:
        P[:, nq : nq + n_d] = zeta0[m.rays.index]
        P[:, nq + n_d] = zeta0[m.rays.x_index]
        P[:, nq + n_d + 1] = zeta0[m.rays.y_index]
    if n_rows:
        R = np.zeros((N + 1, n_rows, 3))
        R[:, :, 2] = INACTIVE_B_M
        if rows is not None:
            R[1:] = rows
        P[:, nq + n_d + 2 :] = R.reshape(N + 1, 3 * n_rows)
    return P


class _Flyer:
    """One NMPC configuration fed recorded windows in order: per step its first input, wall and
    thread CPU time; with `spy`, every solve's problem data (zeta_0, q, half-spaces) as its backend
    was called with them, turned into acados' x_0 and parameters."""

    def __init__(self, settings: dict[str, Any], spy: bool):
        self.settings, self.spy = settings, spy
        self.ctrls: dict[str, Any] = {}

    def reset(self, scenario_name: str, scenario):
        from sandbox.control.nmpc import NMPC

        ctrl = self.ctrls.get(scenario_name)
        if ctrl is None:
            ctrl = self.ctrls[scenario_name] = NMPC(**self.settings)
        ctrl.reset(scenario)
        if self.spy and (ctrl.rti is None or ctrl.solver_used != SOURCE_CONFIG["solver"]):
            raise RuntimeError(
                f"the default stood in with {ctrl.solver_used!r} (no direct HPIPM binding on this CasADi): "
                "the acados peer needs rti-hpipm-direct's problem data"
            )
        return ctrl

    def fly(self, seg: Segment, scenario, steps: int | None, desc: dict[str, Any] | None = None) -> dict[str, Any]:
        ctrl = self.reset(seg.scenario, scenario)
        seen: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]] = []
        backend: Any = ctrl.backend
        if self.spy:
            inner = backend.solve

            def spy(zeta0, q, guess, rows=None, _inner=inner, _seen=seen):
                _seen.append((np.array(zeta0), np.array(q), None if rows is None else np.array(rows)))
                return _inner(zeta0, q, guess, rows)

            backend.solve = spy
        out: dict[str, list] = {"u0": [], "ms": [], "cpu_ms": [], "x0": [], "P": [], "fallback": []}
        try:
            for obs in seg.observations(steps):
                c0, t0 = time.thread_time(), time.perf_counter()
                u = ctrl.act(obs)
                out["ms"].append(1e3 * (time.perf_counter() - t0))
                out["cpu_ms"].append(1e3 * (time.thread_time() - c0))
                out["u0"].append(np.asarray(u, float))
                out["fallback"].append(bool(ctrl.info.fallback))
                if self.spy:
                    assert desc is not None
                    zeta0, q, rows = seen[-1]
                    out["x0"].append(zeta0[np.asarray(desc["keep"])])
                    out["P"].append(stage_parameters(desc, zeta0, q, rows, ctrl))
        finally:
            if self.spy:
                del backend.solve  # the instance attribute goes; the class's method is back
        return {k: np.array(v) for k, v in out.items()}


class _Runner:
    """The peer process (`acados_runner.py --serve DIR`): builds the solvers once, then solves one
    window per request (a line of JSON on its stdin naming an .npz; the reply is a line on its
    stdout)."""

    def __init__(self, py: Path, problems: dict[str, Any], tmp: Path, build_dir: Path):
        (tmp / "problems.json").write_text(json.dumps(problems))
        self.tmp, self.n = tmp, 0
        self.err = open(tmp / "runner.log", "w+")  # closed in close()
        cmd = [str(py), str(runner_path()), "--serve", str(tmp), "--build-dir", str(build_dir)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.err, text=True)
        self.ready = self._reply()

    def _reply(self) -> dict[str, Any]:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line:
            self.proc.wait(timeout=60)
            self.err.seek(0)
            tail = "\n".join(self.err.read().strip().splitlines()[-8:])
            raise RuntimeError(f"the acados runner failed (exit {self.proc.returncode}):\n{tail}")
        return json.loads(line)

    def solve(self, scenario: str, x0: np.ndarray, P: np.ndarray, shift: bool) -> dict[str, Any]:
        assert self.proc.stdin is not None
        path = self.tmp / f"window{self.n}.npz"
        self.n += 1
        np.savez(path, x0=x0, P=P)
        self.proc.stdin.write(json.dumps({"scenario": scenario, "file": str(path), "shift": shift}) + "\n")
        self.proc.stdin.flush()
        return self._reply()

    def close(self) -> None:
        if self.proc.poll() is None and self.proc.stdin is not None:
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.err.close()


# ================================================================================================
# The run
# ================================================================================================
def run_peer(
    segments: list[Segment],
    steps: int | None,
    cache_dir: str | None = None,
    python: Path | None = None,
    changes: dict[str, Any] | None = None,
    reference: bool = True,
) -> dict[str, Any]:
    """The default, acados (on the default's problem data of the same step) and, with `reference`,
    IPOPT, interleaved window by window on the recorded states (the order rotated each window, as
    the bench does, so that a change of the machine's load hits all alike). Returns acados' per-step
    times, the default's and IPOPT's beside them, and the first inputs' agreement (`changes`:
    NMPCSettings changes of the default whose problems acados solves).

    Raises PeerUnavailable when the peer environment is missing, RuntimeError when the runner
    fails (its last lines in the message)."""
    from sandbox.scenario import load_scenario

    py = check_installed(python)
    settings = {**SOURCE_CONFIG, **(changes or {})}
    if cache_dir is not None:
        settings["cache_dir"] = cache_dir
    default = _Flyer(settings, spy=True)
    ipopt = _Flyer({"solver": "ipopt"}, spy=False) if reference else None
    scenarios = {s.scenario: load_scenario(s.scenario) for s in segments}
    problems = {name: describe_ocp(default.reset(name, sc)) for name, sc in scenarios.items()}
    build_dir = Path(cache_dir or os.environ.get("RECON_CACHE_DIR") or Path.home() / ".cache" / "recon") / "acados"
    windows = []
    with tempfile.TemporaryDirectory(prefix="recon-acados-") as tmp:
        runner = _Runner(py, problems, Path(tmp), build_dir)
        try:
            for k, seg in enumerate(segments):
                sc, desc = scenarios[seg.scenario], problems[seg.scenario]
                w: dict[str, Any] = {"scenario": seg.scenario, "name": seg.name}
                # the peer needs the default's data of the window, so the default flies first; the
                # rotation moves IPOPT between them, or after both
                w["default"] = default.fly(seg, sc, steps, desc)
                order = [*ACADOS_VARIANTS, "ipopt"] if ipopt is not None else list(ACADOS_VARIANTS)
                order = order[k % len(order) :] + order[: k % len(order)]
                for who in order:
                    if who in ACADOS_VARIANTS:
                        x0, P = w["default"]["x0"], w["default"]["P"]
                        w[who] = runner.solve(seg.scenario, x0, P, ACADOS_VARIANTS[who])
                    elif ipopt is not None:
                        w["ipopt"] = ipopt.fly(seg, sc, steps)
                windows.append(w)
        finally:
            runner.close()
    return summarise(windows, runner.ready)


def _stats(a) -> dict[str, float]:
    a = np.asarray(a, float)
    if a.size == 0:
        return {"median_ms": math.nan, "p95_ms": math.nan, "max_ms": math.nan}
    return {"median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95)), "max_ms": float(a.max())}


def summarise(windows: list[dict[str, Any]], ready: dict[str, Any]) -> dict[str, Any]:
    """The peer's figures: warm steps only in the statistics (a window's first step is cold)."""

    def warm(who: str, field: str) -> list[float]:
        return [float(v) for w in windows if who in w for v in np.asarray(w[who][field])[1:]]

    def every(who: str, field: str) -> np.ndarray:
        return np.concatenate([np.asarray(w[who][field], float) for w in windows])

    def du0(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
        d = np.max(np.abs(a - b), axis=1)
        return {"max": float(d.max()), "median": float(np.median(d))}

    ud = every("default", "u0")
    ref = all("ipopt" in w for w in windows)
    ui = every("ipopt", "u0") if ref else None
    times: dict[str, dict[str, float]] = {}
    variants: dict[str, Any] = {}
    for v in ACADOS_VARIANTS:
        times[f"{v}: C (time_tot)"] = _stats(warm(v, "c_ms"))
        times[f"{v}: C, CPU"] = _stats(warm(v, "c_cpu_ms"))
        times[f"{v}:   linearisation"] = _stats(warm(v, "c_lin_ms"))
        times[f"{v}:   QP"] = _stats(warm(v, "c_qp_ms"))
        times[f"{v}: through Python"] = _stats(warm(v, "py_ms"))
        times[f"{v}: through Python, CPU"] = _stats(warm(v, "py_cpu_ms"))
        ua = every(v, "u0")
        variants[v] = {
            "shift": ACADOS_VARIANTS[v],
            "failures": int(sum(s != 0 for w in windows for s in w[v]["status"])),
            "qp_iter_mean": float(np.mean(warm(v, "qp_iter"))),
            "du0_default": du0(ua, ud),
            "du0_ipopt": du0(ua, ui) if ui is not None else None,
        }
    times["default"] = _stats(warm("default", "ms"))
    times["default, CPU"] = _stats(warm("default", "cpu_ms"))
    if ref:
        times["ipopt"] = _stats(warm("ipopt", "ms"))
        times["ipopt, CPU"] = _stats(warm("ipopt", "cpu_ms"))
    return {
        "peer": "acados",
        "versions": ready.get("versions", {}),
        "options": ready.get("options", {}),
        "build_s": ready.get("build_s"),
        "n_steps": len(warm("default", "ms")),
        "times": times,
        "variants": variants,
        "failures": int(sum(x["failures"] for x in variants.values())),
        "default_fallbacks": int(sum(bool(f) for w in windows for f in w["default"]["fallback"])),
        "du0_default_ipopt": du0(ud, ui) if ui is not None else None,
        "windows": [
            {
                "name": w["name"],
                **{v: w[v] for v in ACADOS_VARIANTS},
                "default_u0": np.asarray(w["default"]["u0"]).tolist(),
            }
            for w in windows
        ],
    }


def format_peer(peer: dict[str, Any]) -> str:
    """The peer's lines under the bench table: acados' C and Python times beside the default's and
    IPOPT's of the same interleaved windows, the ratios and the agreement."""
    t = peer["times"]
    lines = [
        (
            f"acados peer (interleaved with the default and IPOPT, window by window): SQP_RTI + "
            f"PARTIAL_CONDENSING_HPIPM, {peer['n_steps']} warm steps, {peer['failures']} failures"
        ),
        f"{'what':36s} {'median':>8s} {'p95':>8s} {'max':>8s}",
    ]
    lines += [f"{n:36s} {s['median_ms']:8.2f} {s['p95_ms']:8.2f} {s['max_ms']:8.1f}" for n, s in t.items()]
    d, dc = t["default"]["median_ms"], t["default, CPU"]["median_ms"]
    for v, info in peer["variants"].items():
        keys = ("C (time_tot)", "C, CPU", "through Python", "through Python, CPU")
        c, cc, py, pc = (t[f"{v}: {k}"]["median_ms"] for k in keys)
        lines.append(
            f"{v}: its median time / the default's (issue 16 asks >= 1.5): C {c / d:.2f} (CPU {cc / dc:.2f}), "
            f"through Python {py / d:.2f} (CPU {pc / dc:.2f}); {info['qp_iter_mean']:.2f} QP iterations a step"
        )
        agree = f"  first input against the default's: max {info['du0_default']['max']:.1e}, median "
        agree += f"{info['du0_default']['median']:.1e}"
        if info["du0_ipopt"] is not None:
            agree += f"; against IPOPT's: max {info['du0_ipopt']['max']:.1e}, median {info['du0_ipopt']['median']:.1e}"
        lines.append(agree)
    if peer["du0_default_ipopt"] is not None:
        di = peer["du0_default_ipopt"]
        lines.append(f"the default's first input against IPOPT's: max {di['max']:.1e}, median {di['median']:.1e}")
    if "ipopt" in t:
        lines.append(f"x ipopt (wall): default {t['ipopt']['median_ms'] / d:.1f}")
    return "\n".join(lines)


__all__ = [
    "PEERS",
    "INSTALL_HINT",
    "PeerUnavailable",
    "check_peer",
    "check_installed",
    "peer_python",
    "describe_ocp",
    "run_peer",
    "summarise",
    "format_peer",
]
