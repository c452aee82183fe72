"""`recon`: the command line, thin over the library.

    recon list                                   the scenarios, a line each
    recon run SCENARIO [--controller NAME] [--solver NAME] [--duration S] [--out DIR] [--seed N]
                       [--set section.key=value ...] [--gui] [--record FILE.gif|.mp4] [--no-figures]
    recon reproduce [--out DIR]                  the five scenarios, the gallery, the claims table
    recon bench [--quick] [--configs A,B] [--no-closed-loop]   the NMPC solvers timed (docs/speed.md)
    recon figures RUN_DIR                        redraw a run's figures from its log

Errors are one line on stderr and exit code 2; never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
import tomllib
from pathlib import Path
from typing import Any, Sequence

import numpy as np


class CLIError(Exception):
    """A user error: printed as one line, exit code 2."""


#: Modules that add sub-commands: each has `register(subparsers)` adding its parsers, with
#: `set_defaults(func=...)`; a func raises CLIError (or ValueError) for user errors.
COMMAND_MODULES: tuple[str, ...] = ("sandbox.reproduce", "sandbox.compare", "sandbox.grading.commands", "sandbox.bench")


# -- helpers -------------------------------------------------------------------------------------

def parse_set(items: Sequence[str]) -> dict[str, Any]:
    """['heat.rate_factor=0.1', 'bounds.x_m=[0, 5]'] -> dict; values are read as TOML values."""
    out = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise CLIError(f"--set needs section.key=value, got '{item}'")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()  # a bare word: let the type check say what is expected
        out[key.strip()] = value
    return out


class Progress:
    """A one-line progress bar on stderr: sim time, solve time, summed heat."""

    def __init__(self, stream=sys.stderr, width: int = 28, min_interval_s: float = 0.1):
        self.stream, self.width, self.min_interval_s = stream, width, min_interval_s
        self.t_wall0 = time.perf_counter()
        self._last = 0.0

    def __call__(self, step: int, n_steps: int, row: dict) -> None:
        now = time.perf_counter()
        if step < n_steps and now - self._last < self.min_interval_s:
            return
        self._last = now
        frac = step / n_steps
        bar = "#" * int(frac * self.width) + "-" * (self.width - int(frac * self.width))
        self.stream.write(f"\r[{bar}] t={row['t_s']:6.1f} s  solve={1e3 * row['solve_time_s']:6.1f} ms  "
                          f"sum(xi)={row['heat_sum']:5.2f}  fallbacks={row['fallbacks']}  "
                          f"wall={now - self.t_wall0:5.1f} s")
        if step == n_steps:
            self.stream.write("\n")
        self.stream.flush()


def summary_text(run, visit_radius_m: float = 1.0) -> str:
    from sandbox.metrics import constraint_table, mean_summed_heat, patrol_metrics, summary_lines, visit_times

    st = run.solve_time_s[:-1] * 1e3
    lines = [f"scenario {run.meta['scenario']['name']}, controller {run.meta['controller']}, "
             f"{run.meta['duration_s']:.1f} s simulated",
             f"solve time: median {np.median(st):.2f} ms, p95 {np.percentile(st, 95):.2f} ms, "
             f"max {st.max():.2f} ms; fallbacks {int(run.fallback.sum())}",
             f"time-averaged summed heat {mean_summed_heat(run):.3f}; peak heat {run.heat.max():.3f}; "
             f"contact steps {int(run.contact.sum())}; saturated steps {int(run.saturated.sum())}",
             f"visits (planar distance < {visit_radius_m:g} m):"]
    for name, times in zip(run.poi_names, visit_times(run, visit_radius_m)):
        first = f"first at {times[0]:.1f} s" if times else "never"
        lines.append(f"  {name}: {len(times)} visit(s), {first}")
    lines.append("patrol metrics (definitions: sandbox/metrics.py, docs/baselines.md):")
    lines += summary_lines(patrol_metrics(run, visit_radius_m, max(1.5, visit_radius_m)))
    lines.append("constraints on the plant trajectory (tolerance 1% of the bound's range):")
    lines.append(f"  {'bound':<18}{'lower':>9}{'upper':>9}{'min seen':>11}{'max seen':>11}  holds")
    for row in constraint_table(run):
        lines.append(f"  {row.name:<18}{row.lower:>9.3g}{row.upper:>9.3g}{row.worst_low:>11.4g}"
                     f"{row.worst_high:>11.4g}  {'yes' if row.holds else 'NO'}")
    return "\n".join(lines)


def write_figures(run, out_dir: Path) -> list[Path]:
    from sandbox.plots import save_figure
    from sandbox.plots.run import run_figures

    paths = []
    for stem, fig in run_figures(run).items():
        paths += save_figure(fig, out_dir / stem)
    return paths


# -- commands ------------------------------------------------------------------------------------

def cmd_list(args) -> int:
    from sandbox.scenario import list_scenarios
    for name, description in list_scenarios():
        print(f"{name:<14} {description}")
    return 0


def cmd_run(args) -> int:
    from sandbox.control.registry import make_controller
    from sandbox.log import save_run
    from sandbox.loop import run
    from sandbox.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario, parse_set(args.set))
    except (ScenarioError, KeyError, TypeError, ValueError) as exc:
        raise CLIError(str(exc).strip("'\"")) from exc
    name = args.controller or scenario.controller.get("name", "baseline")
    settings = scenario.controller.get(name, {})
    settings = dict(settings) if isinstance(settings, dict) else {}
    if args.solver is not None:
        if name != "nmpc":
            raise CLIError(f"--solver applies to the nmpc controller only, not '{name}'")
        from sandbox.control.nmpc import SOLVERS
        if args.solver not in SOLVERS:
            raise CLIError(f"unknown --solver '{args.solver}'; choose one of: {', '.join(SOLVERS)}")
        settings["solver"] = args.solver
    try:
        controller = make_controller(name, settings)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    out = Path(args.out or f"runs/{scenario.name}_{name}")
    _check_writable(out)
    if args.record and Path(args.record).suffix.lower() not in (".gif", ".mp4"):
        raise CLIError(f"--record needs a .gif or .mp4 file name, got '{args.record}'")
    duration = args.duration if args.duration is not None else scenario.duration_s
    if duration <= 0:
        raise CLIError(f"--duration must be positive, got {duration}")
    print(f"flying '{scenario.name}' with '{name}' for {duration:g} s -> {out}/", file=sys.stderr)
    data = run(scenario, controller, duration, seed=args.seed, gui=args.gui,
               progress=None if args.quiet else Progress())
    save_run(data, out)
    print(summary_text(data))
    if not args.no_figures:
        paths = write_figures(data, out)
        print(f"figures: {', '.join(p.name for p in paths if p.suffix == '.png')} in {out}/")
    print(f"log: {out}/trajectory.npz, trajectory.csv, meta.json")
    if args.record:
        from sandbox.plots.animate import animate_run
        try:
            print(f"animation: {animate_run(data, args.record)}")
        except (RuntimeError, ValueError) as exc:
            raise CLIError(str(exc)) from exc
    return 0


def cmd_figures(args) -> int:
    from sandbox.log import load_run
    try:
        data = load_run(args.run_dir)
    except FileNotFoundError as exc:
        raise CLIError(str(exc)) from exc
    paths = write_figures(data, Path(args.run_dir))
    print("\n".join(str(p) for p in paths))
    return 0


def _check_writable(out: Path) -> None:
    from sandbox.log import ensure_writable_dir
    try:
        ensure_writable_dir(out)
    except OSError as exc:
        raise CLIError(str(exc)) from exc


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="recon", description="MPC reconnaissance sandbox on a PyBullet quadrotor")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("list", help="list the scenarios")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("run", help="fly a scenario headless and write its log and figures")
    p.add_argument("scenario", help="a name from `recon list` or a path to a scenario TOML")
    p.add_argument("--controller", help="controller name (default: the scenario's [controller] name)")
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's duration_s)")
    p.add_argument("--solver", help="the NMPC's solver: rti-hpipm-direct (default), ipopt (the reference), "
                   "rti-hpipm, rti-osqp, rti-qrqp (docs/speed.md)")
    p.add_argument("--out", help="run folder (default runs/SCENARIO_CONTROLLER)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (default 0)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter, e.g. --set heat.rate_factor=0.1 (repeatable)")
    p.add_argument("--gui", action="store_true", help="open the PyBullet GUI (needs a display)")
    p.add_argument("--record", metavar="FILE", help="write a top-view animation, FILE.gif or FILE.mp4")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("figures", help="redraw the figures of a run folder")
    p.add_argument("run_dir")
    p.set_defaults(func=cmd_figures)

    for module in COMMAND_MODULES:
        importlib.import_module(module).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except CLIError as exc:
        print(f"recon: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("recon: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
