"""How fast is the closed loop, and where does its time go? (`recon bench --loop`)

`python -m sandbox.bench.loop` (or `recon bench --loop`) flies `conglomerate` (by default) for
120 s with the scenario's default controller, `repeats` times after one short warm-up run (so
the compiled NMPC comes from the disk cache and every import is done), and prints the median of
the repeats per component:

    setup       building the world (PyBullet, URDFs) and `controller.reset`
    controller  `controller.act` (the loop's own solve-time measurement, the safety layer included)
    plant       `Plant.step` and `Plant.state` (the physics substeps, the mixer, the state read)
    sensors     `RaySensors.read` (a read of the state inside it counts here)
    heat        `HeatField.step`
    loop        the rest: the loop, `Simulation`'s glue, the log

The components are timed by wrapping those methods of their classes for the duration of the
measurement (only the outermost timed call counts, so nothing is counted twice), which works
the same on any version of the code: `--json FILE` saves a run, `--against FILE` prints a saved
run beside this one with the ratio (before / after). The flight's fingerprint (final position,
time-averaged summed heat) is printed too, so two versions can be seen to fly the same
trajectory. Figures, never an assertion: docs/speed.md ("The closed loop") has the measurements.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import statistics
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

#: Components in print order; "loop" is the wall time of the run minus all the others.
COMPONENTS = ("setup", "controller", "plant", "sensors", "heat", "loop")

#: The methods timed for each measured component: (component, module, class, method).
TIMED_METHODS = (
    ("plant", "sandbox.sim.plant", "Plant", "__init__"),
    ("plant", "sandbox.sim.plant", "Plant", "step"),
    ("plant", "sandbox.sim.plant", "Plant", "state"),
    ("sensors", "sandbox.sim.sensors", "RaySensors", "read"),
    ("heat", "sandbox.sim.heatfield", "HeatField", "step"),
)


class _Timers:
    """Per-component wall time of wrapped methods; a call made inside a timed call is not
    counted again (it belongs to the outer one)."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = dict.fromkeys(COMPONENTS, 0.0)
        self.depth = 0

    def wrap(self, component: str, fn: Callable) -> Callable:
        timers = self

        @functools.wraps(fn)
        def timed(*args, **kwargs):
            if timers.depth:
                return fn(*args, **kwargs)
            timers.depth += 1
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                timers.totals[component] += time.perf_counter() - t0
                timers.depth -= 1

        return timed


@contextlib.contextmanager
def _timed_methods(timers: _Timers) -> Iterator[None]:
    import importlib

    saved = []
    try:
        for component, module_name, class_name, method in TIMED_METHODS:
            cls = getattr(importlib.import_module(module_name), class_name)
            original = cls.__dict__[method]
            saved.append((cls, method, original))
            # the plant's construction is part of the set-up, not of the stepping
            setattr(cls, method, timers.wrap("setup" if method == "__init__" else component, original))
        yield
    finally:
        for cls, method, original in reversed(saved):
            setattr(cls, method, original)


def _controller(scenario, name: str | None):
    from sandbox.control.registry import default_controller_name, make_controller, scenario_settings

    name = name or default_controller_name(scenario.controller)
    return make_controller(name, scenario_settings(scenario.controller, name)), name


def fly_once(scenario, controller_name: str | None, duration_s: float, seed: int = 0) -> dict[str, Any]:
    """One timed closed loop: the wall time of each component, s, and the flight's fingerprint."""
    from sandbox.loop import run

    controller, name = _controller(scenario, controller_name)
    timers = _Timers()
    reset = controller.reset

    def timed_reset(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return reset(*args, **kwargs)
        finally:
            timers.totals["setup"] += time.perf_counter() - t0

    controller.reset = timed_reset
    with _timed_methods(timers):
        t0 = time.perf_counter()
        data = run(scenario, controller, duration_s, seed=seed)
        wall = time.perf_counter() - t0
    out: dict[str, Any] = dict(timers.totals)
    out["controller"] = float(np.nansum(data.solve_time_s))
    out["loop"] = wall - sum(out[c] for c in COMPONENTS if c != "loop")
    out["wall"] = wall
    out["steps"] = wall - out["setup"]  # the stepping alone: what the real-time factor is of
    out["simulated_s"] = float(data.t_s[-1])
    out["controller_name"] = name
    out["final_position_m"] = [float(v) for v in data.state[-1, :3]]
    out["mean_heat_sum"] = float(np.mean(data.heat.sum(axis=1)))
    return out


def measure_loop(
    scenario_name: str = "conglomerate",
    duration_s: float = 120.0,
    controller: str | None = None,
    repeats: int = 3,
    seed: int = 0,
    progress: Callable[[int, int, str], None] | None = None,
) -> dict[str, Any]:
    """`repeats` timed closed loops after a 1 s warm-up; the median of each component.

    Parameters
    ----------
    scenario_name : str
        A scenario name or TOML path.
    duration_s : float
        Simulated seconds per run.
    controller : str, optional
        A registered controller name; default the scenario's default (behind the safety layer).
    repeats : int
        Timed runs (at least 1); the medians are over them.
    seed : int
        Run seed.
    progress : callable, optional
        ``progress(done, total, what)`` after the warm-up and each run.

    Returns
    -------
    dict
        "median": component -> s (and "wall", "steps", "rtf"), "runs": every run's figures, and
        the settings.

    Raises
    ------
    ValueError
        If `repeats` < 1 or `duration_s` <= 0.
    """
    from sandbox.scenario import load_scenario

    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, got {repeats}")
    if not duration_s > 0:
        raise ValueError(f"duration_s must be positive, got {duration_s}")
    scenario = load_scenario(scenario_name)
    fly_once(scenario, controller, min(1.0, duration_s), seed)  # warm-up: imports, compiled code
    if progress is not None:
        progress(0, repeats, "warm-up done")
    runs = []
    for i in range(repeats):
        runs.append(fly_once(scenario, controller, duration_s, seed))
        if progress is not None:
            progress(i + 1, repeats, f"run {i + 1}: {runs[-1]['wall']:.2f} s")
    keys = (*COMPONENTS, "wall", "steps")
    median = {k: statistics.median(r[k] for r in runs) for k in keys}
    median["rtf"] = runs[0]["simulated_s"] / median["steps"]
    return {
        "scenario": scenario.name,
        "duration_s": runs[0]["simulated_s"],
        "controller": runs[0]["controller_name"],
        "repeats": repeats,
        "median": median,
        "runs": runs,
    }


def format_loop(result: dict[str, Any], against: dict[str, Any] | None = None) -> str:
    """The per-component table (median of the repeats), with a saved run beside it if given."""
    m = result["median"]
    lines = [
        (
            f"closed loop: {result['duration_s']:g} s of '{result['scenario']}' with '{result['controller']}', "
            f"median of {result['repeats']} runs (s of wall time)"
        )
    ]
    if against is None:
        lines.append(f"{'component':<12}{'s':>9}{'share':>8}")
        for c in COMPONENTS:
            lines.append(f"{c:<12}{m[c]:>9.3f}{m[c] / m['wall']:>8.1%}")
    else:
        b = against["median"]
        lines.append(f"{'component':<12}{'before s':>10}{'after s':>10}{'before/after':>14}")
        for c in COMPONENTS:
            ratio = b[c] / m[c] if m[c] > 0 else float("nan")
            lines.append(f"{c:<12}{b[c]:>10.3f}{m[c]:>10.3f}{ratio:>13.2f}x")
    lines.append(
        f"wall {m['wall']:.2f} s, of which stepping {m['steps']:.2f} s: real-time factor {m['rtf']:.1f}x"
        + ("" if against is None else f" (before {against['median']['rtf']:.1f}x)")
    )
    for label, r in (("this run", result), ("before", against)):
        if r is None:
            continue
        run0 = r["runs"][0]
        pos = ", ".join(f"{v:.12f}" for v in run0["final_position_m"])
        lines.append(f"fingerprint ({label}): final position ({pos}) m, mean summed heat {run0['mean_heat_sum']:.12f}")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of the loop bench (shared by `python -m sandbox.bench.loop` and `recon bench --loop`)."""
    p.add_argument("--scenario", default="conglomerate", help="--loop: scenario name or TOML (default conglomerate)")
    p.add_argument("--loop-duration", type=float, default=120.0, help="--loop: simulated seconds per run (default 120)")
    p.add_argument("--controller", help="--loop: controller (default: the scenario's, behind the safety layer)")
    p.add_argument("--repeats", type=int, default=3, help="--loop: timed runs; medians over them (default 3)")
    p.add_argument("--json", metavar="FILE", help="--loop: save this measurement as JSON")
    p.add_argument("--against", metavar="FILE", help="--loop: a saved measurement (--json) to print beside")


def run_from_args(args, write: Callable[[str], Any] = sys.stdout.write) -> int:
    """Measure, print and save as the arguments say; ValueError / OSError for bad arguments."""
    against = None
    if args.against:
        against = json.loads(Path(args.against).read_text())
    result = measure_loop(args.scenario, args.loop_duration, args.controller, args.repeats)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    write(format_loop(result, against) + "\n")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sandbox.bench.loop", description=__doc__.split("\n", 1)[0])
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run_from_args(args)
    except (ValueError, OSError) as exc:
        sys.stderr.write(f"sandbox.bench.loop: {exc}\n")
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
