"""The measurements of `recon bench` (see sandbox/bench/__init__.py): latency and agreement of each
NMPC solver configuration on the recorded states, the closed loop, the build, and the scaling
study (latency against the number of POIs and the horizon)."""

from __future__ import annotations

import functools
import math
import resource
import sys
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.bench.states import STATES_PATH, ProgressFn, Segment, load_states

#: The solver configurations: label -> (NMPCSettings changes, what it is). The first is the
#: reference every ratio and agreement is measured against.
CONFIGS: dict[str, tuple[dict[str, Any], str]] = {
    "ipopt": ({"solver": "ipopt"}, "IPOPT on the full NLP each step (reference; nlpsol, Euler Hessian, warm start)"),
    "ipopt-per-ms": (
        {"solver": "ipopt", "objective_scale": "per-ms"},
        "IPOPT with the older objective scaling (divided by horizon / Ts only)",
    ),
    "rti-hpipm": (
        {"solver": "rti-hpipm"},
        "RTI, HPIPM via CasADi's conic, compiled stage function, d eliminated, grouped slacks",
    ),
    "rti-hpipm-plain": (
        {"solver": "rti-hpipm", "rti_slacks": "per-bound", "rti_eliminate_d": False},
        "RTI, HPIPM on the NLP's own variables (d as states, one slack per soft bound)",
    ),
    "rti-hpipm-vm": (
        {"solver": "rti-hpipm", "compile_stage": False},
        "rti-hpipm without compilation (CasADi's virtual machine)",
    ),
    "sqp2-hpipm": ({"solver": "rti-hpipm", "sqp_iterations": 2}, "two SQP steps per control period"),
    "rti-hpipm-direct": (
        {"solver": "rti-hpipm-direct"},
        "default: RTI, HPIPM called directly (ctypes), native soft constraints, d eliminated",
    ),
    "rti-hpipm-x0box": (
        {"solver": "rti-hpipm-direct", "qp_x0": "box"},
        "the default with x_0 a QP state pinned by a box (lbx_0 = ubx_0 = x_0), the form before x_0 was embedded",
    ),
    "rti-qp-heats-10": (
        {"solver": "rti-hpipm-direct", "qp_heats": 10},
        "the default with 10 heat slots in the QP at any POI count, the others an affine cost (heat_condensing)",
    ),
    "rti-full-qp": (
        {"solver": "rti-hpipm-direct", "qp_heats": 0},
        "the default with every heat in the QP at any POI count (the exact RTI; the default's QP up to 10 POIs)",
    ),
    "rti-osqp": ({"solver": "rti-osqp"}, "RTI with OSQP (sparse ADMM) on the same QP"),
    "rti-qrqp": ({"solver": "rti-qrqp"}, "RTI with qrqp (CasADi's sparse active set) on the same QP"),
}
#: rti-osqp and rti-qrqp are left out by default: they fail on this QP (docs/speed.md) and take seconds a step
DEFAULT_CONFIGS = (
    "ipopt",
    "ipopt-per-ms",
    "rti-hpipm",
    "rti-hpipm-plain",
    "rti-hpipm-vm",
    "rti-hpipm-direct",
    "sqp2-hpipm",
)
QUICK_CONFIGS = ("ipopt", "rti-hpipm-direct")
REFERENCE = "ipopt"


# ================================================================================================
# Measurements
# ================================================================================================
@dataclass
class ConfigResult:
    label: str
    description: str
    settings: dict[str, Any]
    build_s: float = math.nan
    compiled: bool | None = None
    compiled_from_cache: bool | None = None
    solver_used: str | None = None  # NMPC.solver_used: what was built for settings.solver
    rss_increase_mb: float = math.nan  # resident memory growth over this configuration's build
    py_peak_mb: float = math.nan  # tracemalloc peak during the build
    latency_ms: list[float] = field(default_factory=list)  # warm steps
    cold_ms: list[float] = field(default_factory=list)  # each segment's first step
    # the warm steps' thread CPU time: on a shared machine it moves less with the load than the
    # wall time (preemption is not counted; cache and core sharing still are)
    cpu_ms: list[float] = field(default_factory=list)
    failures: int = 0
    u0: list[list[float]] = field(default_factory=list)  # per state (all steps, in order)
    objective: list[float] = field(default_factory=list)
    closed_loop: dict[str, Any] | None = None
    error: str | None = None

    def latency_stats(self) -> dict[str, float]:
        a = np.asarray(self.latency_ms)
        if a.size == 0:
            return {"median_ms": math.nan, "p95_ms": math.nan, "max_ms": math.nan, "n_steps": 0}
        return {
            "median_ms": float(np.median(a)),
            "p95_ms": float(np.percentile(a, 95)),
            "max_ms": float(a.max()),
            "n_steps": int(a.size),
            "cpu_median_ms": float(np.median(self.cpu_ms)) if self.cpu_ms else math.nan,
            "cpu_p95_ms": float(np.percentile(self.cpu_ms, 95)) if self.cpu_ms else math.nan,
        }


def _rss_mb() -> float:
    """The process's peak resident memory so far, MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


def _rss_now_mb() -> float:
    """The process's resident memory now, MB (the peak where /proc is missing)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
        return pages * resource.getpagesize() / 2**20
    except (OSError, ValueError, IndexError):
        return _rss_mb()


class _ConfigRun:
    """One configuration's controller and its measurements, fed one recorded window at a time
    (so that `bench` can interleave the configurations: a change of the machine's load during a
    run then hits every configuration alike, and the ratios stay meaningful)."""

    def __init__(self, label: str, changes: dict[str, Any], description: str, cache_dir: str | None):
        from sandbox.control.nmpc import NMPC

        settings = dict(changes)
        if cache_dir is not None and settings.get("solver", "rti-hpipm") != "ipopt":
            settings["cache_dir"] = cache_dir
        self.res = ConfigResult(label, description, dict(changes))
        self.ctrl = NMPC(**settings)
        self.built = False

    def window(
        self, seg: Segment, scenario, steps_per_segment: int | None, progress: Callable[[], None] | None = None
    ) -> None:
        res, ctrl = self.res, self.ctrl
        if not self.built:  # the first reset builds the problem: time and memory of the build
            rss0 = _rss_now_mb()
            tracemalloc.start()
            t0 = time.perf_counter()
            ctrl.reset(scenario)
            res.build_s = time.perf_counter() - t0
            res.py_peak_mb = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
            res.rss_increase_mb = _rss_now_mb() - rss0
            res.solver_used = ctrl.solver_used
            if ctrl.rti is not None:
                res.compiled, res.compiled_from_cache = ctrl.rti.compiled, ctrl.rti.compile_cached
            self.built = True
        else:
            ctrl.reset(scenario)
        for i, obs in enumerate(seg.observations(steps_per_segment)):
            c0, t0 = time.thread_time(), time.perf_counter()
            u = ctrl.act(obs)
            ms = 1e3 * (time.perf_counter() - t0)
            (res.cold_ms if i == 0 else res.latency_ms).append(ms)
            if i:
                res.cpu_ms.append(1e3 * (time.thread_time() - c0))
            res.failures += bool(ctrl.info.fallback)
            res.u0.append([float(v) for v in u])
            res.objective.append(float(ctrl.info.extra.get("objective", math.nan)))
            if progress:
                progress()


def measure_config(
    label: str,
    changes: dict[str, Any],
    description: str,
    segments: list[Segment],
    steps_per_segment: int | None,
    cache_dir: str | None,
    progress: Callable[[], None] | None = None,
) -> ConfigResult:
    """Latency, agreement data and build figures of one configuration on the recorded states."""
    from sandbox.scenario import load_scenario

    run = _ConfigRun(label, changes, description, cache_dir)
    scenarios: dict[str, Any] = {}
    for seg in segments:
        run.window(seg, scenarios.setdefault(seg.scenario, load_scenario(seg.scenario)), steps_per_segment, progress)
    return run.res


def closed_loop(
    changes: dict[str, Any], duration_s: float, scenario: str = "conglomerate", cache_dir: str | None = None
) -> dict[str, Any]:
    """One closed loop (plant, sensors, heat, NMPC, logging): wall time, RTF, heat, fallbacks, the
    bounds broken and the run's verdict (sandbox/verdict.py)."""
    from sandbox.control.nmpc import NMPC
    from sandbox.loop import run
    from sandbox.metrics import constraint_table, mean_summed_heat
    from sandbox.scenario import load_scenario
    from sandbox.verdict import verdict

    settings = dict(changes)
    if cache_dir is not None and settings.get("solver", "rti-hpipm") != "ipopt":
        settings["cache_dir"] = cache_dir
    sc = load_scenario(scenario)
    ctrl = NMPC(**settings)
    t0 = time.perf_counter()
    data = run(sc, ctrl, duration_s)
    wall = time.perf_counter() - t0
    st = data.solve_time_s[:-1] * 1e3
    broken = [row.name for row in constraint_table(data) if not row.holds]
    sim_s = float(data.meta["duration_s"])
    return {
        "scenario": scenario,
        "duration_s": sim_s,
        "wall_s": wall,
        "rtf": sim_s / wall,
        "mean_summed_heat": float(mean_summed_heat(data)),
        "fallbacks": int(data.fallback.sum()),
        "bounds_broken": broken,
        "verdict": verdict(data).as_dict(),
        "solve_median_ms": float(np.median(st)),
        "solve_p95_ms": float(np.percentile(st, 95)),
        "solve_max_ms": float(st.max()),
    }


def agreement(res: ConfigResult, ref: ConfigResult) -> dict[str, float]:
    """First-input and relative cost differences to the reference, over the common states."""
    n = min(len(res.u0), len(ref.u0))
    if n == 0:
        return {"du0_max": math.nan, "du0_median": math.nan, "dcost_rel_max": math.nan, "dcost_rel_median": math.nan}
    du = np.abs(np.asarray(res.u0[:n]) - np.asarray(ref.u0[:n])).max(axis=1)
    a, b = np.asarray(res.objective[:n]), np.asarray(ref.objective[:n])
    rel = np.abs(a - b) / np.maximum(np.abs(b), 1e-12)
    return {
        "du0_max": float(np.nanmax(du)),
        "du0_median": float(np.nanmedian(du)),
        "dcost_rel_max": float(np.nanmax(rel)),
        "dcost_rel_median": float(np.nanmedian(rel)),
    }


def bench(
    configs=DEFAULT_CONFIGS,
    states_path: str | Path = STATES_PATH,
    steps_per_segment: int | None = None,
    closed_loop_s: float | None = 120.0,
    cache_dir: str | None = None,
    progress: ProgressFn | None = None,
) -> dict[str, Any]:
    """Run the benchmark; returns the JSON-able result (see `format_table`)."""
    configs = list(configs)
    unknown = [c for c in configs if c not in CONFIGS]
    if unknown:
        raise ValueError(f"unknown bench configuration(s) {', '.join(unknown)}; choose from: {', '.join(CONFIGS)}")
    if REFERENCE not in configs:
        configs.insert(0, REFERENCE)  # ratios and agreement need the reference in the same run
    segments = load_states(states_path)
    n_states = sum(len(s.t_s) if steps_per_segment is None else min(steps_per_segment, len(s.t_s)) for s in segments)
    total = len(configs) * (n_states + (1 if closed_loop_s else 0))
    done = [0]

    def tick(what: str) -> None:
        done[0] += 1
        if progress:
            progress(done[0], total, what)

    # Latency on the recorded states, interleaved: window by window, every configuration in
    # turn (the order rotated each window), so that load changes hit all configurations alike.
    from sandbox.scenario import load_scenario

    results: dict[str, ConfigResult] = {}
    runs: dict[str, _ConfigRun] = {}
    for label in configs:
        changes, description = CONFIGS[label]
        try:
            runs[label] = _ConfigRun(label, changes, description, cache_dir)
            results[label] = runs[label].res
        # one configuration failing to build (CasADi, the compiler, a setting, a bug) must not lose
        # the others' measurements: the error is kept and reported in its row of the table
        except Exception as exc:  # noqa: BLE001
            results[label] = ConfigResult(label, description, dict(changes), error=f"{type(exc).__name__}: {exc}")
    scenarios: dict[str, Any] = {}
    for k, seg in enumerate(segments):
        sc = scenarios.setdefault(seg.scenario, load_scenario(seg.scenario))
        order = list(runs)[k % max(len(runs), 1) :] + list(runs)[: k % max(len(runs), 1)]
        for label in order:
            if results[label].error is not None:
                continue
            try:
                runs[label].window(seg, sc, steps_per_segment, functools.partial(tick, f"{label}: states"))
            except Exception as exc:  # noqa: BLE001 - as above (e.g. a build failing on the first window)
                results[label].error = f"{type(exc).__name__}: {exc}"
    for label in configs:
        if closed_loop_s and results[label].error is None:
            results[label].closed_loop = closed_loop(CONFIGS[label][0], closed_loop_s, cache_dir=cache_dir)
        if closed_loop_s:
            tick(f"{label}: closed loop")

    ref = results[REFERENCE]
    ref_med = ref.latency_stats()["median_ms"]
    ref_heat = (ref.closed_loop or {}).get("mean_summed_heat", math.nan)
    out_cfgs = []
    for label, r in results.items():
        lat = r.latency_stats()
        row: dict[str, Any] = {
            "label": label,
            "description": r.description,
            "settings": r.settings,
            "error": r.error,
            "latency": lat,
            "cold_start_ms": (float(np.median(r.cold_ms)) if r.cold_ms else math.nan),
            "speedup_vs_ipopt": ref_med / lat["median_ms"] if lat["n_steps"] else math.nan,
            "cpu_speedup_vs_ipopt": ref.latency_stats()["cpu_median_ms"] / lat["cpu_median_ms"]
            if lat["n_steps"]
            else math.nan,
            "agreement": agreement(r, ref),
            "failures": r.failures,
            "solver_used": r.solver_used,
            "build": {
                "build_s": r.build_s,
                "compiled": r.compiled,
                "compiled_from_cache": r.compiled_from_cache,
                "rss_increase_mb": r.rss_increase_mb,
                "python_peak_mb": r.py_peak_mb,
            },
            "closed_loop": r.closed_loop,
        }
        if r.closed_loop and math.isfinite(ref_heat):
            r.closed_loop["heat_vs_ipopt"] = r.closed_loop["mean_summed_heat"] / ref_heat - 1.0  # row's dict
        out_cfgs.append(row)
    return {
        "reference": REFERENCE,
        "states": str(states_path),
        "n_states": n_states,
        "n_segments": len(segments),
        "closed_loop_s": closed_loop_s,
        "peak_rss_mb": _rss_mb(),
        "configs": out_cfgs,
        "python": sys.version.split()[0],
        "casadi": _casadi_version(),
        "hpipm": _hpipm_description(),
        "compile_flags": _compile_flags(),
    }


def _compile_flags() -> str:
    from sandbox.control.nmpc_solvers import compiler_available, native_flags

    return " ".join(native_flags()) if compiler_available() else "none (no C compiler)"


def _hpipm_description() -> str:
    """Which HPIPM the direct binding used in this process (sandbox/control/hpipm_lib.py)."""
    from sandbox.control import hpipm_lib

    try:
        return hpipm_lib.describe()
    except (OSError, ValueError) as exc:
        return f"unavailable: {exc}"


def _casadi_version() -> str:
    import casadi

    # casadi's own __init__.pyi leaves out __version__, which its __init__.py sets at import
    return casadi.__version__  # type: ignore[attr-defined]


# ================================================================================================
# Scaling: latency against the number of POIs and the horizon
# ================================================================================================
SCALING_POIS = (5, 10, 20, 50, 100)
SCALING_STEPS = (15, 30, 60)


def scaled_scenario(n_pois: int, steps: int, seed: int = 0):
    """`conglomerate` with n_pois seeded random POIs and mpc.steps = steps (horizon kept at 1.5 s)."""
    import dataclasses

    from sandbox.params import override
    from sandbox.scenario import POI, load_scenario

    base = load_scenario("conglomerate")
    rng = np.random.default_rng(seed)
    lo, hi = 1.0, min(base.map_size_m) - 1.0
    pois = []
    for i in range(n_pois):
        x_m, y_m = rng.uniform(lo, hi, 2)  # drawn before xi0, POI by POI, as the seeds were recorded
        pois.append(POI(name=f"P{i + 1}", xy_m=(float(x_m), float(y_m)), xi0=float(rng.uniform(0.1, 0.4))))
    return dataclasses.replace(base, pois=tuple(pois), params=override(base.params, {"mpc.steps": int(steps)}))


#: the kinematic model's row of the scaling study (sandbox/model/kinematic.py): RTI with HPIPM
KINEMATIC = "kinematic-rti"


def _kinematic_latency(sc, seg, n_steps: int, cache_dir: str) -> dict[str, Any]:
    """RTI (HPIPM) on the kinematic model's OCP along the recorded motion: the solver's time only.
    `cache_dir` should start empty: the build is timed cold, then again from that cache."""
    from sandbox.control.nmpc import NMPC
    from sandbox.control.nmpc_solvers import RTISolver, compiler_available
    from sandbox.model.kinematic import kinematic_ocp

    builds = []
    for _ in range(2):  # cold, then from the cache the first build filled
        t0 = time.perf_counter()
        ocp, lay = kinematic_ocp(sc)
        rti = RTISolver(ocp, "hpipm", compiler_available(), cache_dir, 1e-6, 100)
        builds.append(time.perf_counter() - t0)
    p_poi, xi = NMPC.poi_vector(sc), sc.xi0()
    Z = U = None
    ms, fails = [], 0
    for i in range(min(n_steps, len(seg.t_s))):
        zeta0 = np.concatenate([seg.state[i, :3], seg.distances_m[i], xi])
        q = np.concatenate([p_poi, [seg.state[i, 5]]])  # rays frozen at the measured yaw
        if Z is None or U is None:  # set together: the first step
            Z, U, iters = np.repeat(zeta0[:, None], ocp.N + 1, axis=1), np.zeros((lay.N_INPUT, ocp.N)), 30
        else:  # the previous plan shifted by one node
            Z = np.concatenate([Z[:, 1:], Z[:, -1:]], axis=1)
            U, iters = np.concatenate([U[:, 1:], U[:, -1:]], axis=1), 1
        t1 = time.perf_counter()
        res = rti.iterate(zeta0, q, Z, U, iters)
        if i > 0:
            ms.append(1e3 * (time.perf_counter() - t1))
        fails += not res.ok
        if res.ok:
            Z, U = res.Z, res.U
    return {
        "nz": lay.size,
        "period_ms": 1e3 * ocp.model.dt_s,
        "build_cold_s": builds[0],
        "build_cached_s": builds[1],
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "failures": fails,
    }


#: issue 16's targets for the default NMPC on this machine (quiet): median ms per (POIs, N) and
#: the largest cold build, s, per POI count; `scaling_misses` lists the rows that miss them
SCALING_TARGET_CONFIG = "rti-hpipm-direct"
SCALING_TARGET_MEDIAN_MS = {(50, 30): 5.0, (100, 30): 12.0}
SCALING_TARGET_BUILD_S = {100: 5.0}


def scaling_misses(rows: list[dict[str, Any]]) -> list[str]:
    """The issue's targets (SCALING_TARGET_*) that the default's rows of `scaling` miss, one line
    each with the measured figure; rows of other configurations have no target."""
    missed = []
    for r in rows:
        if r["config"] != SCALING_TARGET_CONFIG:
            continue
        where = f"{r['config']} at {r['n_pois']} POIs, N = {r['steps']}"
        limit = SCALING_TARGET_MEDIAN_MS.get((r["n_pois"], r["steps"]))
        if limit is not None and not r["median_ms"] <= limit:
            missed.append(f"{where}: median {r['median_ms']:.1f} ms > {limit:g} ms")
        limit = SCALING_TARGET_BUILD_S.get(r["n_pois"])
        if limit is not None and not r["build_cold_s"] <= limit:
            missed.append(f"{where}: cold build {r['build_cold_s']:.1f} s > {limit:g} s")
    return missed


def scaling(
    configs=("ipopt", "rti-hpipm-direct", KINEMATIC),
    n_pois=SCALING_POIS,
    steps=SCALING_STEPS,
    n_steps: int = 12,
    cache_dir: str | None = None,
    progress: ProgressFn | None = None,
) -> list[dict[str, Any]]:
    """Per-step latency of each configuration on conglomerate's recorded motion, per POI count
    (horizon 30 steps) and per horizon length (5 POIs). Heats follow the scenario's POIs.
    `KINEMATIC` is the kinematic model's OCP (RTI, HPIPM; the solver's time, no NMPC.act).

    Each configuration is built twice: first with an empty compile cache (a temporary folder
    inside `cache_dir`, or the system's temporary folder; removed afterwards), `build_cold_s`,
    then from the cache that build filled, `build_cached_s` (NaN for IPOPT, which compiles
    nothing); the second controller is the one timed."""
    import tempfile

    from sandbox.control.base import Observation
    from sandbox.control.nmpc import NMPC

    seg = next(s for s in load_states() if s.scenario == "conglomerate")
    cases = [(n, 30) for n in n_pois] + [(5, N) for N in steps if N != 30]
    rows, total, done = [], len(cases) * len(configs), 0
    if cache_dir is not None:
        Path(cache_dir).mkdir(parents=True, exist_ok=True)
    for n, N in cases:
        sc = scaled_scenario(n, N)
        xi = sc.xi0()
        for label in configs:
            with tempfile.TemporaryDirectory(prefix="recon-cold-", dir=cache_dir) as cold:
                if label == KINEMATIC:
                    row = _kinematic_latency(sc, seg, n_steps, cold)
                    rows.append({"config": label, "n_pois": n, "steps": N, **row})
                    done += 1
                    if progress:
                        progress(done, total, f"{label} {n} POIs N={N}")
                    continue
                settings = dict(CONFIGS[label][0])
                compiles = settings.get("solver", "rti-hpipm") != "ipopt"
                if compiles:
                    settings["cache_dir"] = cold
                builds = []
                for _ in range(2 if compiles else 1):  # cold, then from the cache just filled
                    ctrl = NMPC(**settings)
                    t0 = time.perf_counter()
                    ctrl.reset(sc)
                    builds.append(time.perf_counter() - t0)
                ms, fails = [], 0
                for i in range(min(n_steps, len(seg.t_s))):
                    obs = Observation(float(seg.t_s[i]), seg.state[i], seg.distances_m[i], xi)
                    t1 = time.perf_counter()
                    ctrl.act(obs)
                    if i > 0:
                        ms.append(1e3 * (time.perf_counter() - t1))
                    fails += bool(ctrl.info.fallback)
            rows.append(
                {
                    "config": label,
                    "n_pois": n,
                    "steps": N,
                    "nz": ctrl.layout.size,
                    "period_ms": 1e3 * ctrl.ocp.model.dt_s if ctrl.ocp is not None else math.nan,
                    "solver_used": ctrl.solver_used,
                    # the heats kept as QP states (qp_heats; every heat for IPOPT and the full QP)
                    "qp_heats": int(getattr(ctrl.backend, "K", n)),
                    "heat_form": "expanded" if ctrl.ocp is None or ctrl.ocp.model.linearisation is None else "mapped",
                    "build_cold_s": builds[0],
                    "build_cached_s": builds[1] if compiles else math.nan,
                    "median_ms": float(np.median(ms)),
                    "p95_ms": float(np.percentile(ms, 95)),
                    "failures": fails,
                }
            )
            done += 1
            if progress:
                progress(done, total, f"{label} {n} POIs N={N}")
    return rows
