"""Did the run fail? `verdict(run)` reads a run log and answers OK, or FAILED with the reasons.

A failure is reported as a failure: `recon run` prints the verdict as the last line of its
summary, records it in meta.json and exits 3 on FAILED; `recon reproduce` turns a FAILED run's
claims into "no"; `recon compare` never ranks a FAILED run (sandbox/compare.py).

A run FAILS when any of these happened (checked in this order; each gives one short reason with
its numbers, e.g. "contact in 312 of 1800 steps (first at 12.3 s)"):

=================  ==============================================  ============================================
check (code)       fails when                                      why this threshold
=================  ==============================================  ============================================
non-finite state   a state row holds NaN or inf                    the plant or the controller broke; the rows
(non-finite)                                                       after it are not checked further
below the floor    the drone's centre below z = 0 m                every world's floor slab has its top at
(below-floor)                                                      z = 0 m (worlds/*.urdf); the centre can only
                                                                   get there by falling off the map or through
left the map       x or y of the centre outside [0, size] of the   the floor and the world end there: nothing
(left-map)         scenario's map                                  to patrol, nothing to stand on
contact            any control period with a contact (obstacle,    a touch is a collision: the plant has no
(contact)          wall or floor)                                  contact the drone survives by design
fallback cascade   at least ceil(mpc.horizon_s / control_period)   a controller that fails to solve replays its
(fallback-         consecutive steps flagged fallback (30 steps,   last plan while it lasts (the NMPC's
cascade)           1.5 s, with the default parameters), steps      `_fallback_input`); a shorter run of
                   of the safety layer's recovery neither counted  fallbacks is still flown on a plan (a blip,
                   nor ending the run                              not a failure); at the horizon the plan is
                                                                   spent and what follows is open-loop hover
                                                                   thrust that nothing steers. The layer's
                                                                   recovery is a state feedback (an LQR hover),
                                                                   not that open-loop thrust
recovery held      one recovery of the safety layer lasting at     the recovery hands back once the drone has
(recovery-held)    least RECOVERY_HELD_S (10 s) without handing    hovered for 0.5 s (times measured in
                   back                                            docs/safety.md); one that holds 10 s means
                                                                   the planner has stopped flying the drone
                                                                   (e.g. a corridor too narrow to hand back in)
bound broken       a row of `metrics.constraint_table` does not    the bounds of Section IV with the tolerance
(bounds)           hold (tolerance 1 % of the bound's range)       the claims and the run summary use
=================  ==============================================  ============================================

A recovery that hands back is no failure (the drone was kept safe and the patrol resumed), but it
is never silent: for a run behind the safety layer (a log whose `shield_mode` column holds codes
>= 0) the verdict carries a note, printed on its line, e.g. "VERDICT: OK (safety layer: 4 filter
steps, 31 recovery steps in 1 recovery)", and recorded with it in meta.json ("shield": the
counts).

**A start outside the bounds.** A run may start where the controller never put it (a test's or
a user's `initial_state`: a roll of 0.6 rad, 2 m/s, inside d_min). A bound of the state, the
rays or the heats broken at row 0, before any controller acted, is not the controller's
failure. The verdict reports it as its own category (`Verdict.start`, printed on the line, OK
or FAILED: "start outside bounds: phi -0.6 rad < -0.524 rad; inside every bound from 0.3 s")
and judges those bounds from the first row at which every one of them holds (the same tolerance)
to the end of the log: a bound broken after that row FAILS the run as always. The inputs'
bounds are judged on the whole log (the controller chose every input). A start that never gets
back inside is judged on the whole log (FAILED, the start's bounds among the reasons). What the
controller broke on the way in, bounds that held at row 0, is listed in the note ("on the way:
theta_dot -4.3 rad/s < -2 rad/s, ..."), so it is recorded, not hidden; it does not fail the run,
since from a state outside the bounds there may be no way back that keeps the others (braking
from 2 m/s 1 m before a wall within the rate bound hits the wall: docs/safety.md). Why not "from
the safety layer's hand-back on": that would excuse what the recovery does after the state is
back inside.

A bound's time is that of the first breach: the end of the shortest head of the log on which
`metrics.broken_bounds` names it (so the bound check is written once, in sandbox/metrics.py).

`no_patrol_reason(run, controller)` says when a patrolling controller did not patrol: it reached
no POI from its start (its plan is empty; with the reason when its start lies inside an
obstacle's footprint grown by its inflation, as the `tsp` and `greedy` road maps test it), or it
stayed within `STILL_RADIUS_M` of its start for a run of at least `STILL_MIN_DURATION_S` while
some POI lay outside the visit radius. Holding still is no failure of safety, so it is not part
of the verdict; `recon compare` shows it instead of a J. Holding the start is the `hover`
controller's job, so it is never reported for it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from sandbox.log import SHIELD_MODES, RunData
from sandbox.metrics import DEFAULT_RADIUS_M, INPUT_BOUNDS, broken_bounds, constraint_table, state_bounds_by_row
from sandbox.model.layout import S

#: tolerance of the bound check, as a fraction of each bound's range (as in the claims and summary)
BOUND_REL_TOL = 0.01
#: the top of every world's floor slab, m
FLOOR_Z_M = 0.0
#: a drone that never gets this far (m) from its start has not moved: the baselines accelerate at
#: 0.5 m/s^2, so a patrol is 0.25 m out after its first second; the hover LQR holds its start to
#: well under 1 cm
STILL_RADIUS_M = 0.25
#: ... provided the run lasts at least this long (s): by then any patrol is metres away
STILL_MIN_DURATION_S = 5.0
#: one recovery of the safety layer this long (s) without a hand-back fails the run: the layer
#: hands back after 0.5 s of hover (its hand-back times are in docs/safety.md); 10 s under the
#: recovery means the planner no longer flies the drone
RECOVERY_HELD_S = 10.0


@dataclass(frozen=True)
class Verdict:
    """OK, or FAILED with a short reason per failure (numbers included) and its code.

    `codes` are from: non-finite, below-floor, left-map, contact, fallback-cascade,
    recovery-held, bounds. `first_failure_s` is the earliest time any failure was seen (None
    when OK). `shield` holds what the safety layer did (None for a run without it): the steps
    per mode ("inner", "filter", "recovery"), "recoveries" (how many began) and "layer_time_s"
    (median and p95 of its own time per step). `start` is None unless the log's first row broke
    a bound of the state: then "broken" (the start's bounds, as reasons), "inside_s" (the first
    time every bound of the state held again, None if never), "on_the_way" (bounds that held at
    the start and were broken before inside_s) and "handback_s" (the safety layer's first
    hand-back, None without one).
    """

    ok: bool
    reasons: list[str] = field(default_factory=list)
    codes: list[str] = field(default_factory=list)
    first_failure_s: float | None = None
    shield: dict[str, Any] | None = None
    start: dict[str, Any] | None = None

    def __post_init__(self):
        if len(self.reasons) != len(self.codes):
            raise ValueError(
                f"Verdict: one code per reason, got {len(self.reasons)} reason(s) and {len(self.codes)} code(s)"
            )

    @property
    def label(self) -> str:
        """ "OK" or e.g. "FAILED (contact, bounds)": a table cell."""
        return "OK" if self.ok else f"FAILED ({', '.join(dict.fromkeys(self.codes))})"

    def shield_note(self) -> str:
        """ "safety layer: 4 filter steps, 31 recovery steps in 1 recovery" ("" without the layer)."""
        if not self.shield:
            return ""
        n_rec = int(self.shield.get("recoveries", 0))
        return (
            f"safety layer: {int(self.shield.get('filter', 0))} filter steps, "
            f"{int(self.shield.get('recovery', 0))} recovery steps in {n_rec} "
            f"{'recovery' if n_rec == 1 else 'recoveries'}"
        )

    def start_note(self) -> str:
        """ "start outside bounds: phi -0.6 rad < -0.524 rad; inside every bound from 0.3 s ..." ("" otherwise)."""
        if not self.start:
            return ""
        text = "start outside bounds: " + ", ".join(self.start.get("broken", []))
        inside = self.start.get("inside_s")
        text += f"; inside every bound from {_t(inside)} s" if inside is not None else "; never back inside every bound"
        if self.start.get("handback_s") is not None:
            text += f", safety layer handed back at {_t(self.start['handback_s'])} s"
        if self.start.get("on_the_way"):
            text += " (on the way: " + ", ".join(self.start["on_the_way"]) + ")"
        return text

    def line(self, max_bounds: int = 3) -> str:
        """The verdict line: "VERDICT: OK" or "VERDICT: FAILED: reason; reason; ...", with the
        first `max_bounds` broken bounds (earliest first) and a count of the others; a run behind
        the safety layer adds what the layer did, e.g. "VERDICT: OK (safety layer: ...)"."""
        note = "; ".join(n for n in (self.start_note(), self.shield_note()) if n)
        if self.ok:
            return f"VERDICT: OK ({note})" if note else "VERDICT: OK"
        shown = [r for r, c in zip(self.reasons, self.codes, strict=True) if c != "bounds"]
        bounds = [r for r, c in zip(self.reasons, self.codes, strict=True) if c == "bounds"]
        shown += bounds[:max_bounds]
        if len(bounds) > max_bounds:
            shown.append(f"{len(bounds) - max_bounds} more bound(s) broken")
        return "VERDICT: FAILED: " + "; ".join(shown) + (f" ({note})" if note else "")

    def as_dict(self) -> dict[str, Any]:
        out = {**asdict(self), "label": self.label}
        if out["shield"] is None:  # a run without the layer records what it always did
            del out["shield"]
        if out["start"] is None:  # a start inside the bounds: as before
            del out["start"]
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Verdict:
        return cls(
            bool(data["ok"]),
            list(data.get("reasons", [])),
            list(data.get("codes", [])),
            data.get("first_failure_s"),
            data.get("shield"),
            data.get("start"),
        )


def verdict(run: RunData, rel_tol: float = BOUND_REL_TOL) -> Verdict:
    """The verdict on one run log (see the module docstring for every check and its threshold)."""
    found: list[tuple[str, str, float]] = []  # (code, reason, first time s)
    finite = np.all(np.isfinite(run.state), axis=1)
    n_ok = int(np.argmin(finite)) if not finite.all() else len(run.t_s)
    if n_ok < len(run.t_s):
        found.append(("non-finite", f"non-finite state at {_t(run.t_s[n_ok])} s (row {n_ok})", float(run.t_s[n_ok])))
    head = run.head(n_ok) if n_ok >= 2 else None
    if n_ok >= 1:
        found += _floor_and_map(run, n_ok)
    found += _contact(run, n_ok)
    found += _fallback_cascade(run)
    found += _recovery_held(run)
    start = None
    if head is not None:
        start, inside_row = _start_outside(head, rel_tol)
        if inside_row is None:
            found += _bounds(head, rel_tol)
        else:  # the state's bounds from the row where it was back inside, the inputs' on all rows
            found += _bounds(head, rel_tol, only=INPUT_BOUNDS)
            if inside_row < n_ok - 1:
                found += _bounds(_tail(head, inside_row), rel_tol, skip=INPUT_BOUNDS)
        if start is not None:
            start["handback_s"] = _first_handback_s(run)
    shield = shield_counts(run)
    if not found:
        return Verdict(True, shield=shield, start=start)
    return Verdict(
        False,
        [r for _, r, _ in found],
        [c for c, _, _ in found],
        min(t for _, _, t in found),
        shield=shield,
        start=start,
    )


def attach_verdict(run: RunData, rel_tol: float = BOUND_REL_TOL) -> Verdict:
    """`verdict(run)`, also recorded in run.meta["verdict"] (so save_run writes it to meta.json)."""
    v = verdict(run, rel_tol)
    run.meta["verdict"] = v.as_dict()
    return v


# --- the checks --------------------------------------------------------------------------------


def _t(t_s: float) -> str:
    """A log time (a multiple of the control period) in s, without trailing zeros: 12.3, 20.25, 0."""
    return f"{float(t_s):.2f}".rstrip("0").rstrip(".")


def _floor_and_map(run: RunData, n_rows: int) -> list[tuple[str, str, float]]:
    out = []
    t, pos = run.t_s[:n_rows], run.state[:n_rows]
    z = pos[:, S.Z]
    below = np.flatnonzero(z < FLOOR_Z_M)
    if below.size:
        out.append(
            (
                "below-floor",
                f"below the floor at {_t(t[below[0]])} s (z = {z.min():.3g} m at worst)",
                float(t[below[0]]),
            )
        )
    size = run.meta.get("scenario", {}).get("map_size_m")
    if size is not None:
        excess = {
            "x": np.maximum(-pos[:, S.X], pos[:, S.X] - size[0]),
            "y": np.maximum(-pos[:, S.Y], pos[:, S.Y] - size[1]),
        }
        outside = np.flatnonzero((excess["x"] > 0) | (excess["y"] > 0))
        if outside.size:
            axis = max(excess, key=lambda a: excess[a].max())
            k = int(np.argmax(excess[axis]))
            value = pos[k, S.X if axis == "x" else S.Y]
            out.append(
                (
                    "left-map",
                    (
                        f"left the map at {_t(t[outside[0]])} s ({axis} = {value:.3g} m at worst; "
                        f"map {size[0]:g} x {size[1]:g} m)"
                    ),
                    float(t[outside[0]]),
                )
            )
    return out


def _contact(run: RunData, n_rows: int) -> list[tuple[str, str, float]]:
    steps = max(len(run.t_s) - 1, 1)  # the final row has no period after it
    hits = np.flatnonzero(run.contact[:n_rows])
    if not hits.size:
        return []
    return [
        (
            "contact",
            f"contact in {hits.size} of {steps} steps (first at {_t(run.t_s[hits[0]])} s)",
            float(run.t_s[hits[0]]),
        )
    ]


def cascade_steps(run: RunData) -> int:
    """Consecutive fallback steps that make a cascade: the prediction horizon in control periods."""
    params = run.meta.get("params", {})
    horizon_s = params.get("mpc", {}).get("horizon_s", 1.5)
    dt = params.get("sim", {}).get("control_period_s", float(np.median(np.diff(run.t_s))) if len(run.t_s) > 1 else 0.05)
    return max(1, math.ceil(horizon_s / dt - 1e-9))


def fallback_runs(fallback: np.ndarray) -> list[tuple[int, int]]:
    """(first row, length) of every run of consecutive True values."""
    f = np.concatenate([[0], np.asarray(fallback, dtype=int), [0]])
    edges = np.diff(f)
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    # the padding makes every run start (+1) and end (-1) inside f: as many ends as starts
    return [(int(a), int(b - a)) for a, b in zip(starts, ends, strict=True)]


def _recovering(run: RunData) -> np.ndarray:
    """(N,) bool: the safety layer's recovery flew that step."""
    assert run.shield_mode is not None  # RunData fills it
    return run.shield_mode == SHIELD_MODES["recovery"]


def shield_counts(run: RunData) -> dict[str, Any] | None:
    """What the safety layer did in the run (None when the log has no step behind it): steps per
    mode, recoveries begun, the layer's own time per step (median, p95, in s)."""
    assert run.shield_mode is not None and run.shield_time_s is not None  # RunData fills them
    behind = run.shield_mode >= 0
    if not behind.any():
        return None
    counts: dict[str, Any] = {m: int(np.count_nonzero(run.shield_mode == c)) for m, c in SHIELD_MODES.items() if c >= 0}
    counts["recoveries"] = len(fallback_runs(_recovering(run)))
    t = run.shield_time_s[behind & np.isfinite(run.shield_time_s)]
    counts["layer_time_s"] = {"median": float(np.median(t)), "p95": float(np.percentile(t, 95))} if t.size else None
    return counts


def _recovery_held(run: RunData) -> list[tuple[str, str, float]]:
    dt = run.meta.get("params", {}).get("sim", {}).get("control_period_s", 0.05)
    limit = max(1, math.ceil(RECOVERY_HELD_S / dt - 1e-9))
    held = [(k, n) for k, n in fallback_runs(_recovering(run)) if n >= limit]
    if not held:
        return []
    k, n = max(held, key=lambda r: r[1])
    return [
        (
            "recovery-held",
            f"the safety layer's recovery held the drone {_t(n * dt)} s from {_t(run.t_s[k])} s without handing back",
            float(run.t_s[held[0][0]]),
        )
    ]


def _fallback_cascade(run: RunData) -> list[tuple[str, str, float]]:
    limit = cascade_steps(run)
    # the safety layer's recovery steps report a fallback (the planner is not flying) but are its
    # state feedback, not a replayed plan: not counted in a cascade (a held recovery is its own
    # check). Nor do they end one: a planner that fails on every one of its own steps between
    # recoveries never flies a plan, however often the layer hands the drone back to it. So the
    # runs are counted over the planner's steps only, the recovery's left out of the sequence.
    recovering = _recovering(run)
    planner = np.flatnonzero(~recovering)
    spans = [(k, n) for k, n in fallback_runs(np.asarray(run.fallback, dtype=bool)[planner]) if n >= limit]
    if not spans:
        return []
    # (first row, planner steps, recoveries inside): rows of the log, not positions among the planner's
    cascades = [
        (int(planner[k]), n, len(fallback_runs(recovering[planner[k] : planner[k + n - 1] + 1]))) for k, n in spans
    ]
    k_long, n_long, inside = max(cascades, key=lambda c: c[1])
    text = f"fallback cascade: {n_long} consecutive fallbacks from {_t(run.t_s[k_long])} s"
    if inside:
        text += f" (the planner's own steps; {inside} recover{'y' if inside == 1 else 'ies'} of the layer between them)"
    if len(cascades) > 1:
        planner_fallbacks = int(np.asarray(run.fallback, dtype=bool)[planner].sum())
        text += f" ({len(cascades)} cascades, {planner_fallbacks} fallbacks of the planner in all)"
    return [("fallback-cascade", text, float(run.t_s[cascades[0][0]]))]


def _breach_text(row) -> str:
    """ "phi_dot 6.38 rad/s > 2 rad/s" for a constraint_table row that does not hold."""
    base, _, unit = row.name.partition(" [")
    unit = f" {unit.rstrip(']')}" if unit else ""
    sides = []
    if row.worst_high > row.upper + row.tolerance:
        sides.append(f"{row.worst_high:.3g}{unit} > {row.upper:.3g}{unit}")
    if row.worst_low < row.lower - row.tolerance:
        sides.append(f"{row.worst_low:.3g}{unit} < {row.lower:.3g}{unit}")
    return f"{base} {' and '.join(sides)}"


def _bounds(
    run: RunData, rel_tol: float, only: tuple[str, ...] | None = None, skip: tuple[str, ...] = ()
) -> list[tuple[str, str, float]]:
    out = []
    for row in constraint_table(run, rel_tol):
        if row.holds or row.name in skip or (only is not None and row.name not in only):
            continue
        t = first_breach_s(run, row.name, rel_tol)
        out.append(("bounds", f"{_breach_text(row)} bound (first at {_t(t)} s)", t))
    return sorted(out, key=lambda f: f[2])  # the earliest breach first: most often the cause


def _tail(run: RunData, first_row: int) -> RunData:
    """The log from row first_row on (the same meta): the rows the controller is judged on
    after a start outside the bounds."""
    return RunData(
        **{name: getattr(run, name)[first_row:] for name in RunData.ALL_ARRAYS},
        meta=run.meta,
        extras={name: a[first_row:] for name, a in run.extras.items()},
    )


def _start_outside(run: RunData, rel_tol: float) -> tuple[dict[str, Any] | None, int | None]:
    """(Verdict.start, the first row at which every bound of the state holds) when row 0 broke
    one; (None, None) when the start was inside. The row is None when it never gets back."""
    names, holds = state_bounds_by_row(run, rel_tol)
    if not holds.size or holds[0].all():
        return None, None
    inside = np.flatnonzero(holds.all(axis=1))
    row = int(inside[0]) if inside.size else None
    by_name = {c.name: c for c in constraint_table(run.head(1), rel_tol)}
    broken = [_breach_text(by_name[n]) for n, ok in zip(names, holds[0], strict=True) if not ok]
    on_the_way: list[str] = []
    if row is not None and row > 1:
        before = run.head(row)  # rows 0..row-1, the way back in
        at_start = set(np.array(names)[~holds[0]])
        on_the_way = [
            _breach_text(c)
            for c in constraint_table(before, rel_tol)
            if not c.holds and c.name not in at_start and c.name not in INPUT_BOUNDS
        ]
    start = {
        "broken": broken,
        "inside_s": None if row is None else float(run.t_s[row]),
        "on_the_way": on_the_way,
    }
    return start, row


def _first_handback_s(run: RunData) -> float | None:
    """The time of the first row after a recovery of the safety layer ends (None without one)."""
    runs = fallback_runs(_recovering(run))
    ends = [k + n for k, n in runs if k + n < len(run.t_s)]
    return float(run.t_s[ends[0]]) if ends else None


def first_breach_s(run: RunData, name: str, rel_tol: float = BOUND_REL_TOL) -> float:
    """The time by which bound `name` (a constraint_table row) is first broken: the end of the
    shortest head of the log on which broken_bounds names it (bisection: a bound broken on a head
    stays broken on every longer one). NaN if it holds on the whole log."""
    n = len(run.t_s)
    if n < 2 or name not in broken_bounds(run, rel_tol):
        return float("nan")
    lo, hi = 1, n  # broken on the head of hi rows
    while lo < hi:
        mid = (lo + hi) // 2
        if name in _broken_on_head(run, mid, rel_tol):
            hi = mid
        else:
            lo = mid + 1
    return float(run.t_s[lo - 1])


def _broken_on_head(run: RunData, n_rows: int, rel_tol: float) -> list[str]:
    """broken_bounds on rows 0..n_rows-1, their commands included: the table leaves a log's last
    row's command out (a final row has none), so row n_rows-1 is repeated as that final row."""
    head = run.head(n_rows)
    arrays: dict[str, Any] = {k: np.concatenate([getattr(head, k), getattr(head, k)[-1:]]) for k in RunData.ALL_ARRAYS}
    log = RunData(**arrays, meta=run.meta)
    return broken_bounds(log, rel_tol)


# --- controllers that do not patrol -----------------------------------------------------------


def no_patrol_reason(run: RunData, controller: Any = None, visit_radius_m: float = DEFAULT_RADIUS_M) -> str | None:
    """Why a patrolling controller did not patrol this run, or None (see the module docstring).

    Read from what the controller exposes after the run (`plan.order` of `tsp`, `reachable` of
    `greedy`, their `roadmap`), else from the log alone.
    """
    from sandbox.control.lqr import HoldPosition

    if isinstance(controller, HoldPosition) or run.meta.get("controller") == HoldPosition.name:
        return None  # holding the start is what the floor baseline is for
    pois = run.meta.get("scenario", {}).get("pois", [])
    start = np.asarray(run.meta.get("scenario", {}).get("start_xyz_m", run.state[0, :3])[:2], dtype=float)
    plan = getattr(controller, "plan", None)
    reach = getattr(plan, "order", None) if plan is not None else getattr(controller, "reachable", None)
    if pois and reach is not None and len(reach) == 0:
        roadmap = getattr(controller, "roadmap", None)
        grow = getattr(roadmap, "test_grow_m", None)
        if roadmap is not None and grow is not None and any(fp.contains(start, grow) for fp in roadmap.obstacles):
            return (
                f"no patrol: the start ({start[0]:.2f}, {start[1]:.2f}) m lies inside an obstacle's footprint "
                f"grown by the controller's inflation {roadmap.inflation_m:g} m, so no POI is reachable; "
                f"it held the start"
            )
        return "no patrol: no POI is reachable from the start; it held the start"
    duration = float(run.t_s[-1] - run.t_s[0]) if len(run.t_s) else 0.0
    xy = run.state[:, [S.X, S.Y]]
    finite = np.all(np.isfinite(xy), axis=1)
    if duration < STILL_MIN_DURATION_S or not finite.any():
        return None
    moved = float(np.linalg.norm(xy[finite] - start, axis=1).max())
    far = [p for p in pois if np.linalg.norm(np.asarray(p["xy_m"], dtype=float) - start) > visit_radius_m]
    if moved < STILL_RADIUS_M and far:
        return (
            f"no patrol: the drone stayed within {moved:.2f} m of its start for {duration:.0f} s "
            f"({len(far)} POI(s) farther than {visit_radius_m:g} m)"
        )
    return None


__all__ = [
    "Verdict",
    "verdict",
    "attach_verdict",
    "no_patrol_reason",
    "first_breach_s",
    "cascade_steps",
    "fallback_runs",
    "shield_counts",
    "RECOVERY_HELD_S",
    "BOUND_REL_TOL",
    "FLOOR_Z_M",
    "STILL_RADIUS_M",
    "STILL_MIN_DURATION_S",
]
