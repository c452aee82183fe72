"""The paper's claims, measured on run logs, in three tables a reviewer can read side by side.

- ``paper``: one row per statement of the paper's Section IV, quoting the sentence, stating the
  check and the figure measured on the run; a row that does not hold says "no".
- ``engineering``: what every run must satisfy for its figures to mean anything (the bounds of
  Section IV on the plant, no solver fallback, the run's verdict); the paper states the bounds
  too, but they are checks of the implementation, not of the behaviour the paper reports.
- ``beyond``: checks of this sandbox that the paper does not make (the arena's visit ordering by
  K_inc comes from its future-work discussion, not from its results).

Shared definitions (the numbers are the paper's or follow from it; none is chosen so a row holds):
- visited: planar distance below `VISIT_RADIUS_M` (1 m), re-armed beyond `REARM_M` (1.5 m)
  (sandbox.metrics.visit_times);
- the NMPC objective J: the controller's logged cost (the paper's "cost function", Figs. 5c,
  6c, 9, 11, 12c); for a controller that logs none, the summed heat sum_i xi_i stands in and the
  row says so. The two are different quantities and are named differently everywhere;
- a start transient of `START_TRANSIENT_S` is excluded wherever "the minimum" of J is read
  (the altitude term settles in about 1 s: 500 (1.8^2 - 1.5^2) = 495 of J).

The obstacle's "longer than in free space" row needs a second run: the obstacle scenario's POIs
flown without the box (`free_space_scenario`); `check_run(run, free_run=...)` takes it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from sandbox.log import RunData
from sandbox.metrics import constraint_table, visit_times
from sandbox.model.layout import S

VISIT_RADIUS_M = 1.0
REARM_M = 1.5
#: The paper's names for the conglomerate's roles (Fig. 5): the basin and the far POI.
BASIN, FAR = ("P1", "P3", "P5"), "P2"
#: "a cyclic movement between P1, P3, P5": every basin POI visited at least this many times
#: before the far POI's first visit (one visit each is a pass through, not a cycle; two rounds
#: are the least that repeats).
BASIN_ROUNDS = 2
#: "at t ~ 114 s ... the drone exits from the basin": P2's first visit inside this window, s (the
#: window of issue 15's acceptance: 114 s -12 %/+14 %).
ESCAPE_WINDOW_S = (100.0, 130.0)
#: "when the heat of P2 is approaching the maximum value": P2's heat when the drone leaves the
#: basin, as a fraction of xi_max (issue 15's acceptance figure).
NEAR_MAX_FRACTION = 0.8
#: "the cost function will be minimised once the drone reaches the point out of the basin
#: because of the increasing heat value at P2": J rises while P2 heats (over this many s before
#: its first visit) and falls once it is reached (within this many s after), s. 10 s is about
#: the time a drone on P2 needs to take a tenth off its heat at c = 0.02.
ESCAPE_RISE_S = 20.0
ESCAPE_FALL_S = 10.0
#: A cost minimum inside the start transient is not one the patrol reached, s.
START_TRANSIENT_S = 5.0
#: distributed: "reaches a minimum value in less than 45 s", s
COST_MIN_BY_S = 45.0
#: distributed: "settled": after COST_MIN_BY_S, the mean of J stays within this fraction of the
#: initial drop (J at the end of the transient minus the minimum) above the minimum. A cost that
#: climbs back, or still falls after 45 s, has not reached its minimum in under 45 s.
SETTLED_FRACTION = 0.25
#: wall: the cost is compared from this time on (the drone reaches the wall at about 19 s), s
WALL_COST_FROM_S = 30.0
#: obstacle: "the task is longer than in free space (~90 s compared to ~45 s)": the ratio of the
#: times of full coverage must be at least this (twice, less a quarter for "~").
SLOWDOWN_MIN = 1.5
#: arena, "smooth trajectories": the share of the planar acceleration's energy above this
#: frequency (faster than a 0.5 s manoeuvre, a third of the 1.5 s horizon) must stay below
#: `SMOOTH_HF_SHARE`; chatter of a real-time iteration shows at 5-10 Hz.
SMOOTH_CUTOFF_HZ = 2.0
SMOOTH_HF_SHARE = 0.2

Table = Literal["paper", "engineering", "beyond"]
TABLES: dict[str, str] = {
    "paper": "The paper's claims (Section IV)",
    "engineering": "Engineering checks (every run)",
    "beyond": "Beyond the paper",
}


@dataclass(frozen=True)
class Claim:
    """One row: the paper's sentence, the check that stands for it, the measured figure."""

    scenario: str
    claim: str  # the check, in words (what is tested)
    measured: str  # the figure measured on this run
    holds: bool | None  # None: a figure reported for comparison, with no pass/fail
    quote: str = ""  # the paper's sentence (Section IV), or why the row is not the paper's
    table: Table = "paper"

    @property
    def verdict(self) -> str:
        return "reported" if self.holds is None else ("yes" if self.holds else "no")

    def as_dict(self) -> dict:
        return {**asdict(self), "verdict": self.verdict}


# -- measures shared by the claims and the study (sandbox/study.py) -------------------------------


def visits(run: RunData) -> dict[str, list[float]]:
    """Visit start times (s) by POI name."""
    return dict(zip(run.poi_names, visit_times(run, VISIT_RADIUS_M, REARM_M), strict=True))


def coverage_s(run: RunData) -> float:
    """Time (s) of the last first visit; inf when some POI is never visited."""
    v = visits(run)
    return max(t[0] for t in v.values()) if all(v.values()) else float("inf")


def objective(run: RunData) -> tuple[np.ndarray, str]:
    """The NMPC objective J over time, or (a controller logging none) the summed heat."""
    if np.isfinite(run.cost[:-1]).any():
        return run.cost, "NMPC objective J"
    return run.heat.sum(axis=1), "summed heat (no objective logged)"


@dataclass(frozen=True)
class Escape:
    """The conglomerate's escape (Fig. 5): when the drone leaves the basin for the far POI."""

    far_first_s: float  # the far POI's first visit (inf: never)
    departure_s: float  # the last sample within REARM_M of a basin POI before it (nan: none)
    heat_departure: float  # the far POI's heat at departure (nan: none)
    heat_arrival: float  # the far POI's heat at its first visit (nan: never)
    heat_peak_before: float  # the far POI's highest heat before its first visit
    rounds: int  # min over basin POIs of their visits before far_first_s


def escape(run: RunData, basin=BASIN, far=FAR) -> Escape:
    """Measure the escape from the basin to the far POI."""
    v = visits(run)
    i_far = run.poi_names.index(far)
    far_first = v[far][0] if v[far] else float("inf")
    before = run.t_s < far_first
    xy = run.state[:, [S.X, S.Y]]
    pois = {p["name"]: np.asarray(p["xy_m"]) for p in run.meta["scenario"]["pois"]}
    near = np.zeros(len(run.t_s), bool)
    for p in basin:
        near |= np.linalg.norm(xy - pois[p], axis=1) < REARM_M
    idx = np.flatnonzero(near & before)
    dep = float(run.t_s[idx[-1]]) if len(idx) else float("nan")
    h_dep = float(run.heat[idx[-1], i_far]) if len(idx) else float("nan")
    if np.isfinite(far_first):
        h_arr = float(run.heat[int(np.searchsorted(run.t_s, far_first)), i_far])
    else:
        h_arr = float("nan")
    peak = float(run.heat[before, i_far].max()) if before.any() else float("nan")
    rounds = min(sum(t < far_first for t in v[p]) for p in basin)
    return Escape(far_first, dep, h_dep, h_arr, peak, rounds)


def high_frequency_share(run: RunData, cutoff_hz: float = SMOOTH_CUTOFF_HZ) -> float:
    """Share of the planar acceleration's energy above cutoff_hz (0: smooth, near 1: chatter)."""
    t = run.t_s
    if len(t) < 8:
        return float("nan")
    dt = float(np.median(np.diff(t)))
    acc = np.diff(run.state[:, [S.VX, S.VY]], axis=0) / dt
    acc = acc - acc.mean(axis=0)
    spec = (np.abs(np.fft.rfft(acc, axis=0)) ** 2).sum(axis=1)
    freq = np.fft.rfftfreq(len(acc), dt)
    total = spec[1:].sum()
    return float(spec[freq > cutoff_hz].sum() / total) if total > 0 else 0.0


def _fmt_first(v: dict[str, list[float]]) -> str:
    return ", ".join(f"{n} {t[0]:.1f} s" if t else f"{n} never" for n, t in v.items())


def _at(run: RunData, t_s: float) -> int:
    return min(int(np.searchsorted(run.t_s, t_s)), len(run.t_s) - 1)


def _finite_J(run: RunData) -> tuple[np.ndarray, np.ndarray, str]:
    """(t, J, name) on the rows where J is finite (the final row of a log has no command)."""
    J, name = objective(run)
    ok = np.isfinite(J)
    return run.t_s[ok], J[ok], name


def _short(scenario: str, claim: str, need_s: float, run: RunData, quote: str, table: Table = "paper") -> Claim:
    return Claim(
        scenario, claim, f"not measured: the run ends at {run.t_s[-1]:.1f} s, before {need_s:g} s", False, quote, table
    )


# -- the paper's sentences (Section IV) ------------------------------------------------------------
Q_CYCLE = "It is possible to observe a cyclic movement between the points (P1, P3, P5)."
Q_ESCAPE = (
    "At the time t ~ 114 seconds, when the heat of P2 is approaching the maximum value, the drone exits "
    "from the basin and navigates towards this point."
)
Q_MINIMISED = (
    "With this behaviour, the cost function will be minimised once the drone reaches the point out of "
    "the basin because of the increasing heat value at P2 (see Fig. 5c)."
)
Q_120 = "the drone can inspect each POI in less than 120 seconds."
Q_45 = "the cost function reaches a minimum value in less than 45 seconds"
Q_NOMAX = "and none of the probabilities assumes the maximum value."
Q_WALL_SIDE = "the drone flies through the points placed in the accessible part of the map"
Q_WALL_STOP = "and stops before the wall (see Fig. 8)."
Q_WALL_COST = (
    "This scenario obviously leads to the impossibility of minimizing the cost function, which will "
    "increase because of the heat of the POIs placed in the inaccessible part of the map (see Fig. 9)."
)
Q_OBST = "the simulation with the obstacle showed that the drone can avoid collisions and visit all the POIs"
Q_SLOW = "Obviously, the task is longer than the simulation in free space (~90 seconds compared to ~45 seconds)."
Q_OBST_COST = (
    "the problem has been solved, satisfying all the constraints and minimising the cost function (see Fig. 11)."
)
Q_ARENA_BOUNDS = "the NMPC satisfies the dynamic constraints of the real multirotor and the map boundaries"
Q_SMOOTH = "generating smooth trajectories guiding the UAV through the POIs."
Q_CONSTRAINTS = "all the constraints in the NMPC problem are satisfied (Section IV)"


# -- per-scenario checks ---------------------------------------------------------------------------


def conglomerate(run: RunData, free_run: RunData | None = None) -> list[Claim]:
    v = visits(run)
    e = escape(run)
    xi_max = run.meta["params"]["heat"]["xi_max"]
    lo, hi = ESCAPE_WINDOW_S
    reached = np.isfinite(e.far_first_s)
    out = [
        Claim(
            "conglomerate",
            f"before {FAR}'s first visit every basin POI ({', '.join(BASIN)}) is visited at "
            f"least {BASIN_ROUNDS} times (a cycle, not a pass through)",
            f"{e.rounds} round(s) before {FAR} "
            + "("
            + ", ".join(f"{p} {sum(t < e.far_first_s for t in v[p])}x" for p in BASIN)
            + ")",
            e.rounds >= BASIN_ROUNDS and bool(reached),
            Q_CYCLE,
        ),
        Claim(
            "conglomerate",
            f"{FAR} is first reached within {lo:g}-{hi:g} s",
            f"{FAR} first reached at {e.far_first_s:.1f} s" if reached else f"{FAR} never reached",
            bool(lo <= e.far_first_s <= hi),
            Q_ESCAPE,
        ),
        Claim(
            "conglomerate",
            f"{FAR}'s heat when the drone leaves the basin (last sample within {REARM_M:g} m of a "
            f"basin POI) is >= {NEAR_MAX_FRACTION:g} xi_max",
            (
                f"{e.heat_departure:.2f} at {e.departure_s:.1f} s (on arrival {e.heat_arrival:.2f}; highest before "
                f"{e.heat_peak_before:.2f})"
            )
            if reached and np.isfinite(e.heat_departure)
            else f"{FAR} never reached (its highest heat {e.heat_peak_before:.2f})",
            bool(reached and e.heat_departure >= NEAR_MAX_FRACTION * xi_max),
            Q_ESCAPE,
        ),
    ]
    t, J, name = _finite_J(run)
    what = (
        f"{name} turns down at {FAR}: it rose over the {ESCAPE_RISE_S:g} s before {FAR}'s first visit and "
        f"falls below its value there within {ESCAPE_FALL_S:g} s after"
    )
    if not reached:
        out.append(Claim("conglomerate", what, f"not measured: {FAR} never reached", False, Q_MINIMISED))
    elif e.far_first_s < ESCAPE_RISE_S or t[-1] < e.far_first_s + 1.0:
        out.append(
            Claim(
                "conglomerate",
                what,
                f"not measured: {FAR} at {e.far_first_s:.1f} s, run {t[0]:.1f}-{t[-1]:.1f} s",
                False,
                Q_MINIMISED,
            )
        )
    else:
        i = int(np.searchsorted(t, e.far_first_s))
        before = J[int(np.searchsorted(t, e.far_first_s - ESCAPE_RISE_S))]
        window = J[(t >= e.far_first_s) & (t <= e.far_first_s + ESCAPE_FALL_S)]
        out.append(
            Claim(
                "conglomerate",
                what,
                f"J {before:.4g} at {e.far_first_s - ESCAPE_RISE_S:.1f} s, {J[i]:.4g} at {FAR} "
                f"({e.far_first_s:.1f} s), lowest {window.min():.4g} in the {ESCAPE_FALL_S:g} s after",
                bool(J[i] > before and window.min() < J[i]),
                Q_MINIMISED,
            )
        )
    cov = coverage_s(run)
    out.append(
        Claim(
            "conglomerate",
            "every POI is visited within 120 s",
            f"first visits: {_fmt_first(v)}",
            bool(cov <= 120.0),
            Q_120,
        )
    )
    return out


def distributed(run: RunData, free_run: RunData | None = None) -> list[Claim]:
    xi_max = run.meta["params"]["heat"]["xi_max"]
    peak = float(run.heat.max())
    t, J, name = _finite_J(run)
    what = (
        f"the lowest {name} after {START_TRANSIENT_S:g} s comes before {COST_MIN_BY_S:g} s, below J at "
        f"{START_TRANSIENT_S:g} s, and has settled: after {COST_MIN_BY_S:g} s J averages within "
        f"{SETTLED_FRACTION:g} of the drop above it"
    )
    if len(t) == 0 or t[-1] <= COST_MIN_BY_S + 5.0:
        cost = _short("distributed", what, COST_MIN_BY_S + 5.0, run, Q_45)
    else:
        i0 = int(np.searchsorted(t, START_TRANSIENT_S))
        window = t >= START_TRANSIENT_S
        i = int(np.argmin(np.where(window, J, np.inf)))
        drop = J[i0] - J[i]
        late = J[t >= COST_MIN_BY_S].mean()
        settled = drop > 0 and late <= J[i] + SETTLED_FRACTION * drop
        cost = Claim(
            "distributed",
            what,
            f"minimum {J[i]:.4g} at {t[i]:.1f} s; J({START_TRANSIENT_S:g} s) = {J[i0]:.4g}; mean J after "
            f"{COST_MIN_BY_S:g} s = {late:.4g} ({(late - J[i]) / drop:.2f} of the drop)"
            if drop > 0
            else f"minimum {J[i]:.4g} at {t[i]:.1f} s, not below J({START_TRANSIENT_S:g} s) = {J[i0]:.4g}",
            bool(t[i] < COST_MIN_BY_S and settled),
            Q_45,
        )
    return [
        cost,
        Claim(
            "distributed",
            "no heat reaches xi_max",
            f"peak heat {peak:.3f} (xi_max = {xi_max:g})",
            peak < xi_max,
            Q_NOMAX,
        ),
    ]


def _wall_x(run: RunData) -> float:
    boxes = [b for o in run.meta["scenario"]["obstacles"] for b in o["boxes"]]
    return min(b["center_m"][0] - b["size_m"][0] / 2 for b in boxes)


def wall(run: RunData, free_run: RunData | None = None) -> list[Claim]:
    wall_x = _wall_x(run)
    v = visits(run)
    side = [p["name"] for p in run.meta["scenario"]["pois"] if p["xy_m"][0] < wall_x]
    behind = [p["name"] for p in run.meta["scenario"]["pois"] if p["xy_m"][0] >= wall_x]
    x_max = float(run.state[:, S.X].max())
    front = run.distances_m[:, run.ray_names.index("front")] if "front" in run.ray_names else run.distances_m[:, 0]
    t, J, name = _finite_J(run)
    out = [
        Claim(
            "wall",
            f"every POI on the drone's side of the wall ({', '.join(side)}) is visited",
            f"first visits: {_fmt_first({p: v[p] for p in side})}",
            all(v[p] for p in side),
            Q_WALL_SIDE,
        ),
        Claim(
            "wall",
            "it stays on its side (max x below the wall face, no contact) and its front distance stays "
            ">= 0.38 m (bound 0.40 m, 5% tolerance)",
            f"max x = {x_max:.2f} m, wall face at x = {wall_x:.2f} m; contact steps {int(run.contact.sum())}; "
            f"min front distance {front.min():.3f} m",
            bool(x_max < wall_x and not run.contact.any() and front.min() >= 0.38),
            Q_WALL_STOP,
        ),
    ]
    grows = (
        f"{name} grows from {WALL_COST_FROM_S:g} s to the end, "
        f"and the POIs behind the wall ({', '.join(behind)}) heat up"
    )
    if len(t) < 2 or t[-1] <= WALL_COST_FROM_S:
        out.append(_short("wall", grows, WALL_COST_FROM_S, run, Q_WALL_COST))
    else:
        i30 = int(np.searchsorted(t, WALL_COST_FROM_S))
        ib = [run.poi_names.index(p) for p in behind]
        heat_up = bool(np.all(run.heat[-1, ib] > run.heat[0, ib]))
        out.append(
            Claim(
                "wall",
                grows,
                f"J({WALL_COST_FROM_S:g} s) = {J[i30]:.4g}, J(end) = {J[-1]:.4g}; heat behind "
                "the wall "
                + ", ".join(
                    f"{p} {run.heat[0, k]:.2f} -> {run.heat[-1, k]:.2f}" for p, k in zip(behind, ib, strict=True)
                ),
                bool(J[-1] > J[i30] and heat_up),
                Q_WALL_COST,
            )
        )
    return out


def obstacle(run: RunData, free_run: RunData | None = None) -> list[Claim]:
    v = visits(run)
    cov = coverage_s(run)
    out = [
        Claim(
            "obstacle",
            "no contact and every POI visited",
            f"contact steps {int(run.contact.sum())}; "
            + (f"last first visit at {cov:.1f} s" if np.isfinite(cov) else "not every POI visited")
            + f" ({_fmt_first(v)})",
            bool(not run.contact.any() and np.isfinite(cov)),
            Q_OBST,
        ),
    ]
    slow = (
        f"every POI visited at least {SLOWDOWN_MIN:g}x later than with the same POIs and no box (full-coverage times)"
    )
    if free_run is None:
        out.append(Claim("obstacle", slow, "not measured: no free-space run", False, Q_SLOW))
    else:
        free = coverage_s(free_run)
        ratio = cov / free if np.isfinite(cov) and np.isfinite(free) else float("nan")
        out.append(
            Claim(
                "obstacle",
                slow,
                f"{cov:.1f} s with the box, {free:.1f} s without: ratio {ratio:.2f}",
                bool(ratio >= SLOWDOWN_MIN),
                Q_SLOW,
            )
        )
    t, J, name = _finite_J(run)
    what = (
        f"{name} is minimised, not growing as at the wall: its mean over the last quarter of the run is below "
        f"J at {START_TRANSIENT_S:g} s"
    )
    if len(t) < 8 or t[-1] <= 4 * START_TRANSIENT_S:
        out.append(_short("obstacle", what, 4 * START_TRANSIENT_S, run, Q_OBST_COST))
    else:
        i0 = int(np.searchsorted(t, START_TRANSIENT_S))
        late = J[t >= 0.75 * t[-1]].mean()
        out.append(
            Claim(
                "obstacle",
                what,
                f"J({START_TRANSIENT_S:g} s) = {J[i0]:.4g}, mean of the last quarter {late:.4g}",
                bool(late < J[i0]),
                Q_OBST_COST,
            )
        )
    return out


def arena(run: RunData, free_run: RunData | None = None) -> list[Claim]:
    v = visits(run)
    v_max = run.meta["params"]["bounds"]["vxy_m_s"]
    sx, sy = run.meta["scenario"]["map_size_m"]
    speed = float(np.abs(run.state[:, [S.VX, S.VY]]).max())
    x, y = run.state[:, S.X], run.state[:, S.Y]
    inside = bool(x.min() >= 0 and y.min() >= 0 and x.max() <= sx and y.max() <= sy)
    hf = high_frequency_share(run)
    return [
        Claim(
            "arena",
            f"|vx|, |vy| <= {v_max:g} m/s (1% tolerance) and the path stays in the {sx:g} x {sy:g} m map",
            f"max |v| component {speed:.3f} m/s; x in [{x.min():.2f}, {x.max():.2f}], y in [{y.min():.2f}, "
            f"{y.max():.2f}] m",
            bool(speed <= v_max * 1.01 and inside),
            Q_ARENA_BOUNDS,
        ),
        Claim(
            "arena",
            f"smooth and through every POI: each visited, and under {SMOOTH_HF_SHARE:g} of the planar "
            f"acceleration's energy above {SMOOTH_CUTOFF_HZ:g} Hz",
            f"first visits: {_fmt_first(v)}; energy share above {SMOOTH_CUTOFF_HZ:g} Hz {hf:.3f}",
            bool(all(v.values()) and hf < SMOOTH_HF_SHARE),
            Q_SMOOTH,
        ),
    ]


def arena_ordering(run: RunData) -> list[Claim]:
    """Beyond the paper: the hottest POI (largest K_inc) is visited at least as often as the coldest."""
    v = visits(run)
    k_inc = {p["name"]: p["k_inc"] for p in run.meta["scenario"]["pois"]}
    hot, cold = max(k_inc, key=lambda p: k_inc[p]), min(k_inc, key=lambda p: k_inc[p])
    return [
        Claim(
            "arena",
            f"the POI with K_inc = {k_inc[hot]:g} ({hot}) is visited at least as often as the one "
            f"with K_inc = {k_inc[cold]:g} ({cold})",
            f"{hot}: {len(v[hot])} visits, {cold}: {len(v[cold])}",
            len(v[hot]) >= len(v[cold]),
            "not a result of the paper: its experiment gives the three K_inc without comparing visits; "
            "used in docs/calibration.md to choose the rate factor",
            "beyond",
        )
    ]


def engineering(run: RunData) -> list[Claim]:
    """Bounds on the plant (1% tolerance), fallbacks, and the run's verdict (sandbox/verdict.py)."""
    from sandbox.verdict import verdict

    name = run.meta["scenario"]["name"]
    broken = [f"{r.name} ({r.worst_low:.3g}, {r.worst_high:.3g})" for r in constraint_table(run) if not r.holds]
    v = verdict(run)
    return [
        Claim(
            name,
            "every bound of Section IV holds on the plant (1% tolerance)",
            "all hold" if not broken else "broken: " + "; ".join(broken),
            not broken,
            Q_CONSTRAINTS,
            "engineering",
        ),
        Claim(
            name,
            "the solver never fails (no fallback step)",
            f"{int(run.fallback.sum())} fallback(s)",
            not run.fallback.any(),
            "implementation check",
            "engineering",
        ),
        Claim(
            name,
            "run verdict OK (no contact, non-finite state, map exit, fallback cascade, broken bound)",
            v.line(),
            v.ok,
            "implementation check",
            "engineering",
        ),
    ]


CHECKS: dict[str, Callable[..., list[Claim]]] = {
    "conglomerate": conglomerate,
    "distributed": distributed,
    "wall": wall,
    "obstacle": obstacle,
    "arena": arena,
}
BEYOND: dict[str, Callable[[RunData], list[Claim]]] = {"arena": arena_ordering}


def check_run(run: RunData, free_run: RunData | None = None) -> list[Claim]:
    """Every row for this run's scenario: the paper's claims, the beyond-the-paper checks, then the
    engineering checks. `free_run` is the obstacle scenario flown without its box (obstacle only)."""
    name = run.meta["scenario"]["name"]
    paper = CHECKS.get(name, lambda r, f=None: [])(run, free_run)
    return paper + BEYOND.get(name, lambda r: [])(run) + engineering(run)


def free_space_scenario(scenario):
    """The same scenario without its obstacles (the obstacle run's free-space comparison)."""
    return dataclasses.replace(scenario, name=f"{scenario.name}-free", obstacles=(), warnings=())


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def claims_markdown(claims: list[Claim], table: Table | None = None) -> str:
    """The claims as Markdown: one table per kind (paper, engineering, beyond), or just `table`."""
    parts = []
    for kind, title in TABLES.items():
        rows = [c for c in claims if c.table == kind]
        if (table is not None and kind != table) or not rows:
            continue
        head = (
            "| scenario | the paper says | check | measured here | holds? |"
            if kind == "paper"
            else "| scenario | source | check | measured here | holds? |"
        )
        lines = [f"### {title}", "", head, "|---|---|---|---|---|"]
        for c in rows:
            verdict = "**no**" if c.holds is False else c.verdict
            quote = f'"{c.quote}"' if kind == "paper" else c.quote
            lines.append(f"| {c.scenario} | {_cell(quote)} | {_cell(c.claim)} | {_cell(c.measured)} | {verdict} |")
        parts.append("\n".join(lines) + "\n")
    return "\n".join(parts)
