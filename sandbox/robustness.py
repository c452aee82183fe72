"""The robustness matrix: every controller on every scenario under each disturbance (issue 17).

>>> from sandbox.robustness import robustness, table_lines
>>> result = robustness(["conglomerate"], ["nmpc"], levels=(1.0,))  # doctest: +SKIP
>>> print("\\n".join(table_lines(result)))  # doctest: +SKIP

A case is a disturbance kind at a level (`case_overrides`): the issue's levels at 1.0,

    wind       mean 2 m/s along +x with 1 m/s gusts (Gauss-Markov, 2 s correlation time)
    mass+20    plant mass x 1.2              mass-20    plant mass x 0.8
    delay      the command applied one control period late
    noise      observed position noise 2 cm, attitude noise 1 deg (std, white)
    all        wind + mass+20 + delay + noise together

scaled by the level (wind and noise in proportion, the mass change in proportion, the delay
rounded to whole periods). Every (scenario, controller) is also flown undisturbed ("none"),
which is the reference of J (the time-averaged summed heat).

Beyond the issue's matrix, three model errors it did not ask for (`EXTRA_KINDS`, by name in
`--kinds`):

    inertia+50  plant inertia x 1.5 (all three axes)   inertia-30  plant inertia x 0.7
    rotor-lag   each rotor's thrust follows its command with a 20 ms first-order lag

A grid of levels per kind is the envelope: `envelope` reads, per scenario, controller and kind,
the largest level up to which every run holds and the first level that fails. Each run uses the same seed, so a
cell is reproducible.

A cell passes the issue's targets when the run has no contact step, no fall (verdict codes
below-floor, non-finite, left-map), every bound held within 1% (the verdict's bounds check),
no fallback cascade, and J <= 1.25 x the undisturbed J. `recon robustness` exits with status 3
when a cell fails (an undisturbed run that fails is reported too, and fails the matrix).

Runs go through `map_runs` (a plain loop, or a multiprocessing pool with jobs > 1): one small
function, so a distributed sweep runner can take its place.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

#: The issue's disturbance at level 1.0, by kind: 'disturbances.*' overrides of a scenario.
WIND_MEAN_M_S = 2.0
WIND_GUST_M_S = 1.0
WIND_GUST_TIME_S = 2.0
MASS_CHANGE = 0.2
DELAY_PERIODS = 1
NOISE_POSITION_M = 0.02
NOISE_ATTITUDE_RAD = math.radians(1.0)

KINDS = ("wind", "mass+20", "mass-20", "delay", "noise", "all")
#: Per level beyond the matrix: inertia x (1 + 0.5 level) and x (1 - 0.3 level), a 20 ms rotor lag.
INERTIA_UP = 0.5
INERTIA_DOWN = 0.3
ROTOR_LAG_S = 0.02
EXTRA_KINDS = ("inertia+50", "inertia-30", "rotor-lag")
REFERENCE = "none"
#: Targets of issue 17.
J_RATIO_MAX = 1.25
BOUND_REL_TOL = 0.01
FALL_CODES = ("below-floor", "non-finite", "left-map")


def _wind(level: float) -> dict[str, Any]:
    return {
        "disturbances.wind.mean_m_s": [WIND_MEAN_M_S * level, 0.0, 0.0],
        "disturbances.wind.gust_std_m_s": WIND_GUST_M_S * level,
        "disturbances.wind.gust_time_constant_s": WIND_GUST_TIME_S,
    }


def _mass(sign: float) -> Callable[[float], dict[str, Any]]:
    return lambda level: {"disturbances.mismatch.mass_scale": 1.0 + sign * MASS_CHANGE * level}


def _delay(level: float) -> dict[str, Any]:
    return {"disturbances.latency.periods": max(0, round(DELAY_PERIODS * level))}


def _noise(level: float) -> dict[str, Any]:
    return {
        "disturbances.estimation.position_std_m": NOISE_POSITION_M * level,
        "disturbances.estimation.attitude_std_rad": NOISE_ATTITUDE_RAD * level,
    }


def _inertia(change: float) -> Callable[[float], dict[str, Any]]:
    return lambda level: {"disturbances.mismatch.inertia_scale": 1.0 + change * level}


def _rotor_lag(level: float) -> dict[str, Any]:
    return {"disturbances.actuators.rotor_lag_s": ROTOR_LAG_S * level}


_BUILDERS: dict[str, Callable[[float], dict[str, Any]]] = {
    "wind": _wind,
    "mass+20": _mass(+1.0),
    "mass-20": _mass(-1.0),
    "delay": _delay,
    "noise": _noise,
    "all": lambda level: {**_wind(level), **_mass(+1.0)(level), **_delay(level), **_noise(level)},
    "inertia+50": _inertia(+INERTIA_UP),
    "inertia-30": _inertia(-INERTIA_DOWN),
    "rotor-lag": _rotor_lag,
}


def case_overrides(kind: str, level: float = 1.0) -> dict[str, Any]:
    """The scenario overrides of one case ('disturbances.*' keys); {} for "none".

    Raises
    ------
    ValueError
        For an unknown kind (listing them), a level that is not a finite number >= 0, or a level
        past which the kind is no longer physical (mass-20 at 5, inertia-30 at 10/3: nothing left).
    """
    from sandbox.options import check_choice

    if kind == REFERENCE:
        return {}
    check_choice(kind, KINDS + EXTRA_KINDS, "robustness kind")
    if isinstance(level, bool) or not isinstance(level, (int, float)) or not math.isfinite(level) or level < 0:
        raise ValueError(f"robustness level must be a finite number >= 0, got {level!r}")
    changes = _BUILDERS[kind](float(level))
    for key, value in changes.items():
        if key.startswith("disturbances.mismatch.") and not value > 0:
            raise ValueError(
                f"robustness kind {kind} at level {level:g} leaves {key} = {value:g}, which is not positive; "
                f"choose a level below {level:g}"
            )
    return changes


@dataclass(frozen=True)
class Job:
    """One run of the matrix: a scenario (name or TOML path), a controller, a case."""

    scenario: str
    controller: str
    kind: str
    level: float
    duration_s: float | None  # None: the scenario's own duration
    seed: int = 0
    settings_json: str = "{}"  # controller settings over the scenario's table (JSON: a job pickles and hashes)


@dataclass
class Cell:
    """What one run gave, and whether it meets the targets (`ok`), with the reasons when not."""

    scenario: str
    controller: str
    kind: str
    level: float
    contact_steps: int
    falls: list[str]
    bounds_broken: list[str]
    fallbacks: int
    fallback_cascade: bool
    J: float
    verdict: str
    wall_s: float
    J_ratio: float = math.nan  # J / J of the undisturbed run (filled by `robustness`)
    ok: bool = False
    reasons: list[str] = field(default_factory=list)
    error: str | None = None
    #: A controller that identifies its delay (latency_steps = "auto"): its switches, [period, from
    #: k, to k]; None for the others.
    latency_switches: list[list[int]] | None = None

    @property
    def case(self) -> str:
        return REFERENCE if self.kind == REFERENCE else f"{self.kind}@{self.level:g}"


def fly_case(job: Job) -> Cell:
    """Fly one job; a run that raises is a failed cell (its error kept), never a crash."""
    from sandbox.control.registry import make_controller, scenario_settings
    from sandbox.loop import run
    from sandbox.metrics import mean_summed_heat
    from sandbox.scenario import load_scenario
    from sandbox.verdict import verdict

    t0 = time.perf_counter()
    try:
        scenario = load_scenario(job.scenario, case_overrides(job.kind, job.level))
        settings = merge_settings(scenario_settings(scenario.controller, job.controller), json.loads(job.settings_json))
        controller = make_controller(job.controller, settings)
        with _warnings_named(job):
            data = run(scenario, controller, duration_s=job.duration_s, seed=job.seed)
    except Exception as exc:  # noqa: BLE001 (one failed run is a failed cell; the matrix goes on)
        return Cell(
            Path(job.scenario).stem, job.controller, job.kind, job.level, -1, [], [], -1, False, math.nan,
            "FAILED (error)", time.perf_counter() - t0, error=f"{type(exc).__name__}: {exc}",
        )  # fmt: skip
    v = verdict(data, BOUND_REL_TOL)
    by_code = list(zip(v.codes, v.reasons, strict=True))
    identifier = getattr(controller, "identifier", None)
    return Cell(
        scenario=scenario.name,
        controller=job.controller,
        kind=job.kind,
        level=job.level,
        contact_steps=int(data.contact.sum()),
        falls=[r for c, r in by_code if c in FALL_CODES],
        bounds_broken=[r for c, r in by_code if c == "bounds"],
        fallbacks=int(data.fallback.sum()),
        fallback_cascade="fallback-cascade" in v.codes,
        J=mean_summed_heat(data),
        verdict=v.label,
        wall_s=time.perf_counter() - t0,
        latency_switches=None if identifier is None else [list(s) for s in identifier.switches],
    )


@contextlib.contextmanager
def _warnings_named(job: Job):
    """The flight's warnings, each text once, re-raised with the cell they came from: in a matrix of
    many runs, "overflow encountered in multiply" alone does not say which run tumbled."""
    import warnings

    caught: list[warnings.WarningMessage] = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            yield
    finally:  # a run that raised is a failed cell (fly_case): its warnings are still told
        seen: list[tuple[type[Warning], str]] = []
        for w in caught:
            if (w.category, str(w.message)) not in seen:
                seen.append((w.category, str(w.message)))
        case = REFERENCE if job.kind == REFERENCE else f"{job.kind}@{job.level:g}"
        for category, message in seen:
            warnings.warn(f"{Path(job.scenario).stem} {job.controller} {case}: {message}", category, stacklevel=3)


def merge_settings(base: dict[str, Any], changes: dict[str, Any]) -> dict[str, Any]:
    """base updated by changes, nested tables merged key by key (a controller's settings over the
    scenario's `[controller.NAME]` table)."""
    out = dict(base)
    for key, value in changes.items():
        out[key] = (
            merge_settings(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
        )
    return out


def map_runs(fn: Callable[[Job], Cell], jobs: Sequence[Job], n_jobs: int = 1, progress=None) -> list[Cell]:
    """fn over jobs, in order: a plain loop, or a spawn pool of n_jobs processes (each run is
    seeded and single-threaded, so the cells do not depend on n_jobs). The one place a
    distributed runner would plug in."""
    if not (isinstance(n_jobs, int) and n_jobs >= 1):
        raise ValueError(f"jobs must be a positive integer, got {n_jobs!r}")
    cells: list[Cell] = []
    if n_jobs == 1:
        for job in jobs:
            cells.append(fn(job))
            if progress:
                progress(cells[-1])
        return cells
    import functools
    import multiprocessing as mp
    import warnings

    with mp.get_context("spawn").Pool(n_jobs) as pool:
        for cell, raised in pool.imap(functools.partial(_capturing_warnings, fn), jobs):
            for category, message in raised:  # a worker's warnings, to this process's printer
                warnings.warn(message, category, stacklevel=2)
            cells.append(cell)
            if progress:
                progress(cell)
    return cells


def _capturing_warnings(fn: Callable[[Job], Cell], job: Job) -> tuple[Cell, list[tuple[type[Warning], str]]]:
    """fn(job) in a worker, with the warnings it raised (each text once): a worker's stderr is not
    the CLI's one-line printer (sandbox/cli/common.py `show_warning`)."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cell = fn(job)
    raised: list[tuple[type[Warning], str]] = []
    for w in caught:
        if (w.category, str(w.message)) not in raised:
            raised.append((w.category, str(w.message)))
    return cell, raised


@dataclass
class Result:
    """The matrix: every cell (the undisturbed ones included) and the settings it was flown with."""

    cells: list[Cell]
    kinds: list[str]
    levels: list[float]
    duration_s: float | None
    seed: int
    controller_settings: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def targets_met(self) -> bool:
        return all(c.ok for c in self.cells)

    def failed(self) -> list[Cell]:
        return [c for c in self.cells if not c.ok]


def judge(cell: Cell, reference: Cell | None) -> None:
    """Fill cell.J_ratio, cell.ok and cell.reasons against the issue's targets."""
    reasons = []
    if cell.error:
        reasons.append(f"error: {cell.error}")
    if cell.contact_steps:
        reasons.append(f"{cell.contact_steps} contact steps")
    reasons += [f"fall: {r}" for r in cell.falls]
    reasons += [f"bound: {r}" for r in cell.bounds_broken]
    if cell.fallback_cascade:
        reasons.append(f"fallback cascade ({cell.fallbacks} fallbacks)")
    if reference is not None and reference.J > 0 and math.isfinite(reference.J):
        cell.J_ratio = cell.J / reference.J
        if not cell.J_ratio <= J_RATIO_MAX:
            reasons.append(f"J {cell.J:.3f} = {cell.J_ratio:.2f} x undisturbed (> {J_RATIO_MAX:g})")
    elif cell.kind != REFERENCE:
        reasons.append("no undisturbed J to compare with")
    cell.ok, cell.reasons = not reasons, reasons


def robustness(
    scenarios: Iterable[str],
    controllers: Iterable[str],
    kinds: Iterable[str] = KINDS,
    levels: Iterable[float] = (1.0,),
    duration_s: float | None = None,
    seed: int = 0,
    jobs: int = 1,
    progress: Callable[[Cell], None] | None = None,
    controller_settings: dict[str, dict[str, Any]] | None = None,
) -> Result:
    """Fly the matrix: for each scenario and controller, the undisturbed run and every kind at
    every level; judge each cell against the undisturbed one.

    Parameters
    ----------
    scenarios : iterable of str
        Scenario names or TOML paths.
    controllers : iterable of str
        Registry names (`recon run --controller`).
    kinds : iterable of str
        Disturbance kinds (KINDS).
    levels : iterable of float
        Multiples of the issue's levels (1.0: the issue's).
    duration_s : float, optional
        Simulated time per run, s; default each scenario's own duration.
    seed : int
        The seed of every run (sensors and disturbances).
    jobs : int
        Runs in parallel processes.
    progress : callable, optional
        Called with each cell as it is flown.
    controller_settings : dict, optional
        Per controller name, settings over the scenario's table for it (nested tables merged),
        e.g. {"comp-safe-nmpc": {"compensation": {"latency_steps": 1}}}.

    Raises
    ------
    ValueError
        For an unknown kind, a bad level, no scenario or no controller.
    """
    scenarios, controllers, kinds, levels = list(scenarios), list(controllers), list(kinds), list(levels)
    if not scenarios or not controllers:
        raise ValueError("robustness needs at least one scenario and one controller")
    for kind in kinds:
        for level in levels:
            case_overrides(kind, level)  # refuse a bad kind or level before flying anything
    if duration_s is not None and not duration_s > 0:
        raise ValueError(f"the duration must be positive, got {duration_s!r} s")
    controller_settings = dict(controller_settings or {})
    unknown = sorted(set(controller_settings) - set(controllers))
    if unknown:
        raise ValueError(
            f"settings given for controller '{unknown[0]}', which is not flown; flown: {', '.join(controllers)}"
        )
    if controller_settings:  # refuse bad settings before flying anything (one build per controller)
        from sandbox.control.registry import make_controller, scenario_settings
        from sandbox.scenario import load_scenario

        first = load_scenario(scenarios[0])
        for name, changes in controller_settings.items():
            make_controller(name, merge_settings(scenario_settings(first.controller, name), changes))
    todo = [
        Job(s, c, kind, level, duration_s, seed, json.dumps(controller_settings.get(c, {}), sort_keys=True))
        for s in scenarios
        for c in controllers
        for kind, level in [(REFERENCE, 0.0)] + [(k, lv) for k in kinds for lv in levels]
    ]
    cells = map_runs(fly_case, todo, jobs, progress)
    refs = {(c.scenario, c.controller): c for c in cells if c.kind == REFERENCE}
    for cell in cells:
        judge(cell, refs.get((cell.scenario, cell.controller)))
    return Result(cells, kinds, levels, duration_s, seed, controller_settings)


def from_json(data: dict[str, Any]) -> Result:
    """The Result a `to_json` dict (robustness.json) holds."""
    names = {f.name for f in fields(Cell)}
    cells = [Cell(**{k: v for k, v in c.items() if k in names}) for c in data["cells"]]
    kinds = list(dict.fromkeys(c.kind for c in cells if c.kind != REFERENCE))
    return Result(
        cells, kinds, list(data["levels"]), data["duration_s"], data["seed"], dict(data["controller_settings"])
    )


def join_delayed(base: Result, delayed: Result) -> Result:
    """One matrix of two: the base's cells, and the delayed matrix's disturbed cells judged again
    against the base's undisturbed run of their scenario and controller.

    A controller told the plant's delay (`latency_steps` = k) cannot fly the undisturbed case of
    its own matrix (it predicts a delay the plant does not have), so the cases with a delay are
    flown in a second matrix and compared with the undisturbed run without the prediction.
    """
    refs = {(c.scenario, c.controller): c for c in base.cells if c.kind == REFERENCE}
    extra = []
    for cell in delayed.cells:
        if cell.kind == REFERENCE:
            continue
        joined = dataclasses.replace(cell, reasons=[])
        judge(joined, refs.get((cell.scenario, cell.controller)))
        extra.append(joined)
    kinds = list(dict.fromkeys([*base.kinds, *(c.kind for c in extra)]))
    settings = {"base": base.controller_settings, "delayed": delayed.controller_settings}
    return Result(base.cells + extra, kinds, base.levels, base.duration_s, base.seed, settings)


# --- output ----------------------------------------------------------------------------------


def table_lines(result: Result) -> list[str]:
    """A markdown table, one row per cell: contacts, falls, bounds, fallbacks, J and its ratio."""
    lines = [
        (
            "| scenario | controller | case | contact steps | falls | bounds broken | fallbacks | J | J / J_none "
            "| targets |"
        ),
        "|---|---|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for c in result.cells:
        ratio = "" if c.kind == REFERENCE else f"{c.J_ratio:.2f}"
        if c.ok:
            verdict = "met"
        else:
            verdict = "FAILED: " + "; ".join(r.replace("|", "/") for r in c.reasons)
        lines.append(
            f"| {c.scenario} | {c.controller} | {c.case} | {c.contact_steps} | {len(c.falls)} | "
            f"{len(c.bounds_broken)} | {c.fallbacks} | {c.J:.3f} | {ratio} | {verdict} |"
        )
    n_fail = len(result.failed())
    lines.append("")
    lines.append(
        f"{len(result.cells) - n_fail} of {len(result.cells)} cells meet the targets (0 contacts, 0 falls, "
        f"bounds within {BOUND_REL_TOL:.0%}, no fallback cascade, J <= {J_RATIO_MAX:g} x undisturbed)"
    )
    return lines


@dataclass(frozen=True)
class Envelope:
    """How far one controller holds one kind on one scenario, read from a grid of levels.

    `holds_to` is the largest level up to which every flown level meets the targets (None when the
    lowest flown level fails: no flown level holds); `first_failure` the lowest level that does
    not (None: none failed), with its first reason; `holds_again` the levels above it that meet
    the targets again (a grid is not a proof of monotonicity: they are listed, never folded into
    `holds_to`).
    """

    scenario: str
    controller: str
    kind: str
    holds_to: float | None
    first_failure: float | None
    reason: str
    holds_again: tuple[float, ...]


def envelope(result: Result) -> list[Envelope]:
    """The envelope of every (scenario, controller, kind) of a matrix, in the matrix's order."""
    groups: dict[tuple[str, str, str], list[Cell]] = {}
    for c in result.cells:
        if c.kind != REFERENCE:
            groups.setdefault((c.scenario, c.controller, c.kind), []).append(c)
    out = []
    for (scenario, controller, kind), cells in groups.items():
        cells = sorted(cells, key=lambda c: c.level)
        failed = [c for c in cells if not c.ok]
        first = failed[0] if failed else None
        below = [c.level for c in cells if first is None or c.level < first.level]
        out.append(
            Envelope(
                scenario, controller, kind,
                holds_to=max(below, default=None),
                first_failure=None if first is None else first.level,
                reason="" if first is None else (first.reasons[0] if first.reasons else first.verdict),
                holds_again=tuple(c.level for c in cells if first is not None and c.level > first.level and c.ok),
            )
        )  # fmt: skip
    return out


def _physical(kind: str, level: float) -> str:
    """A kind at a level in the plant's terms, e.g. "inertia_scale 0.7" (the keys' last parts)."""
    if level == 0:
        return "undisturbed"
    parts = []
    for key, value in case_overrides(kind, level).items():
        shown = "[" + ", ".join(f"{v:g}" for v in value) + "]" if isinstance(value, list) else f"{value:g}"
        parts.append(f"{key.rsplit('.', 1)[-1]} {shown}")
    return ", ".join(parts)


def envelope_lines(result: Result) -> list[str]:
    """The envelope as a markdown table: up to which level (and what that is physically) each
    controller holds each kind, and the first level that fails and why."""
    lines = [
        "| scenario | controller | kind | holds up to | that is | first fails at | because |",
        "|---|---|---|---:|---|---:|---|",
    ]
    for e in envelope(result):
        fails = "-" if e.first_failure is None else f"{e.first_failure:g}"
        why = "" if e.first_failure is None else e.reason.replace("|", "/")
        if e.holds_again:
            why += f" (meets the targets again at {', '.join(f'{lv:g}' for lv in e.holds_again)})"
        holds, that_is = (
            ("-", "no flown level holds") if e.holds_to is None else (f"{e.holds_to:g}", _physical(e.kind, e.holds_to))
        )
        lines.append(f"| {e.scenario} | {e.controller} | {e.kind} | {holds} | {that_is} | {fails} | {why} |")
    return lines


def to_json(result: Result) -> dict[str, Any]:
    from sandbox.metrics import jsonable

    return jsonable(
        {
            "targets": {
                "contact_steps": 0,
                "falls": 0,
                "bound_rel_tol": BOUND_REL_TOL,
                "J_ratio_max": J_RATIO_MAX,
            },
            "cases": {k: case_overrides(k, lv) for k in result.kinds for lv in result.levels} | {REFERENCE: {}},
            "levels": result.levels,
            "duration_s": result.duration_s,
            "seed": result.seed,
            "controller_settings": result.controller_settings,
            "targets_met": result.targets_met,
            "cells": [asdict(c) | {"case": c.case} for c in result.cells],
        }
    )


def write_outputs(result: Result, out_dir: str | Path) -> list[Path]:
    """robustness.json, robustness.md (the table) and robustness.png (the heat-map) in out_dir; with
    more than one level, envelope.png too (`envelope_figure`)."""
    import matplotlib

    matplotlib.use("Agg")
    from sandbox.log import ensure_writable_dir
    from sandbox.plots.robustness import envelope_figure, robustness_figure

    out = ensure_writable_dir(out_dir)
    paths = [out / "robustness.json", out / "robustness.md", out / "robustness.png"]
    paths[0].write_text(json.dumps(to_json(result), indent=2))
    lines = table_lines(result) + (["", *envelope_lines(result)] if len(result.levels) > 1 else [])
    paths[1].write_text("\n".join(lines) + "\n")
    import matplotlib.pyplot as plt

    figures = [(paths[2], robustness_figure)]
    if len(result.levels) > 1:
        paths.append(out / "envelope.png")
        figures.append((paths[3], envelope_figure))
    for path, draw in figures:
        fig = draw(result)
        fig.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(fig)
    return paths


# --- the command -------------------------------------------------------------------------------


def _floats(text: str) -> list[float]:
    from sandbox.cli.common import CLIError, split_list

    try:
        return [float(v) for v in split_list(text, "--levels", "0.5,1,1.5")]
    except ValueError:
        raise CLIError(f"--levels needs comma-separated numbers like 0.5,1,1.5, got '{text}'") from None


def cmd_robustness(args) -> int:
    from sandbox.cli.common import EXIT_OK, EXIT_RUN_FAILED, CLIError, output_folder, parse_set, split_list
    from sandbox.control.registry import is_registered, unknown_controller
    from sandbox.scenario import ScenarioError, load_scenario

    controllers = split_list(args.controllers, "--controllers", "comp-safe-nmpc,tsp")  # each once
    kinds = split_list(args.kinds, "--kinds", "wind,delay")
    for name in controllers:
        if not is_registered(name):
            raise CLIError(unknown_controller(name))
    try:
        scenarios = [str(load_scenario(s).source) for s in args.scenario]
        levels = _floats(args.levels)
        for kind in kinds:
            for level in levels:
                case_overrides(kind, level)
    except (ScenarioError, ValueError, KeyError) as exc:
        raise CLIError(str(exc).strip("'\"")) from exc

    def show(cell: Cell) -> None:
        print(  # noqa: T201
            f"{cell.scenario:<14} {cell.controller:<10} {cell.case:<12} {cell.verdict:<26} "
            f"contact {cell.contact_steps:>4}  fallbacks {cell.fallbacks:>4}  J {cell.J:.3f}  ({cell.wall_s:.0f} s)",
            file=sys.stderr,
            flush=True,
        )

    controller_settings: dict[str, dict[str, Any]] = {}
    for key, value in parse_set(args.set).items():
        # `recon run --set controller.NAME.key=value` spells the same setting with its section
        name, _, rest = key.removeprefix("controller.").partition(".")
        if name not in controllers or not rest:
            raise CLIError(
                f"--set needs CONTROLLER.key=value with CONTROLLER one of --controllers ({', '.join(controllers)}), "
                f"e.g. comp-safe-nmpc.compensation.latency_steps=1; got '{key}'"
            )
        table = controller_settings.setdefault(name, {})
        *parents, leaf = rest.split(".")
        for part in parents:
            table = table.setdefault(part, {})
        table[leaf] = value
    t0 = time.perf_counter()
    # an unwritable --out is refused now, not after the matrix is flown (and removed on an error)
    with output_folder(Path(args.out)) if args.out else contextlib.nullcontext():
        try:
            result = robustness(
                scenarios, controllers, kinds, levels, args.duration, args.seed, args.jobs,
                None if args.quiet else show, controller_settings,
            )  # fmt: skip
        except ValueError as exc:
            raise CLIError(str(exc)) from exc
    text = "\n".join(table_lines(result))
    if len(result.levels) > 1:  # a grid of levels: how far each controller holds each kind
        text += "\n\n" + "\n".join(envelope_lines(result))
    print(text)  # noqa: T201
    print(f"\n{len(result.cells)} runs in {time.perf_counter() - t0:.0f} s wall")  # noqa: T201
    if args.out:
        for path in write_outputs(result, args.out):
            print(f"wrote {path}")  # noqa: T201
    return EXIT_OK if result.targets_met else EXIT_RUN_FAILED


def register(subparsers) -> None:
    """Add `recon robustness SCENARIO... [--controllers ...] [--kinds ...] [--levels ...]`."""
    p = subparsers.add_parser(
        "robustness",
        help="fly every controller on every scenario under each disturbance and judge it against the "
        "undisturbed run (0 contacts, 0 falls, bounds within 1%%, J <= 1.25 x); exit 3 when a target is not met",
    )
    p.add_argument("scenario", nargs="+", help="scenario names or TOML paths")
    p.add_argument(
        "--controllers",
        default="comp-safe-nmpc",
        help="comma-separated controller names (default comp-safe-nmpc: the scenarios' default, the NMPC behind "
        "the safety layer inside the measured compensation, the delay identified from the flight)",
    )
    p.add_argument(
        "--kinds",
        default=",".join(KINDS),
        help=f"comma-separated disturbance kinds (default the standard matrix: {','.join(KINDS)}; model errors "
        f"beyond it: {','.join(EXTRA_KINDS)}); level 1 of each is listed in docs/robustness.md",
    )
    p.add_argument(
        "--levels",
        default="1",
        help="comma-separated multiples of each kind's level 1 (e.g. wind 2 m/s + 1 m/s gusts, mass x 1.2, one "
        "period of delay; default 1); with more than one, the table is "
        "followed by the envelope: up to which level each controller holds each kind",
    )
    p.add_argument("--duration", type=float, default=None, help="seconds per run (default each scenario's own)")
    p.add_argument("--seed", type=int, default=0, help="the seed of every run (default 0)")
    p.add_argument("--jobs", type=int, default=1, help="runs in parallel processes (default 1)")
    p.add_argument(
        "--out",
        default=None,
        help="folder for robustness.json, robustness.md and robustness.png (and envelope.png with several levels)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="CONTROLLER.KEY=VALUE",
        help="a setting of a flown controller over the scenario's [controller.NAME] table, NAME.key=value "
        "(recon run's controller.NAME.key=value is accepted too), e.g. "
        "comp-safe-nmpc.compensation.latency_steps=1; not a scenario parameter (repeatable)",
    )
    p.add_argument("--quiet", action="store_true", help="no line per run on stderr")
    p.set_defaults(func=cmd_robustness)
