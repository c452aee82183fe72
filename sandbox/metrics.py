"""Numbers out of a run log: visits, heat, idleness, effort, clearance, bounds.

Every function reads a `RunData` (row k: the state and heat observed at t_k, the command held
from t_k to t_k+1; the last row is the final state with NaN commands). `patrol_metrics(run)`
returns all of them as one JSON-ready dict; `METRICS` names the scalar ones with units and
formulas (the comparison table's rows; docs/baselines.md explains each).

Definitions (T = t_end - t_0 is the run's length; trapezoid rule unless said otherwise):

- Visit: a POI is visited when the drone's planar distance to it drops below `radius_m` (default
  1 m); the visit is re-armed only once the drone has been farther than `rearm_m` (default
  1.5 m), so hovering on the edge of the circle counts once. A visit's time is the first row
  inside the circle.
- J = (1/T) * integral of sum_i xi_i dt (whole run); J_steady is the same over [t_cov, t_end],
  with t_cov the time of first full coverage (every POI visited at least once); NaN if never.
- Peak heat: max_t xi_i(t) per POI, and its max over POIs. Time at xi_max: the time each POI's
  heat spends at its bound, sum over rows of dt_k where xi_i(t_k) >= xi_max (1e-9 relative
  tolerance; the plant clips the heat there), summed over POIs.
- Revisit intervals of POI i: the differences of its consecutive visit times (complete
  intervals only). mean_revisit_interval_s is their mean, averaged over POIs with at least two
  visits ("average idleness" in the visit-averaged sense of Portugal & Rocha 2011: the
  idleness recorded at each visit, averaged over visits; a period-T_c patrol gives T_c);
  max_revisit_interval_s is the largest complete interval over POIs.
- Instantaneous idleness I_i(t) = t - (the last visit of i at or before t), with the run start
  counting as a visit of every POI (Machado et al. 2002). worst_idleness_s = max over i and t of
  I_i(t): the largest gap between consecutive events {t_0, visits, t_end}, so it includes the wait
  for the first visit and the censored wait after the last one, and a POI never visited scores T.
  time_avg_idleness_s = (1/N) sum_i (1/T) integral I_i(t) dt ("average idleness" in the
  time-averaged sense of Machado et al. 2002 and Chevaleyre 2004; a period-T_c patrol gives
  T_c / 2). The comparison table reports both, under these names.
- Weighted latency (Alamdari et al. 2014): max_i K_inc_i * worst_idleness_i, in s (K_inc is
  dimensionless).
- Path length: sum of ||p_{k+1} - p_k|| in 3-D; mean speed = path length / T.
- Control effort: integral of ||u_applied - u*||^2 dt with u* = [m g, 0, 0, 0] and u in
  [N, N m, N m, N m] (left rectangle rule over the held commands); in N^2 s. The thrust
  deviation dominates: torques are of order 1e-2 N m.
- Clearance: min_ray_distance_m = the smallest ray reading (what the bound d >= d_min sees);
  min_clearance_m = the smallest planar distance from the drone's centre to any obstacle box
  footprint that spans the drone's altitude (exact geometry, all directions; inf without
  obstacles).
- Parks: maximal stretches of rows where the drone's speed ||v|| is below `PARK_SPEED_M_S`
  (0.05 m/s) lasting more than `PARK_MIN_S` (5 s) over which the summed heat rises (its value
  at the stretch's end above its value at the start): the drone sits still while the POIs heat
  up. parks = their count, park_s = their total length, s.
- Solve time: median, 95th percentile and max of the wall time of controller.act, in ms.
- Constraint table: for every bound of Section IV, the worst value on the plant trajectory and
  whether it holds within the tolerance (a fraction of the bound's width, default 1%).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sandbox.geometry import Footprint, spans_altitude
from sandbox.log import RunData
from sandbox.model.layout import N_INPUT, S, U

DEFAULT_RADIUS_M = 1.0
DEFAULT_REARM_M = 1.5


# --- visits ----------------------------------------------------------------------------------


def visit_starts(t_s, dist_m, radius_m: float = DEFAULT_RADIUS_M, rearm_m: float = DEFAULT_REARM_M) -> list[float]:
    """The times (s) at which visits of one POI start, from its planar distance samples (m):
    the first sample with d < radius_m while armed; re-armed by a sample with d > rearm_m."""
    times, armed = [], True
    for t, d in zip(t_s, dist_m, strict=True):
        if armed and d < radius_m:
            times.append(float(t))
            armed = False
        elif not armed and d > rearm_m:
            armed = True
    return times


def visit_times(
    run: RunData, radius_m: float = DEFAULT_RADIUS_M, rearm_m: float = DEFAULT_REARM_M
) -> list[list[float]]:
    """For each POI, the times (s) at which a visit starts."""
    if rearm_m < radius_m:
        raise ValueError(f"rearm_m ({rearm_m}) must be at least radius_m ({radius_m})")
    xy = run.state[:, [S.X, S.Y]]
    return [
        visit_starts(run.t_s, np.linalg.norm(xy - np.asarray(p["xy_m"]), axis=1), radius_m, rearm_m)
        for p in run.meta["scenario"]["pois"]
    ]


def visit_sequence(visits: list[list[float]]) -> list[int]:
    """All visits of all POIs in time order, as POI indices."""
    events = sorted((t, i) for i, times in enumerate(visits) for t in times)
    return [i for _, i in events]


def coverage_time_s(visits: list[list[float]]) -> float:
    """Time of first full coverage: when the last POI gets its first visit (NaN if never)."""
    if not visits or any(not times for times in visits):
        return float("nan")
    return float(max(times[0] for times in visits))


def revisit_intervals_s(visits: list[list[float]]) -> list[np.ndarray]:
    """Per POI, the complete intervals between consecutive visits."""
    return [np.diff(np.asarray(times, dtype=float)) for times in visits]


def _gaps(times: list[float], t0: float, t_end: float) -> np.ndarray:
    """Gaps between consecutive events t0, visits, t_end (the run start counts as a visit)."""
    events = np.concatenate([[t0], np.asarray(times, dtype=float), [t_end]])
    return np.diff(events)


def worst_idleness_s(visits: list[list[float]], t0: float, t_end: float) -> np.ndarray:
    """Per POI, max over t of the instantaneous idleness (first wait and censored tail included)."""
    return np.array([_gaps(times, t0, t_end).max() for times in visits]) if visits else np.zeros(0)


def time_avg_idleness_s(visits: list[list[float]], t0: float, t_end: float) -> np.ndarray:
    """Per POI, (1/T) * integral of the instantaneous idleness: sum of gap^2 / 2 over T."""
    T = t_end - t0
    if T <= 0:
        return np.full(len(visits), np.nan)
    return np.array([np.sum(_gaps(times, t0, t_end) ** 2) / 2.0 / T for times in visits])


# --- heat ------------------------------------------------------------------------------------


def mean_summed_heat(run: RunData, t_from_s: float = 0.0) -> float:
    """(1/T) * integral of sum_i xi_i dt over [t_from_s, end]."""
    mask = run.t_s >= t_from_s
    t, total = run.t_s[mask], run.heat[mask].sum(axis=1)
    if len(t) < 2:
        return float("nan")
    return float(np.sum(0.5 * (total[1:] + total[:-1]) * np.diff(t)) / (t[-1] - t[0]))


PARK_SPEED_M_S = 0.05
PARK_MIN_S = 5.0


def parks(run: RunData, speed_m_s: float = PARK_SPEED_M_S, min_s: float = PARK_MIN_S) -> list[tuple[float, float]]:
    """(start, end) times, s, of the parks of a run (module docstring: still for more than min_s
    while the summed heat rises)."""
    t = np.asarray(run.t_s, float)
    slow = np.linalg.norm(run.state[:, S.VX : S.VZ + 1], axis=1) < speed_m_s
    total = run.heat.sum(axis=1)
    out = []
    k, n = 0, len(t)
    while k < n:
        if not slow[k]:
            k += 1
            continue
        j = k
        while j + 1 < n and slow[j + 1]:
            j += 1
        if t[j] - t[k] > min_s and total[j] > total[k]:
            out.append((float(t[k]), float(t[j])))
        k = j + 1
    return out


def xi_max_of(run: RunData) -> float:
    return float(run.meta.get("params", {}).get("heat", {}).get("xi_max", 1.0))


def time_at_max_s(run: RunData, xi_max: float | None = None) -> np.ndarray:
    """Per POI, the time its heat spends at xi_max: sum of dt_k over rows with xi_i(t_k) >= xi_max."""
    xi_max = xi_max_of(run) if xi_max is None else xi_max
    dt = np.diff(run.t_s)
    at_max = run.heat[:-1] >= xi_max * (1.0 - 1e-9)
    return (at_max * dt[:, None]).sum(axis=0)


# --- motion, effort, clearance, solver -------------------------------------------------------


def path_length_m(run: RunData) -> float:
    pos = run.state[:, [S.X, S.Y, S.Z]]
    return float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum())


def hover_input(run: RunData) -> np.ndarray:
    drone = run.meta["params"]["drone"]
    u = np.zeros(N_INPUT)
    u[U.FZ] = drone["mass_kg"] * drone["gravity_m_s2"]
    return u


def control_effort_n2_s(run: RunData) -> float:
    """Integral of ||u_applied - u*||^2 dt, u* = [m g, 0, 0, 0] (held commands, rows 0..N-2)."""
    du = run.u_applied[:-1] - hover_input(run)
    return float(np.sum(np.sum(du**2, axis=1) * np.diff(run.t_s)))


def min_clearance_m(run: RunData) -> float:
    """Smallest planar distance from the drone's centre to a box footprint spanning its altitude
    (sandbox.geometry: Euclidean distance, 0 inside; altitude band 0, ends included)."""
    pos = run.state[:, [S.X, S.Y, S.Z]]
    best = np.inf
    for obstacle in run.meta["scenario"].get("obstacles", []):
        for box in obstacle.get("boxes", []):
            rows = spans_altitude(box, pos[:, 2])
            if rows.any():
                best = min(best, float(np.min(Footprint.of_box(box).distance(pos[rows, :2]))))
    return best


def min_ray_distance_m(run: RunData) -> float:
    if run.distances_m.size == 0:
        return float("inf")
    return float(np.nanmin(run.distances_m))


def solve_time_stats_ms(run: RunData) -> dict[str, float]:
    st = run.solve_time_s[:-1] * 1e3
    st = st[np.isfinite(st)]
    if st.size == 0:
        return {"median": float("nan"), "p95": float("nan"), "max": float("nan")}
    return {"median": float(np.median(st)), "p95": float(np.percentile(st, 95)), "max": float(st.max())}


# --- bounds ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class BoundCheck:
    name: str
    lower: float
    upper: float
    worst_low: float
    worst_high: float
    tolerance: float

    @property
    def holds(self) -> bool:
        return self.worst_low >= self.lower - self.tolerance and self.worst_high <= self.upper + self.tolerance


#: The rows of `constraint_table` that bound the inputs (the rest bound the state, the rays and the heats).
INPUT_BOUNDS = ("tau_phi [N m]", "tau_theta [N m]", "tau_psi [N m]", "f_z [N]")


def _bound_rows(run: RunData) -> list[tuple[str, float, float, np.ndarray]]:
    """(name, lower, upper, values per row) of every bound of Section IV; the inputs' values
    have one row fewer (a log's last row has no command after it)."""
    b = run.meta["params"]["bounds"]
    x, u = run.state, run.u_applied[:-1]
    rows = [
        ("x [m]", *b["x_m"], x[:, S.X]),
        ("y [m]", *b["y_m"], x[:, S.Y]),
        ("z [m]", *b["z_m"], x[:, S.Z]),
        ("phi [rad]", -b["tilt_rad"], b["tilt_rad"], x[:, S.PHI]),
        ("theta [rad]", -b["tilt_rad"], b["tilt_rad"], x[:, S.THETA]),
        ("vx [m/s]", -b["vxy_m_s"], b["vxy_m_s"], x[:, S.VX]),
        ("vy [m/s]", -b["vxy_m_s"], b["vxy_m_s"], x[:, S.VY]),
        ("vz [m/s]", -b["vz_m_s"], b["vz_m_s"], x[:, S.VZ]),
        *[
            (f"{n} [rad/s]", -b["euler_rate_rad_s"], b["euler_rate_rad_s"], x[:, s])
            for n, s in (("phi_dot", S.PHI_DOT), ("theta_dot", S.THETA_DOT), ("psi_dot", S.PSI_DOT))
        ],
        (
            "d [m]",
            b["d_min_m"],
            np.inf,
            run.distances_m.min(axis=1) if run.distances_m.size else np.full(len(x), np.inf),
        ),
        ("xi", *b["xi"], run.heat),
        *[
            (f"{n} [N m]", -b["torque_n_m"], b["torque_n_m"], u[:, i])
            for n, i in (("tau_phi", U.TAU_PHI), ("tau_theta", U.TAU_THETA), ("tau_psi", U.TAU_PSI))
        ],
    ]
    fz_hi = (
        b["thrust_max_n"]
        if b["thrust_max_n"] is not None
        else 2 * run.meta["params"]["drone"]["mass_kg"] * run.meta["params"]["drone"]["gravity_m_s2"]
    )
    rows.append(("f_z [N]", b["thrust_min_n"], fz_hi, u[:, U.FZ]))
    return [(name, float(lo), float(hi), np.asarray(v, dtype=float)) for name, lo, hi, v in rows]


def _tolerance(lo: float, hi: float, rel_tol: float) -> float:
    width = (hi - lo) if np.isfinite(hi - lo) else abs(lo)
    return rel_tol * width


def constraint_table(run: RunData, rel_tol: float = 0.01) -> list[BoundCheck]:
    """Worst plant values against every bound of Section IV (tolerance: rel_tol of the bound's size)."""
    table = []
    for name, lo, hi, values in _bound_rows(run):
        v = values.ravel()
        worst_low = float(np.nanmin(v)) if v.size else math.inf
        worst_high = float(np.nanmax(v)) if v.size else -math.inf
        table.append(BoundCheck(name, lo, hi, worst_low, worst_high, _tolerance(lo, hi, rel_tol)))
    return table


def state_bounds_by_row(run: RunData, rel_tol: float = 0.01) -> tuple[list[str], np.ndarray]:
    """Which bound of the state, the rays and the heats (the rows of `constraint_table` but
    INPUT_BOUNDS) holds at each row of the log, with constraint_table's tolerance.

    Returns
    -------
    names : list of str
        The bounds, as named in constraint_table.
    holds : numpy.ndarray
        (rows, len(names)) bool; NaN values do not hold.
    """
    names, cols = [], []
    for name, lo, hi, values in _bound_rows(run):
        if name in INPUT_BOUNDS:
            continue
        tol = _tolerance(lo, hi, rel_tol)
        v = values.reshape(len(values), -1)
        with np.errstate(invalid="ignore"):
            ok = np.all((v >= lo - tol) & (v <= hi + tol), axis=1)
        names.append(name)
        cols.append(ok)
    return names, np.stack(cols, axis=1) if cols else np.zeros((len(run.t_s), 0), dtype=bool)


def broken_bounds(run: RunData, rel_tol: float = 0.01) -> list[str]:
    """Names of the bounds of `constraint_table` that do not hold."""
    return [row.name for row in constraint_table(run, rel_tol) if not row.holds]


# --- everything at once ----------------------------------------------------------------------


@dataclass(frozen=True)
class Metric:
    """One scalar of `patrol_metrics`: its key, a table label with unit, and which way is better."""

    key: str
    label: str
    better: str  # "lower", "higher" or "" (descriptive)
    formula: str


#: The scalar metrics, in table order.
METRICS: tuple[Metric, ...] = (
    Metric("J", "J, whole run", "lower", "(1/T) int sum_i xi_i dt"),
    Metric("J_steady", "J, after full coverage", "lower", "same over [t_cov, t_end]"),
    Metric("peak_heat", "peak heat", "lower", "max_i max_t xi_i"),
    Metric("time_at_max_s", "time at xi_max, summed over POIs [s]", "lower", "sum_i time with xi_i = xi_max"),
    Metric("visits_min", "visits of the least-visited POI", "higher", "min_i visits_i"),
    Metric("visits_total", "visits, all POIs", "higher", "sum_i visits_i"),
    Metric("coverage_time_s", "time to full coverage [s]", "lower", "max_i first visit_i"),
    Metric("mean_revisit_interval_s", "mean revisit interval [s]", "lower", "mean_i mean of intervals_i"),
    Metric("max_revisit_interval_s", "max revisit interval [s]", "lower", "max_i max of intervals_i"),
    Metric("worst_idleness_s", "worst idleness [s]", "lower", "max_i,t I_i(t), from t0, censored tail"),
    Metric("time_avg_idleness_s", "time-averaged idleness [s]", "lower", "mean_i (1/T) int I_i dt"),
    Metric("weighted_latency_s", "weighted latency [s]", "lower", "max_i K_inc_i worst_idleness_i"),
    Metric("path_length_m", "path length [m]", "", "sum ||dp||"),
    Metric("mean_speed_m_s", "mean speed [m/s]", "", "path length / T"),
    Metric("control_effort_n2_s", "control effort [N^2 s]", "lower", "int ||u - u*||^2 dt"),
    Metric("min_ray_distance_m", "min ray distance [m]", "higher", "min_k,j d_j(t_k)"),
    Metric("min_clearance_m", "min obstacle clearance [m]", "higher", "min_k dist(p_k, boxes)"),
    Metric("solve_ms_median", "solve time median [ms]", "lower", "median of act() wall time"),
    Metric("solve_ms_p95", "solve time p95 [ms]", "lower", "95th percentile"),
    Metric("solve_ms_max", "solve time max [ms]", "lower", "max"),
    Metric("fallbacks", "fallbacks", "lower", "steps flagged fallback"),
    Metric("contact_steps", "contact steps", "lower", "steps with any contact"),
    Metric("bounds_broken", "bounds broken", "lower", "rows of constraint_table that fail"),
)


def patrol_metrics(
    run: RunData, radius_m: float = DEFAULT_RADIUS_M, rearm_m: float = DEFAULT_REARM_M
) -> dict[str, Any]:
    """Every metric of the module for one run: the scalars of METRICS plus a "per_poi" table.

    Non-finite values stay float NaN / inf here; `jsonable` turns them into null for JSON.
    """
    t0, t_end = float(run.t_s[0]), float(run.t_s[-1])
    T = t_end - t0
    visits = visit_times(run, radius_m, rearm_m)
    names = run.poi_names
    k_inc = np.array([p.get("k_inc", 1.0) for p in run.meta["scenario"]["pois"]], dtype=float)
    t_cov = coverage_time_s(visits)
    intervals = revisit_intervals_s(visits)
    worst = worst_idleness_s(visits, t0, t_end)
    tavg = time_avg_idleness_s(visits, t0, t_end)
    peaks = run.heat.max(axis=0)
    at_max = time_at_max_s(run)
    mean_iv = [float(iv.mean()) for iv in intervals if iv.size]
    max_iv = [float(iv.max()) for iv in intervals if iv.size]
    solve = solve_time_stats_ms(run)
    length = path_length_m(run)
    broken = broken_bounds(run)
    out: dict[str, Any] = {
        "duration_s": T,
        "visit_radius_m": radius_m,
        "rearm_m": rearm_m,
        "J": mean_summed_heat(run),
        "J_steady": mean_summed_heat(run, t_cov) if np.isfinite(t_cov) else float("nan"),
        "peak_heat": float(peaks.max()) if peaks.size else float("nan"),
        "time_at_max_s": float(at_max.sum()),
        "visits_min": int(min(len(v) for v in visits)) if visits else 0,
        "visits_total": int(sum(len(v) for v in visits)),
        "coverage_time_s": t_cov,
        "mean_revisit_interval_s": float(np.mean(mean_iv)) if mean_iv else float("nan"),
        "max_revisit_interval_s": float(np.max(max_iv)) if max_iv else float("nan"),
        "worst_idleness_s": float(worst.max()) if worst.size else float("nan"),
        "time_avg_idleness_s": float(tavg.mean()) if tavg.size else float("nan"),
        "weighted_latency_s": float(np.max(k_inc * worst)) if worst.size else float("nan"),
        "path_length_m": length,
        "mean_speed_m_s": length / T if T > 0 else float("nan"),
        "control_effort_n2_s": control_effort_n2_s(run),
        "min_ray_distance_m": min_ray_distance_m(run),
        "min_clearance_m": min_clearance_m(run),
        "solve_ms_median": solve["median"],
        "solve_ms_p95": solve["p95"],
        "solve_ms_max": solve["max"],
        "parks": len(park_list := parks(run)),
        "park_s": float(sum(b - a for a, b in park_list)),
        "fallbacks": int(np.sum(run.fallback)),
        "contact_steps": int(np.sum(run.contact)),
        "bounds_broken": len(broken),
        "bounds_broken_names": broken,
        "visit_sequence": [names[i] for i in visit_sequence(visits)],
        "per_poi": {
            name: {
                "visits": len(visits[i]),
                "visit_times_s": visits[i],
                "first_visit_s": visits[i][0] if visits[i] else float("nan"),
                "mean_revisit_interval_s": float(intervals[i].mean()) if intervals[i].size else float("nan"),
                "max_revisit_interval_s": float(intervals[i].max()) if intervals[i].size else float("nan"),
                "worst_idleness_s": float(worst[i]),
                "time_avg_idleness_s": float(tavg[i]),
                "peak_heat": float(peaks[i]),
                "time_at_max_s": float(at_max[i]),
                "k_inc": float(k_inc[i]),
            }
            for i, name in enumerate(names)
        },
    }
    return out


def jsonable(value: Any) -> Any:
    """Copy of a metrics structure with NaN / inf as None and numpy scalars as Python numbers."""
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    return value


def format_value(value: Any, digits: int = 3) -> str:
    """A metric value for a table: integers plain, floats to `digits` significant figures."""
    if value is None:
        return "-"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    value = float(value)
    if math.isnan(value):
        return "-"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return f"{value:.{digits}g}"


def summary_lines(metrics: dict[str, Any]) -> list[str]:
    """The scalar metrics, one per line (for the run summary)."""
    return [f"  {m.label:<40}{format_value(metrics.get(m.key))}" for m in METRICS]
