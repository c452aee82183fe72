"""`recon compare`: every controller on every scenario (and on seeded random POI layouts).

    recon compare SCENARIO... [--controllers nmpc,tsp,greedy,greedy-arrival,hover]
                  [--random-layouts N --seed S] [--duration S] [--out DIR]
                  [--heat-law calibrated|paper] [--set section.key=value ...] [--save-runs [--force]]
                  [--jobs N | --scheduler tcp://host:port]

writes, in DIR (default runs/compare):
    compare.md     the tables: J per scenario and controller, the paired counts on the random
                   layouts, and every metric of sandbox.metrics per group (median [q1, q3] over
                   layouts)
    compare.json   the same numbers, every run's metrics and the settings
    compare.png/svg the figure (sandbox.plots.compare)

Paired comparisons: in a group every controller flies the same scenario or layout, from the same
start, with the same seed and the same parameters. The heat law is the NMPC's calibrated one by
default (`--heat-law calibrated`: heat.gaussian_normalised = false, the cooling well without the
1/(2 pi sigma^2) factor, so that touring pays; `paper` keeps the law as printed). A controller
that is registered but not available yet (the NMPC until sandbox/control/nmpc.py exposes its
class) is left out with a note, not an error.

Failures are never ranked. Every run gets its verdict (sandbox/verdict.py: a contact, a bound
broken, off the map, below the floor, a fallback cascade, a non-finite state make it FAILED), and
a patrolling controller that did not patrol (no POI reachable from its start, e.g. `tsp` with the
start inside its obstacle inflation, or a drone that never left its start) is marked "no
patrol". Such a run's cell reads "FAILED (contact, ...)" or "no patrol" instead of a number;
medians, the best and worst counts and the figure use only the runs that passed (the JSON keeps
every run's raw metrics, verdict and status). The command exits 3 when a run FAILED.

Random layouts of a scenario keep its map, obstacles, start, parameters and per-POI gains and
initial heats, and draw new POI positions: uniform in the map less a margin, at least a minimum
spacing apart and clear of every obstacle footprint by `obstacle_clearance_m`; layout k of seed
S uses numpy's default_rng([S, k]), so every controller (and every later run) sees the same one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.cli.common import (
    EXIT_OK,
    EXIT_RUN_FAILED,
    CLIError,
    check_controller_sets,
    output_folder,
    parse_set,
    split_list,
)
from sandbox.metrics import METRICS, format_value, jsonable, patrol_metrics
from sandbox.scenario import Scenario
from sandbox.sweep import Case, CaseProgress, CaseResult, Runner, RunnerError, SerialRunner, make_runner

DEFAULT_CONTROLLERS = ("nmpc", "tsp", "greedy", "greedy-arrival", "hover")
DEFAULT_DURATION_S = 120.0
#: The heat law the comparison runs under: the parameter overrides of the NMPC's presets
#: ("calibrated" = preset "default", "paper" = preset "paper-literal": the cooling well with its
#: printed 1 / (2 pi sigma^2) factor), so that the baselines and the NMPC always fly the same law.
#: The values here are used only when sandbox.control.nmpc cannot be imported.
HEAT_LAWS: dict[str, dict[str, Any]] = {
    "calibrated": {"heat.gaussian_normalised": False},
    "paper": {"heat.gaussian_normalised": True},
}
HEAT_LAW_PRESETS = {"calibrated": "default", "paper": "paper-literal"}

ProgressFn = Callable[[int, int, "RunRecord"], None]


# ================================================================================================
# Random layouts
# ================================================================================================
def random_layouts(
    base: Scenario,
    n: int,
    seed: int = 0,
    min_spacing_m: float | None = None,
    margin_m: float | None = None,
    obstacle_clearance_m: float = 1.0,
    max_tries: int = 20000,
) -> list[Scenario]:
    """n scenarios like `base` with new POI positions (see the module docstring).

    Defaults scale with the map: min_spacing_m = min(2, 0.5 sqrt(area / N_poi)) m and
    margin_m = min(1, 0.2 * the shorter side) m. Raises ValueError if the POIs do not fit.
    """
    from sandbox.scenario import check_world

    if n < 0:
        raise ValueError(f"the number of random layouts must be >= 0, got {n}")
    sx, sy = base.map_size_m
    count = len(base.pois)
    spacing = min(2.0, 0.5 * math.sqrt(sx * sy / max(count, 1))) if min_spacing_m is None else min_spacing_m
    margin = min(1.0, 0.2 * min(sx, sy)) if margin_m is None else margin_m
    if 2 * margin >= min(sx, sy):
        raise ValueError(f"margin {margin:g} m leaves no room on the {sx:g} x {sy:g} m map")
    boxes = base.footprints(band_m=0.5)
    layouts = []
    for k in range(n):
        rng = np.random.default_rng([seed, k])
        placed: list[np.ndarray] = []
        tries = 0
        while len(placed) < count:
            tries += 1
            if tries > max_tries:
                raise ValueError(
                    f"could not place {count} POIs at least {spacing:g} m apart, {margin:g} m from the "
                    f"map's edges and {obstacle_clearance_m:g} m from obstacles on '{base.name}' "
                    f"(layout {k}); lower the spacing"
                )
            p = np.array([rng.uniform(margin, sx - margin), rng.uniform(margin, sy - margin)])
            if any(np.linalg.norm(p - q) < spacing for q in placed):
                continue
            if any(fp.contains(p, obstacle_clearance_m) for fp in boxes):
                continue
            placed.append(p)
        pois = tuple(
            dataclasses.replace(poi, xy_m=(round(float(p[0]), 3), round(float(p[1]), 3)))
            for poi, p in zip(base.pois, placed, strict=False)
        )
        layout = dataclasses.replace(
            base,
            name=f"{base.name}-layout{k:02d}",
            pois=pois,
            description=f"{base.name} with random POI layout {k} (seed {seed})",
        )
        # the base's warnings are about its own POIs: check the new ones (refuses a POI in a box)
        layouts.append(dataclasses.replace(layout, warnings=check_world(layout)))
    return layouts


# ================================================================================================
# Running
# ================================================================================================
@dataclass
class RunRecord:
    """One controller on one scenario or layout."""

    group: str
    scenario: str  # the scenario or layout name
    layout: int | None  # None for the scenario's own layout
    controller: str
    pois_xy_m: list[list[float]]
    metrics: dict[str, Any] = field(default_factory=dict)
    plan: dict[str, Any] = field(default_factory=dict)  # tsp: tour and period model; unreachable POIs
    wall_s: float = 0.0
    error: str | None = None
    verdict: dict[str, Any] | None = None  # sandbox.verdict.Verdict.as_dict()
    cpu_s: float = 0.0  # CPU time of the flight's thread, s (sandbox.sweep.CaseResult.cpu_s)
    no_patrol: str | None = None  # why the controller did not patrol (sandbox.verdict.no_patrol_reason)

    @property
    def status(self) -> str:
        """ "ok", "error" (the run raised), "failed" (its verdict) or "no patrol"."""
        if self.error is not None:
            return "error"
        if self.verdict is not None and not self.verdict["ok"]:
            return "failed"
        return "no patrol" if self.no_patrol else "ok"

    @property
    def label(self) -> str:
        """A table cell for a run that is not ranked: "FAILED (contact, bounds)", "no patrol", "error"."""
        return {"failed": (self.verdict or {}).get("label", "FAILED"), "no patrol": "no patrol", "error": "error"}.get(
            self.status, ""
        )


@dataclass
class Group:
    """Runs that are compared with each other: one scenario, or the random layouts of one."""

    name: str
    base: str
    kind: str  # "scenario" or "random"
    layouts: int


@dataclass
class Comparison:
    controllers: list[str]
    unavailable: dict[str, str]
    groups: list[Group]
    records: list[RunRecord]
    settings: dict[str, Any]
    #: Where the runner's time went (sandbox.sweep.MapTiming; None for a runner without it)
    timing: Any = None

    def runs(self, group: str, controller: str) -> list[RunRecord]:
        return [r for r in self.records if r.group == group and r.controller == controller]

    def values(self, group: str, controller: str, key: str) -> np.ndarray:
        """The metric over the group's runs: NaN for missing values and for every run that is not
        ranked (it raised, FAILED its verdict or did not patrol)."""
        out = []
        for r in self.runs(group, controller):
            v = r.metrics.get(key) if r.status == "ok" else None
            out.append(np.nan if v is None else float(v))
        return np.array(out, dtype=float)

    def summary(self, group: str, controller: str, key: str) -> dict[str, float]:
        """median, q1, q3 over the finite values of the ranked runs (inf kept), with n, the number
        of runs and how many FAILED, did not patrol or raised."""
        v = self.values(group, controller, key)
        status = [r.status for r in self.runs(group, controller)]
        counts = {
            "failed": status.count("failed"),
            "no_patrol": status.count("no patrol"),
            "errors": status.count("error"),
        }
        ok = v[~np.isnan(v)]
        if ok.size == 0:
            return {
                "median": float("nan"),
                "q1": float("nan"),
                "q3": float("nan"),
                "n": 0,
                "runs": int(v.size),
                **counts,
            }
        q1, med, q3 = np.percentile(ok, [25, 50, 75])
        return {
            "median": float(med),
            "q1": float(q1),
            "q3": float(q3),
            "n": int(ok.size),
            "runs": int(v.size),
            **counts,
        }

    def best(self, group: str, key: str = "J") -> list[str]:
        """The controllers with the lowest median of `key` over their ranked runs in the group (ties
        included); empty unless at least two controllers have ranked runs. Never a FAILED run."""
        med = {c: self.summary(group, c, key)["median"] for c in self.controllers}
        med = {c: m for c, m in med.items() if not math.isnan(m)}
        if len(med) < 2:
            return []
        low = min(med.values())
        return [c for c, m in med.items() if m == low]

    def cell(self, group: Group, controller: str, key: str) -> str:
        """A table cell: the value (scenario) or median [q1, q3] (random layouts); a run that is not
        ranked reads e.g. "FAILED (contact)" or "no patrol", and layouts count them."""
        runs = self.runs(group.name, controller)
        if group.kind == "scenario" and len(runs) == 1 and runs[0].status != "ok":
            return runs[0].label
        summary = self.summary(group.name, controller, key)
        notes = [
            f"{summary[k]} {word}"
            for k, word in (("failed", "FAILED"), ("no_patrol", "no patrol"), ("errors", "error"))
            if summary[k]
        ]
        if notes and summary["failed"] + summary["no_patrol"] + summary["errors"] == summary["runs"]:
            return f"{', '.join(notes)} of {summary['runs']}"
        return _cell(summary, group.kind) + (f" ({', '.join(notes)})" if notes else "")


def heat_law_overrides(name: str) -> dict[str, Any]:
    """The parameter overrides of a heat law (see HEAT_LAWS)."""
    if name not in HEAT_LAWS:
        raise ValueError(f"unknown heat law '{name}'; choose one of: {', '.join(HEAT_LAWS)}")
    try:
        from sandbox.control.nmpc import preset_params
    except ImportError:  # the NMPC module is optional here: fall back to the fixed choice
        return dict(HEAT_LAWS[name])
    return dict(preset_params(HEAT_LAW_PRESETS[name]))


def check_controllers(names: Sequence[str]) -> tuple[list[str], dict[str, str]]:
    """(usable names, {unavailable name: reason}); ValueError for a name nobody registered."""
    from sandbox.cli.plugins import is_spec, load_class
    from sandbox.control.registry import (
        ControllerNotAvailable,
        is_registered,
        make_controller,
        unknown_controller,
    )

    usable, unavailable = [], {}
    for name in names:
        if is_spec(name):  # a user's module:Class or file.py:Class (sandbox/cli/plugins.py)
            try:
                load_class(name)
            except Exception as exc:  # CLIError: its message says what is wrong with the spec
                raise ValueError(str(exc)) from exc
            if name not in usable:
                usable.append(name)
            continue
        if not is_registered(name):
            raise ValueError(unknown_controller(name, own=True))
        if name in usable or name in unavailable:
            continue
        try:
            make_controller(name)
        except ControllerNotAvailable as exc:
            unavailable[name] = str(exc)
            continue
        except ValueError:
            pass  # available; its default settings may need the scenario's table
        usable.append(name)
    return usable, unavailable


def compare(
    scenarios: Sequence[str | Scenario],
    controllers: Sequence[str] = DEFAULT_CONTROLLERS,
    duration_s: float | None = None,
    random_layouts_n: int = 0,
    seed: int = 0,
    heat_law: str = "calibrated",
    overrides: dict[str, Any] | None = None,
    visit_radius_m: float = 1.0,
    progress: ProgressFn | None = None,
    save_runs_dir: str | Path | None = None,
    runner: Runner | None = None,
    force: bool = False,
) -> Comparison:
    """Fly every controller on every scenario (and on its random layouts); returns the Comparison.

    Scenario names are loaded with the heat law's overrides, then `overrides` (a Scenario given
    as an object is taken as it is). Each run's controller settings are the scenario's
    [controller.NAME] table. A run that raises is recorded with its error and the others go on.

    The runs are cases of `runner` (sandbox/sweep.py; default: serial in this process): a local
    or remote Dask cluster gives the same records (the flights are seeded), in the same order.
    With `save_runs_dir`, every run folder SAVE/<scenario>/<controller> is claimed before any
    flight as `recon run` claims its folder (refused when it holds a run unless `force`, locked
    against a second writer: sandbox.log.claim_run_dir, RunDirError); the logs are written here
    in the calling process, so a remote cluster needs no shared file system.
    """
    from sandbox.cli.plugins import spec_label
    from sandbox.log import claim_run_dir, save_run
    from sandbox.scenario import load_scenario

    duration = DEFAULT_DURATION_S if duration_s is None else float(duration_s)
    if duration <= 0:
        raise ValueError(f"the duration must be positive, got {duration:g} s")
    if random_layouts_n < 0:
        raise ValueError(f"--random-layouts must be >= 0, got {random_layouts_n}")
    if not scenarios:
        raise ValueError("name at least one scenario")
    changes = {**heat_law_overrides(heat_law), **(overrides or {})}
    usable, unavailable = check_controllers(controllers)
    bases = [s if isinstance(s, Scenario) else load_scenario(s, changes) for s in scenarios]
    for base in bases:  # the world check's doubts, one line each (worlds/README.md, "World check")
        for warning in base.warnings:
            print(f"recon compare: warning: {base.name}: {warning}", file=sys.stderr)

    plan: list[tuple[Group, Scenario, int | None]] = []
    groups = []
    for base in bases:
        g = Group(base.name, base.name, "scenario", 1)
        groups.append(g)
        plan.append((g, base, None))
        if random_layouts_n:
            rg = Group(f"{base.name}, {random_layouts_n} random layouts", base.name, "random", random_layouts_n)
            groups.append(rg)
            plan += [(rg, sc, k) for k, sc in enumerate(random_layouts(base, random_layouts_n, seed))]

    cases, records = [], []
    for group, scenario, layout in plan:
        for name in usable:
            records.append(RunRecord(group.name, scenario.name, layout, name, [list(p.xy_m) for p in scenario.pois]))
            cases.append(
                Case(
                    f"{scenario.name}/{name}",
                    fly_case,
                    (scenario, name, duration, seed, visit_radius_m, save_runs_dir is not None),
                    kind=name,  # a controller's flights cost about the same per simulated second
                    size=duration,
                )
            )

    def fill(i: int, result: CaseResult) -> RunRecord:
        rec = records[i]
        rec.wall_s, rec.cpu_s = result.wall_s, result.cpu_s
        if result.error is not None:
            rec.error = result.error
        else:
            rec.metrics, rec.plan, rec.verdict, rec.no_patrol = (
                result.value[k] for k in ("metrics", "plan", "verdict", "no_patrol")
            )
        return rec

    order = {case.label: i for i, case in enumerate(cases)}

    def on_case(n_done: int, n_total: int, result: CaseResult) -> None:
        rec = fill(order[result.label], result)
        if progress is not None:
            progress(n_done, n_total, rec)

    with contextlib.ExitStack() as stack:
        # the run folders are claimed (refused if they hold a run, unless force; locked) before
        # anything flies, as `recon run` does (sandbox.log.claim_run_dir)
        save_dirs = []
        if save_runs_dir is not None:
            save_dirs = [
                stack.enter_context(claim_run_dir(Path(save_runs_dir) / c.args[0].name / spec_label(c.args[1]), force))
                for c in cases
            ]
        own = runner is None
        active = SerialRunner() if runner is None else runner
        try:
            results = active.map(cases, on_case)
        finally:
            if own:
                active.close()
        for i, result in enumerate(results):
            fill(i, result)
            if save_dirs and result.ok and result.value.get("data") is not None:
                try:
                    save_run(result.value["data"], save_dirs[i])
                except OSError as exc:  # a run that could not be saved is reported as that run's error
                    records[i].error = f"{type(exc).__name__}: {exc}"

    settings = {
        "scenarios": [b.name for b in bases],
        "controllers_requested": list(controllers),
        "duration_s": duration,
        "random_layouts": random_layouts_n,
        "seed": seed,
        "heat_law": heat_law,
        "overrides": changes,
        "visit_radius_m": visit_radius_m,
        "rearm_m": max(1.5, visit_radius_m),
        "runner": active.description,  # where the runs flew (the results do not depend on it)
    }
    timing = getattr(active, "last_timing", None)
    return Comparison(usable, unavailable, groups, records, settings, timing)


def fly_case(
    scenario: Scenario,
    controller: str,
    duration_s: float,
    seed: int = 0,
    visit_radius_m: float = 1.0,
    keep_data: bool = False,
) -> dict[str, Any]:
    """Fly one controller on one scenario: the unit of work of `compare` and `recon sweep`.

    A module-level function of picklable arguments, so that a Dask worker can run it
    (sandbox/sweep.py).

    Parameters
    ----------
    scenario : Scenario
        The scenario (or layout) as loaded, overrides applied.
    controller : str
        A registry name or a user's ``module:Class`` / ``file.py:Class``.
    duration_s : float
        Simulated time, s.
    seed : int
        The run's seed (sensor noise).
    visit_radius_m : float
        Visit radius of the patrol metrics, m (re-armed beyond max(1.5, radius)).
    keep_data : bool
        Also return the run's RunData under "data" (to save its log).

    Returns
    -------
    dict
        "metrics" (sandbox.metrics.patrol_metrics, JSON-ready), "plan" (tsp's tour, unreachable
        POIs), "verdict" (Verdict.as_dict()), "no_patrol" (the reason or None), "data".
    """
    from sandbox.cli.common import import_pybullet_quietly

    import_pybullet_quietly()  # in a fresh Dask worker too: its build banner is noise in every log
    from sandbox.cli.plugins import is_spec, make_from_spec, spec_label
    from sandbox.control.registry import make_controller, scenario_settings
    from sandbox.loop import run
    from sandbox.verdict import attach_verdict, no_patrol_reason

    settings = scenario_settings(scenario.controller, spec_label(controller))
    ctrl = make_from_spec(controller, settings) if is_spec(controller) else make_controller(controller, settings)
    data = run(scenario, ctrl, duration_s, seed=seed)
    out: dict[str, Any] = {
        "metrics": jsonable(patrol_metrics(data, radius_m=visit_radius_m, rearm_m=max(1.5, visit_radius_m))),
        "plan": _plan_info(ctrl),
        "verdict": attach_verdict(data).as_dict(),
    }
    out["no_patrol"] = data.meta["no_patrol"] = no_patrol_reason(data, ctrl, visit_radius_m)
    out["data"] = data if keep_data else None
    return out


def _plan_info(controller) -> dict[str, Any]:
    info: dict[str, Any] = {}
    plan = getattr(controller, "plan", None)
    if plan is not None:
        info.update(
            {
                "tour": plan.order_names,
                "tour_length_m": plan.length_m,
                "period_model_s": plan.period_s,
                "unreachable": plan.unreachable,
            }
        )
    elif getattr(controller, "unreachable", None) is not None:
        info["unreachable"] = list(controller.unreachable)
    decisions = getattr(controller, "decisions", None)
    if decisions is not None:
        info["decisions"] = len(decisions)
    return info


# ================================================================================================
# Tables
# ================================================================================================
def _cell(summary: dict[str, float], kind: str) -> str:
    if summary["n"] == 0:
        return "-"
    if kind == "scenario":
        return format_value(summary["median"])
    text = f"{format_value(summary['median'])} [{format_value(summary['q1'])}, {format_value(summary['q3'])}]"
    if summary["n"] < summary["runs"]:
        text += f" ({summary['n']}/{summary['runs']})"
    return text


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def paired_counts(cmp: Comparison, group: str, key: str = "J") -> dict[str, dict[str, int]]:
    """Per controller, in how many runs of the group it is best / worst on `key` (lower is better).

    Only ranked runs compete (not FAILED, not "no patrol", no error, a value present): a layout
    counts when at least two controllers have a ranked run on it, and then for those only
    ("paired"). "failed" and "no_patrol" count the layouts where the controller's run was FAILED
    (or raised) or did not patrol: a failed run is never best.
    """
    counts = {c: {"best": 0, "worst": 0, "paired": 0, "failed": 0, "no_patrol": 0} for c in cmp.controllers}
    if not cmp.controllers:
        return counts
    table = np.array([cmp.values(group, c, key) for c in cmp.controllers])  # (C, runs)
    status = [[r.status for r in cmp.runs(group, c)] for c in cmp.controllers]
    for i, c in enumerate(cmp.controllers):
        counts[c]["failed"] = sum(s in ("failed", "error") for s in status[i])
        counts[c]["no_patrol"] = status[i].count("no patrol")
    for col in table.T:
        ranked = np.flatnonzero(~np.isnan(col))
        if ranked.size < 2:
            continue
        vals = col[ranked]
        for k in ranked:
            counts[cmp.controllers[k]]["paired"] += 1
        for k in ranked[vals == vals.min()]:
            counts[cmp.controllers[k]]["best"] += 1
        for k in ranked[vals == vals.max()]:
            counts[cmp.controllers[k]]["worst"] += 1
    return counts


def j_table_lines(cmp: Comparison) -> list[str]:
    """The J table (a row per scenario or layout group, a column per controller; the lowest median
    among the passed runs in bold): compare.md's first table, and what `recon compare` prints."""
    rows = []
    for g in cmp.groups:
        cells = [cmp.cell(g, c, "J") for c in cmp.controllers]
        best = cmp.best(g.name, "J")
        rows.append([g.name] + [f"**{t}**" if c in best else t for c, t in zip(cmp.controllers, cells, strict=False)])
    return _table(["scenario", *cmp.controllers], rows)


def markdown(cmp: Comparison) -> str:
    from sandbox.verdict import Verdict

    s = cmp.settings
    ctrl = cmp.controllers
    law = ", ".join(f"{k} = {json.dumps(v)}" for k, v in s["overrides"].items()) or "none (the law as printed)"
    lines = [
        "# Controller comparison",
        "",
        f"Made by `recon compare {' '.join(s['scenarios'])} --controllers {','.join(s['controllers_requested'])}"
        + (f" --random-layouts {s['random_layouts']} --seed {s['seed']}" if s["random_layouts"] else "")
        + f" --duration {s['duration_s']:g}`"
        + (f" --heat-law {s['heat_law']}" if s["heat_law"] != "calibrated" else "")
        + ".",
        "",
        f"- {s['duration_s']:g} s simulated per run, seed {s['seed']}; parameter overrides: {law}.",
        f"- Flown on: {s.get('runner', 'serial')} (sandbox/sweep.py; the results do not depend on it).",
        f"- Visits: planar distance below {s['visit_radius_m']:g} m, re-armed beyond {s['rearm_m']:g} m.",
        (
            "- Random layouts: median [q1, q3] over the layouts; every controller flies the same layouts "
            "(paired). A value marked (k/N) exists in k of the N runs only (e.g. J after full coverage)."
        ),
        (
            "- ↓: lower is better, ↑: higher is better. Definitions of every metric: sandbox/metrics.py "
            "and docs/baselines.md."
        ),
        (
            "- A run that FAILED its verdict (sandbox/verdict.py: contact, a bound broken, off the map, below "
            'the floor, a fallback cascade) or did not patrol is never ranked: its cell reads "FAILED (...)" '
            'or "no patrol", and medians, best and worst count only the runs that passed.'
        ),
    ]
    for name, reason in cmp.unavailable.items():
        lines.append(f"- **{name}: column pending.** {reason[0].upper() + reason[1:]}.")
    failed = [r for r in cmp.records if r.error]
    for r in failed:
        lines.append(f"- run failed: {r.controller} on {r.scenario}: {r.error}")
    unreachable = {}
    for r in cmp.records:
        if r.layout is None and r.plan.get("unreachable"):
            unreachable[r.scenario] = r.plan["unreachable"]
    for sc, names in unreachable.items():
        lines.append(f"- {sc}: POIs {', '.join(names)} cannot be reached from the start (no obstacle-free path).")
    for r in cmp.records:
        where = r.scenario if r.layout is None else f"{r.group}, layout {r.layout:02d}"
        if r.status == "failed":
            why = Verdict.from_dict(r.verdict or {}).line().removeprefix("VERDICT: FAILED: ")
            lines.append(f"- **FAILED: {r.controller} on {where}:** {why}.")
        elif r.status == "no patrol":
            lines.append(f"- **{r.controller} on {where}: {r.no_patrol}** (no J reported).")
    if not ctrl:
        return "\n".join(lines) + "\n"
    lines += [
        "",
        "## Time-averaged summed heat J (lower is better)",
        "",
        "Bold: the lowest median J among the controllers whose runs passed (at least two of them).",
        "",
    ]
    lines += j_table_lines(cmp)
    random_groups = [g for g in cmp.groups if g.kind == "random"]
    if random_groups:
        lines += [
            "",
            "## Paired counts on the random layouts (J)",
            "",
            (
                "In how many layouts each controller has the lowest (best) and the highest (worst) J, among the "
                "runs that passed (FAILED and no-patrol runs counted apart, never ranked)."
            ),
            "",
        ]
        rows = []
        for g in random_groups:
            counts = paired_counts(cmp, g.name)
            rows.append(
                [g.name]
                + [
                    f"best {counts[c]['best']}, worst {counts[c]['worst']} of {counts[c]['paired']}"
                    + (f"; FAILED {counts[c]['failed']}" if counts[c]["failed"] else "")
                    + (f"; no patrol {counts[c]['no_patrol']}" if counts[c]["no_patrol"] else "")
                    for c in ctrl
                ]
            )
        lines += _table(["layouts", *ctrl], rows)
    for g in cmp.groups:
        lines += ["", f"## {g.name}: every metric", ""]
        rows = [
            [m.label + {"lower": " ↓", "higher": " ↑"}.get(m.better, "")] + [cmp.cell(g, c, m.key) for c in ctrl]
            for m in METRICS
        ]
        lines += _table(["metric", *ctrl], rows)
        if g.kind == "scenario":
            for r in cmp.records:
                if r.group == g.name and r.plan.get("tour"):
                    lines += [
                        "",
                        (
                            f"tsp tour: {' -> '.join(r.plan['tour'])}, {r.plan['tour_length_m']:.2f} m, "
                            f"modelled period {r.plan['period_model_s']:.1f} s."
                        ),
                    ]
    return "\n".join(lines) + "\n"


def to_json(cmp: Comparison) -> dict[str, Any]:
    return jsonable(
        {
            "settings": cmp.settings,
            "controllers": cmp.controllers,
            "unavailable": cmp.unavailable,
            "groups": [
                {
                    **dataclasses.asdict(g),
                    "summary": {c: {m.key: cmp.summary(g.name, c, m.key) for m in METRICS} for c in cmp.controllers},
                    "paired_counts_J": paired_counts(cmp, g.name) if g.kind == "random" else None,
                }
                for g in cmp.groups
            ],
            "runs": [{**dataclasses.asdict(r), "status": r.status} for r in cmp.records],
            # wall-clock measures of the runner (sandbox.sweep.MapTiming), like the runs' wall_s
            "timing": None if cmp.timing is None else cmp.timing.as_dict(),
        }
    )


def write_outputs(cmp: Comparison, out_dir: str | Path) -> list[Path]:
    """compare.md, compare.json and the figure compare.png/svg in out_dir; returns the paths."""
    from sandbox.plots import save_figure
    from sandbox.plots.compare import compare_figure

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md, js = out / "compare.md", out / "compare.json"
    md.write_text(markdown(cmp))
    js.write_text(json.dumps(to_json(cmp), indent=1, allow_nan=False))
    paths = [md, js]
    if cmp.controllers:
        paths += save_figure(compare_figure(cmp), out / "compare")
    return paths


# ================================================================================================
# Command line
# ================================================================================================
def record_text(rec: RunRecord) -> str:
    """A finished run as the progress shows it: its J, its error, or its FAILED label."""
    if rec.status == "ok":
        return f"J = {rec.metrics.get('J', float('nan')):.3f}"
    if rec.status == "error":
        return f"FAILED (error: {rec.error})"
    return f"{rec.label} (J {rec.metrics.get('J', float('nan')):.3f} not ranked)"  # FAILED or no patrol


def add_runner_flags(p) -> None:
    """--jobs and --scheduler (sandbox/sweep.py), shared by `recon compare` and `recon sweep`."""
    p.add_argument(
        "--jobs",
        type=int,
        default=1,
        metavar="N",
        help="fly N runs at once on a local Dask cluster of N processes (default 1: serial, no Dask)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDR",
        help="run on an existing Dask scheduler, e.g. tcp://host:8786 (its workers need this package)",
    )


def start_runner(args) -> Runner:
    """The runner of --jobs / --scheduler, its failure to start as one line (CLIError): Dask
    missing, a scheduler that does not answer, a bad address."""
    try:
        # a local cluster starts while the command loads its scenarios (RunnerError at the first map)
        return make_runner(args.jobs, args.scheduler, background=True)
    except (ValueError, RuntimeError, OSError) as exc:
        text = str(exc)
        if args.scheduler and "--scheduler" not in text:  # Dask's own message does not say which flag
            text = f"--scheduler '{args.scheduler}': {text}"
        raise CLIError(text) from exc


def cmd_compare(args) -> int:

    names = split_list(args.controllers, "--controllers", "tsp,greedy,hover")
    if args.force and not args.save_runs:
        raise CLIError("--force replaces the run logs --save-runs writes: without --save-runs there are none")
    with output_folder(Path(args.out)) as out:  # removed again if a bad input is found below
        return _compare(args, names, out)


def _compare(args, names: list[str], out: Path) -> int:
    from sandbox.log import RunDirError
    from sandbox.scenario import ScenarioError, load_scenario

    try:
        overrides = parse_set(args.set)
        check_controller_sets(overrides, [load_scenario(s, overrides) for s in args.scenarios])
    except (ScenarioError, KeyError, TypeError, ValueError) as exc:
        raise CLIError(str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)) from exc
    try:
        usable, unavailable = check_controllers(names)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    for _name, reason in unavailable.items():
        print(f"recon compare: {reason}; its column is left out of the table", file=sys.stderr)
    if not usable:
        raise CLIError("none of the requested controllers is available")

    bar = CaseProgress()

    def progress(i: int, n: int, rec: RunRecord) -> None:
        where = rec.scenario if rec.layout is None else f"{rec.group.split(',')[0]} layout {rec.layout:02d}"
        bar.show(i, n, f"{where:<24} {rec.controller:<15}", record_text(rec), rec.wall_s)

    try:
        with start_runner(args) as runner:
            cmp = compare(
                args.scenarios,
                usable,
                args.duration,
                args.random_layouts,
                args.seed,
                args.heat_law,
                parse_set(args.set),
                args.visit_radius,
                None if args.quiet else progress,
                out / "runs" if args.save_runs else None,
                runner=runner,
                force=args.force,
            )
    except (RunDirError, RunnerError) as exc:  # a run folder is refused, or the local cluster did not start
        raise CLIError(str(exc)) from exc
    except (ScenarioError, KeyError, TypeError, ValueError) as exc:  # a KeyError's message without its quotes
        raise CLIError(str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)) from exc
    cmp.unavailable.update(unavailable)
    cmp.settings["controllers_requested"] = names
    paths = write_outputs(cmp, out)
    if cmp.controllers:  # the headline, as `recon sweep` prints its table; the rest is in compare.md
        print("Time-averaged summed heat J (lower is better; FAILED runs are never ranked):")
        print("\n".join(j_table_lines(cmp)) + "\n")
    print("\n".join(str(p) for p in paths))
    if cmp.timing is not None and not args.quiet:
        print(f"recon compare: {cmp.timing.line()}", file=sys.stderr)
    errors = [r for r in cmp.records if r.error]
    failed = [r for r in cmp.records if r.status == "failed"]
    if errors:
        print(
            f"recon compare: {len(errors)} of {len(cmp.records)} runs raised an error (see {out / 'compare.md'})",
            file=sys.stderr,
        )
    if failed:
        print(
            f"recon compare: {len(failed)} of {len(cmp.records)} runs FAILED their verdict and are not ranked "
            f"(see {out / 'compare.md'})",
            file=sys.stderr,
        )
    return 1 if errors else EXIT_RUN_FAILED if failed else EXIT_OK


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "compare",
        help="fly several controllers on scenarios and random layouts; write a table (Markdown, JSON) and a figure",
        epilog="A run that FAILED its verdict (sandbox/verdict.py) or did not patrol is marked "
        "and never ranked. Exit status 0: every run passed; 3: some run FAILED; 1: some "
        "run raised an error; 2: a user error.",
    )
    p.add_argument("scenarios", nargs="+", metavar="SCENARIO", help="names from `recon list` or paths to TOML files")
    p.add_argument(
        "--controllers",
        default=",".join(DEFAULT_CONTROLLERS),
        help=f"comma-separated controller names (default {','.join(DEFAULT_CONTROLLERS)})",
    )
    p.add_argument(
        "--random-layouts",
        type=int,
        default=0,
        metavar="N",
        help="also fly N seeded random POI layouts of each scenario (default 0)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the layouts and of every run (default 0)")
    p.add_argument("--duration", type=float, help=f"simulated seconds per run (default {DEFAULT_DURATION_S:g})")
    p.add_argument("--out", default="runs/compare", help="output folder (default runs/compare)")
    p.add_argument(
        "--heat-law",
        choices=tuple(HEAT_LAWS),
        default="calibrated",
        help="calibrated (default: the NMPC's, cooling well unnormalised) or paper (as printed)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a parameter for every run, e.g. --set heat.rate_factor=0.1 (repeatable)",
    )
    p.add_argument("--visit-radius", type=float, default=1.0, help="visit radius in m (default 1)")
    p.add_argument("--save-runs", action="store_true", help="also write every run's log under OUT/runs/")
    p.add_argument(
        "--force",
        action="store_true",
        help="with --save-runs: replace runs already in OUT/runs/ (otherwise refused, as `recon run` does)",
    )
    add_runner_flags(p)
    p.add_argument("--quiet", action="store_true", help="no progress")
    p.set_defaults(func=cmd_compare)
