"""`recon list`, `recon run` and `recon figures`: one scenario flown, logged and drawn."""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from sandbox.cli.common import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_RUN_FAILED,
    EXIT_USER_ERROR,
    CLIError,
    Progress,
    check_controller_sets,
    check_duration,
    check_out_folder,
    check_path_text,
    note_warning_shown,
    parse_set,
    sigterm_as_interrupt,
    summary_text,
    write_figures,
)


def cmd_list(args) -> int:
    from sandbox.scenario import list_scenarios

    for name, description in list_scenarios():
        print(f"{name:<14} {description}")
    return 0


def _load(scenario_arg: str, sets: list[str]):
    """The scenario with its --set overrides; CLIError with the loader's message."""
    from sandbox.scenario import ScenarioError, load_scenario

    try:
        return load_scenario(scenario_arg, parse_set(sets))
    except KeyError as exc:  # an unknown --set key: its message without the repr quotes
        raise CLIError(str(exc.args[0]) if exc.args else str(exc)) from exc
    except (ScenarioError, TypeError, ValueError) as exc:
        raise CLIError(str(exc)) from exc


def _controller(name: str, scenario, solver: str | None):
    """(controller, label) for a registered name or a module:Class / path.py:Class spec."""
    from sandbox.cli.plugins import is_spec, make_from_spec, spec_label
    from sandbox.control.registry import (
        SAFE_PREFIX,
        is_registered,
        make_controller,
        scenario_settings,
        unknown_controller,
    )

    label = spec_label(name)
    settings = scenario_settings(scenario.controller, label if is_spec(name) else name)
    if solver is not None:
        if name not in ("nmpc", SAFE_PREFIX + "nmpc", "comp-" + SAFE_PREFIX + "nmpc", "comp-nmpc"):
            raise CLIError(f"--solver applies to the nmpc controller only (or {SAFE_PREFIX}nmpc), not '{name}'")
        from sandbox.control.nmpc import SOLVERS

        if solver not in SOLVERS:
            raise CLIError(f"unknown --solver '{solver}'; choose one of: {', '.join(SOLVERS)}")
        settings["solver"] = solver
    if is_spec(name):
        return make_from_spec(name, settings), label
    if not is_registered(name):
        raise CLIError(unknown_controller(name, own=True))
    try:
        return make_controller(name, settings), label
    except ValueError as exc:
        raise CLIError(str(exc)) from exc


def solver_warning(controller) -> str | None:
    """A warning when the NMPC's default solver cannot run on this CasADi and a slower one will."""
    controller = getattr(controller, "inner", controller)  # behind the safety layer: the NMPC's
    solver = getattr(getattr(controller, "settings", None), "solver", None)
    if solver != "rti-hpipm-direct":
        return None
    from sandbox.control import hpipm_solver

    if hpipm_solver.available():
        return None
    return hpipm_solver.fallback_message()


def safe_component(text: str) -> str:
    """A folder-name piece that cannot leave the output root: separators, '..' and other
    characters outside [A-Za-z0-9_.-] become '_', leading dots are dropped."""
    cleaned = "".join(c if c.isalnum() or c in "_.-" else "_" for c in text).lstrip(".")
    return cleaned.replace("..", "_") or "run"


def check_gui() -> None:
    """CLIError when --gui cannot open a window: on Linux, no DISPLAY nor WAYLAND_DISPLAY."""
    import os

    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise CLIError(
            "--gui needs a display, and DISPLAY is not set (a headless machine?): record a video "
            "with --record FILE.gif (or .mp4) instead, or run under a virtual display: "
            "xvfb-run -a recon run ... --gui"
        )


def check_record(record: str) -> Path:
    """The --record file, checked before flying: .gif or .mp4, its folder writable, and for .mp4
    an ffmpeg executable (sandbox/plots/animate.py looks for the same one)."""
    check_path_text(record, "--record")
    path = Path(record)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise CLIError(f"--record needs a .gif or .mp4 file name, got '{record}'")
    from sandbox.log import ensure_writable_dir

    try:
        ensure_writable_dir(path.parent)
    except OSError:
        raise CLIError(
            f"--record '{record}': cannot write into {path.parent} (permission denied or not a "
            "folder); choose another file"
        ) from None
    if path.is_dir():
        raise CLIError(f"--record '{record}' is a folder; give a file name ending in .gif or .mp4")
    if suffix == ".mp4":
        from sandbox.plots.animate import _ffmpeg

        if _ffmpeg() is None:
            raise CLIError(
                "--record .mp4 needs ffmpeg, which was not found: pip install imageio-ffmpeg "
                "(or apt-get install ffmpeg), or record a .gif instead"
            )
    return path


def cmd_run(args) -> int:
    from sandbox.log import claim_run_dir

    scenario = _load(args.scenario, args.set)
    check_controller_sets(parse_set(args.set), [scenario])  # a --set for a controller not flown too
    from sandbox.control.registry import default_controller_name

    name = args.controller or default_controller_name(scenario.controller)  # the default: behind the layer
    controller, label = _controller(name, scenario, args.solver)
    duration = args.duration if args.duration is not None else scenario.duration_s
    check_duration(duration, scenario.params.sim.control_period_s)
    if args.gui:
        check_gui()
    record = check_record(args.record) if args.record else None
    out = Path(args.out) if args.out else Path("runs") / f"{safe_component(scenario.name)}_{safe_component(label)}"
    check_out_folder(out)
    claimed = claim_run_dir(out, force=args.force)
    try:
        out = claimed.__enter__()
    except OSError as exc:  # the folder holds a run, another writer holds it, or it is not writable
        raise CLIError(str(exc)) from exc
    # every check passed: now the warnings (the world check's doubts, worlds/README.md "World check")
    for warning in [*scenario.warnings, solver_warning(controller)]:
        if warning:
            print(f"recon: warning: {warning}", file=sys.stderr)
            note_warning_shown(warning)
    with contextlib.ExitStack() as stack:
        stack.push(claimed)  # releases the lock however the flight ends
        return _fly(args, scenario, controller, label, duration, record, out)


def _fly(args, scenario, controller, label: str, duration: float, record: Path | None, out: Path) -> int:
    from sandbox.log import save_run
    from sandbox.loop import LoopTiming, RunInterrupted, run
    from sandbox.verdict import attach_verdict, no_patrol_reason

    print(f"flying '{scenario.name}' with '{label}' for {duration:g} s -> {out}/", file=sys.stderr)
    timing = LoopTiming()
    with sigterm_as_interrupt():
        try:
            data = run(
                scenario,
                controller,
                duration,
                seed=args.seed,
                gui=args.gui,
                progress=None if args.quiet else Progress(),
                timing=timing,
            )
        except RunInterrupted as stop:
            return _save_partial(stop, out, args)
    verdict = attach_verdict(data)
    data.meta["no_patrol"] = no_patrol_reason(data, controller)
    save_run(data, out)
    print(summary_text(data))
    # the result before the figures, which take a second or two: flushed, so a pipe shows it too
    print(timing.summary(), flush=True)
    if not args.no_figures:
        paths = write_figures(data, out)
        print(f"figures: {', '.join(p.name for p in paths if p.suffix == '.png')} in {out}/")
    print(f"log: {out}/trajectory.npz, trajectory.csv, meta.json")
    if record is not None:
        from sandbox.plots.animate import animate_run

        try:
            print(f"animation: {animate_run(data, record)}")
        except (RuntimeError, ValueError, OSError) as exc:
            raise CLIError(f"--record '{record}': {exc}") from exc
    return EXIT_OK if verdict.ok else EXIT_RUN_FAILED


def _save_partial(stop, out: Path, args) -> int:
    """Save and draw what an interrupted run flew; exit status 130."""
    from sandbox.log import save_run

    data = stop.data
    if Progress.live_on(sys.stderr):
        sys.stderr.write("\n")
    if len(data.t_s) == 0:
        print(f"recon: {stop.reason} before the first control step: nothing flown, nothing saved", file=sys.stderr)
        return EXIT_INTERRUPTED
    save_run(data, out)
    if not args.no_figures:
        write_figures(data, out)
    print(
        f"recon: {stop.reason} at t = {data.meta['partial']['flown_s']:.2f} s of "
        f"{data.meta['partial']['planned_s']:g} s: the partial log ({len(data.t_s)} rows) and its figures "
        f'are in {out}/ (meta.json: "partial")',
        file=sys.stderr,
    )
    return EXIT_INTERRUPTED


def cmd_figures(args) -> int:
    from sandbox.log import LogError, load_run, version_mismatch

    try:
        data = load_run(args.run_dir)
    except (FileNotFoundError, LogError) as exc:
        raise CLIError(str(exc)) from exc
    mismatch = version_mismatch(data)
    if mismatch:
        print(f"recon: warning: {mismatch}", file=sys.stderr)
    if data.meta.get("partial"):
        print(
            f"recon: warning: a partial log ({data.meta['partial'].get('reason', 'interrupted')} at "
            f"t = {data.meta['partial'].get('flown_s', float('nan')):.2f} s); the figures say so",
            file=sys.stderr,
        )
    paths = write_figures(data, Path(args.run_dir))
    print("\n".join(str(p) for p in paths))
    return 0


RUN_EPILOG = f"""\
The summary ends with the run's verdict, also recorded in meta.json ("verdict"):
  VERDICT: OK, or VERDICT: FAILED: <why, with numbers>, when the run had a contact, broke a
  bound of Section IV (1% tolerance), left the map, went below the floor, had a fallback cascade
  (consecutive fallbacks for a whole prediction horizon) or a non-finite state (sandbox/verdict.py).

exit status:
  {EXIT_OK}    flown, logged, verdict OK
  {EXIT_RUN_FAILED}    flown and logged, but the verdict is FAILED
  {EXIT_USER_ERROR}    a user error: one line on stderr says what to fix (--debug adds the traceback)
  {EXIT_INTERRUPTED}  interrupted (Ctrl-C, SIGTERM): the rows flown are saved, marked "partial" in
       meta.json, and drawn; `recon figures RUN_DIR` redraws them
"""


def _controller_names() -> list[str]:
    from sandbox.control.registry import CONTROLLERS  # no heavy import: factories import lazily

    return list(CONTROLLERS)


#: The NMPC's solvers as `--help` lists them, the default first: written out so that building the
#: parser does not import CasADi; tests/test_cli_errors.py checks it against nmpc.SOLVERS.
SOLVER_HELP = "rti-hpipm-direct (default), ipopt (the reference), rti-hpipm, rti-osqp, rti-qrqp"


def _solver_names() -> str:
    return SOLVER_HELP


def _scenario_names() -> str:
    try:
        from sandbox.scenario import WORLDS_DIR

        return ", ".join(sorted(p.stem for p in WORLDS_DIR.glob("*.toml"))) or "none found"
    except OSError:
        return "none found"


def register(sub) -> None:
    p = sub.add_parser("list", help="list the scenarios")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser(
        "run",
        help="fly a scenario headless and write its log and figures",
        epilog=RUN_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("scenario", help=f"a scenario ({_scenario_names()}) or a path to a scenario TOML")
    p.add_argument(
        "--controller",
        metavar="NAME|module:Class|file.py:Class",
        help=f"controller: {', '.join(_controller_names())}, any of them behind the safety layer as "
        "safe-NAME (default: the scenario's [controller] name behind the layer, e.g. safe-nmpc; "
        "--controller nmpc flies it bare), with latency compensation and a bias observer as comp-NAME "
        "(docs/robustness.md), or your own class as module:Class or path/to/file.py:Class",
    )
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's duration_s)")
    p.add_argument("--solver", help=f"the NMPC's solver: {_solver_names()} (docs/speed.md)")
    p.add_argument("--out", help="run folder (default runs/SCENARIO_CONTROLLER); refused if it holds a run")
    p.add_argument(
        "--force",
        action="store_true",
        help="replace the run already in the folder (its log, figures and animation are removed first)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (default 0)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a parameter, e.g. --set heat.rate_factor=0.1, or a controller's setting as a "
        "[controller.NAME] table would, e.g. --set controller.safe-nmpc.cost_to_go='\"geodesic\"' (repeatable)",
    )
    p.add_argument("--gui", action="store_true", help="open the PyBullet GUI (needs a display; or xvfb-run)")
    p.add_argument("--record", metavar="FILE", help="write a top-view animation, FILE.gif or FILE.mp4")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument(
        "--quiet",
        action="store_true",
        help="no progress (otherwise a live bar on a terminal, a line every 10%% elsewhere)",
    )
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("figures", help="redraw the figures of a run folder")
    p.add_argument("run_dir")
    p.set_defaults(func=cmd_figures)
