"""`recon sweep`: fly one scenario over a grid or a random search of parameters (and layouts).

    recon sweep SCENARIO --grid KEY=v1,v2,... [--grid KEY=...]
                         [--random KEY=lo:hi ... --samples N] [--seed S]
                         [--controller NAME] [--duration S] [--set KEY=VALUE ...]
                         [--metric J|contacts|failed|...] [--jobs N | --scheduler tcp://host:port]
                         [--out DIR]

KEY is any `--set` key (section.field), `layout` (own, or random layout k of the seed, as in
`recon compare --random-layouts`) or `controller`. Writes, in DIR (default runs/sweep):
sweep.md (one row per case: its keys, status, the metric), sweep.json (every run's metrics,
verdict and error) and sweep.png/svg (sandbox.plots.sweep: a heat map of the metric). A case
that raised or FAILED its verdict is a FAILED row, never a value. Exit status 0: every case
passed; 3: some case FAILED its verdict; 1: some case raised; 2: a user error.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from sandbox.cli.common import EXIT_OK, EXIT_RUN_FAILED, CLIError, check_controller_sets, output_folder, parse_set


def cmd_sweep(args) -> int:
    from sandbox.sweep import check_metric

    try:
        metric = check_metric(args.metric)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    _check_axes_against_sets(args)
    with output_folder(Path(args.out)) as out:  # removed again if a bad input is found below
        return _sweep(args, metric, out)


def _sweep(args, metric: str, out: Path) -> int:
    from sandbox.compare import heat_law_overrides, record_text, start_runner
    from sandbox.plots import save_figure
    from sandbox.plots.sweep import sweep_figure
    from sandbox.scenario import ScenarioError, load_scenario
    from sandbox.sweep import CaseProgress, RunnerError, run_sweep

    bar = CaseProgress()

    def progress(done: int, total: int, row) -> None:
        point = " ".join(f"{k}={v}" for k, v in row.point.items())
        bar.show(done, total, point, record_text(row.record), row.record.wall_s)

    try:
        overrides = {**heat_law_overrides(args.heat_law), **parse_set(args.set)}
        check_controller_sets(overrides, [load_scenario(args.scenario, overrides)])
        with start_runner(args) as runner:
            result = run_sweep(
                args.scenario,
                args.grid,
                args.random,
                args.samples,
                args.seed,
                args.controller,
                args.duration,
                overrides,
                args.visit_radius,
                runner,
                None if args.quiet else progress,
            )
    except RunnerError as exc:  # the local cluster did not start
        raise CLIError(str(exc)) from exc
    except (ScenarioError, KeyError, TypeError, ValueError) as exc:
        raise CLIError(str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)) from exc
    md, js = out / "sweep.md", out / "sweep.json"
    md.write_text(result.markdown(metric))
    js.write_text(json.dumps(result.to_json(), indent=1, allow_nan=False))
    paths = [md, js, *save_figure(sweep_figure(result, metric), out / "sweep")]
    print(result.markdown(metric))
    print("\n".join(str(p) for p in paths))
    if result.timing is not None and not args.quiet:
        print(f"recon sweep: {result.timing.line()}", file=sys.stderr)
    errors = sum(r.record.status == "error" for r in result.rows)
    failed = sum(r.record.status == "failed" for r in result.rows)
    if errors or failed:
        print(
            f"recon sweep: {errors + failed} of {len(result.rows)} cases FAILED "
            f"({failed} their verdict, {errors} raised; see {md})",
            file=sys.stderr,
        )
    return 1 if errors else EXIT_RUN_FAILED if failed else EXIT_OK


def _check_axes_against_sets(args) -> None:
    """CLIError for a key swept and fixed at once (a --grid / --random axis that is also a --set,
    or the 'controller' axis with --controller): which one would win is not for the user to guess."""
    fixed = {item.partition("=")[0].strip() for item in args.set}
    if args.controller:
        fixed.add("controller")
    for flag, items in (("--grid", args.grid), ("--random", args.random)):
        for item in items:
            key = item.partition("=")[0].strip()
            if key in fixed:
                other = "--controller" if key == "controller" else f"--set {key}=..."
                raise CLIError(f"{flag} {key} sweeps a key that {other} fixes: give it once")


def register(sub) -> None:
    from sandbox.compare import HEAT_LAWS, add_runner_flags

    p = sub.add_parser(
        "sweep",
        help="fly a scenario over a grid or random search of --set keys (and layouts); table, JSON, heat map",
        epilog="KEY: any --set key (section.field), 'layout' (own or a random layout number) or "
        "'controller'. A case that raised or FAILED its verdict is a FAILED row. Exit status 0: "
        "every case passed; 3: some case FAILED its verdict; 1: some case raised; 2: a user error.",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="a name from `recon list` or a path to a TOML file")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=v1,v2,...",
        help="sweep KEY over these values (repeatable: every combination)",
    )
    p.add_argument(
        "--random",
        action="append",
        default=[],
        metavar="KEY=lo:hi",
        help="draw KEY uniformly in [lo, hi) for each of --samples points (repeatable)",
    )
    p.add_argument("--samples", type=int, help="how many random points (with --random)")
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the random points, the layouts and every run (default 0)"
    )
    p.add_argument(
        "--controller",
        help="controller of every case (default: the scenario's [controller] name, flown bare, e.g. nmpc; "
        "not the comp-safe-nmpc recon run flies by default)",
    )
    p.add_argument("--duration", type=float, help="simulated seconds per case (default: the scenario's)")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a parameter for every case"
    )
    p.add_argument(
        "--heat-law",
        choices=tuple(HEAT_LAWS),
        default="calibrated",
        help="calibrated (default, as recon compare) or paper (as printed)",
    )
    p.add_argument(
        "--metric", default="J", help="the metric of the table and the heat map (default J; contacts, failed, ...)"
    )
    p.add_argument("--visit-radius", type=float, default=1.0, help="visit radius in m (default 1)")
    p.add_argument("--out", default="runs/sweep", help="output folder (default runs/sweep)")
    add_runner_flags(p)
    p.add_argument("--quiet", action="store_true", help="no progress")
    p.set_defaults(func=cmd_sweep)
