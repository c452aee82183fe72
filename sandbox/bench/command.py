"""`recon bench`: the command line over sandbox.bench (options, progress bar, JSON output)."""

# A command-line front end: printing is its job (pyproject's per-file T201 exemption still names
# the old sandbox/bench.py module).

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from sandbox.bench.measure import CONFIGS, DEFAULT_CONFIGS, KINEMATIC, QUICK_CONFIGS, bench, scaling
from sandbox.bench.report import format_scaling, format_table, scaling_figure
from sandbox.bench.states import STATES_PATH, ProgressFn, load_states, record_states
from sandbox.cli.common import EXIT_RUN_FAILED, CLIError, check_writable, split_list

BENCH_OUT = "runs/bench/bench.json"
SCALING_OUT = "runs/bench/scaling.json"


def cmd_bench(args) -> int:
    peer = _peer(args)
    if args.loop:  # the closed loop's time per component (sandbox/bench/loop.py)
        from sandbox.bench.loop import run_from_args

        try:
            return run_from_args(args)
        except (ValueError, OSError) as exc:
            raise CLIError(f"--loop: {exc}") from exc
    if args.scaling:
        out = Path(args.out or SCALING_OUT)  # the JSON; the figure beside it, named after it
        check_writable(out.parent)
        given = f"ipopt,rti-hpipm-direct,{KINEMATIC}" if args.configs is None else args.configs
        configs = split_list(given, "--configs", "ipopt,rti-hpipm")
        unknown = [c for c in configs if c not in CONFIGS and c != KINEMATIC]
        if unknown:
            raise CLIError(f"unknown --configs {', '.join(unknown)}; choose from: {', '.join(CONFIGS)}")
        rows = scaling(configs, cache_dir=args.cache_dir, progress=None if args.quiet else _bar("scaling"))
        out.write_text(json.dumps(rows, indent=2))
        from sandbox.plots import save_figure

        paths = save_figure(scaling_figure(rows), out.with_suffix(""))
        print(format_scaling(rows))
        print(f"json: {out}; figure: {', '.join(str(p) for p in paths)}")
        return 0
    if args.record_states:
        path = Path(args.record_states)
        check_writable(path.parent)
        bar = _bar("recording states")
        print(f"recorded {record_states(path, progress=bar)}")
        return 0
    if args.configs is not None:  # "" too: an empty list is refused, not taken for the default
        configs = split_list(args.configs, "--configs", "ipopt,rti-hpipm")
    else:
        configs = list(QUICK_CONFIGS if args.quick else DEFAULT_CONFIGS)
    unknown = [c for c in configs if c not in CONFIGS]
    if unknown:
        raise CLIError(f"unknown --configs {', '.join(unknown)}; choose from: {', '.join(CONFIGS)}")
    if args.steps is not None and args.steps < 2:
        raise CLIError(f"--steps must be at least 2 (one cold and one warm step per window), got {args.steps}")
    if args.duration is not None and args.duration <= 0:
        raise CLIError(f"--duration must be positive, got {args.duration}")
    out = Path(args.out or BENCH_OUT)
    check_writable(out.parent)
    duration = args.duration if args.duration is not None else (10.0 if args.quick else 120.0)
    steps = args.steps if args.steps is not None else (6 if args.quick else None)
    try:
        result = bench(
            configs,
            args.states,
            steps,
            None if args.no_closed_loop else duration,
            args.cache_dir,
            None if args.quiet else _bar("bench"),
        )
    except FileNotFoundError as exc:
        raise CLIError(str(exc)) from exc
    peer_error = None
    if peer is not None:
        try:  # the bench's own figures are kept (and written) when the peer fails
            result["peers"] = {peer.PEERS[0]: peer.run_peer(load_states(args.states), steps, args.cache_dir)}
        except (RuntimeError, peer.PeerUnavailable) as exc:
            peer_error = str(exc)
            result["peers"] = {peer.PEERS[0]: {"error": peer_error}}
    out.write_text(json.dumps(result, indent=2, default=_json_default))
    print(format_table(result))
    if peer is not None and peer_error is None:
        print(peer.format_peer(result["peers"][peer.PEERS[0]]))
    print(f"json: {out}")
    if peer_error is not None:
        print(f"recon: error: the {args.peer} peer FAILED: {' | '.join(peer_error.splitlines())}", file=sys.stderr)
        return EXIT_RUN_FAILED
    return 0


def _peer(args):
    """sandbox.bench.acados_peer when `--peer acados` is asked for and installed (else CLIError:
    the allowed values, or how to install it), None without `--peer`."""
    if args.peer is None:
        return None
    if args.scaling or args.record_states or args.loop:
        raise CLIError("--peer measures the recorded states: it does not go with --scaling, --record-states or --loop")
    from sandbox.bench import acados_peer

    try:
        acados_peer.check_peer(args.peer)
        acados_peer.check_installed()
    except (ValueError, acados_peer.PeerUnavailable) as exc:
        raise CLIError(str(exc)) from exc
    return acados_peer


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def _bar(title: str, width: int = 28, stream=None) -> ProgressFn:
    """A progress bar on `stream` (stderr): redrawn in place with \\r on a terminal; elsewhere (a
    file, a pipe, a CI log) one plain line per tenth of the work, so a log is not one long line."""
    out = stream if stream is not None else sys.stderr
    tty = bool(getattr(out, "isatty", lambda: False)())
    t0, last, tenth = time.perf_counter(), [0.0], [-1]

    def progress(done: int, total: int, what: str) -> None:
        now = time.perf_counter()
        if not tty:
            k = 10 * done // max(total, 1)
            if k > tenth[0]:
                tenth[0] = k
                out.write(f"{title}: {done}/{total} {what} wall={now - t0:.1f} s\n")
                out.flush()
            return
        if done < total and now - last[0] < 0.1:
            return
        last[0] = now
        n = int(width * done / max(total, 1))
        out.write(f"\r{title} [{'#' * n}{'-' * (width - n)}] {done}/{total} {what:<32.32} wall={now - t0:6.1f} s")
        if done >= total:
            out.write("\n")
        out.flush()

    return progress


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "bench",
        help="time the NMPC's solver configurations on recorded states and in closed loop; print a table, write JSON",
    )
    p.add_argument(
        "--configs",
        help=f"comma-separated configurations (default {','.join(DEFAULT_CONFIGS)}; all: {','.join(CONFIGS)})",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help=f"a small version: {','.join(QUICK_CONFIGS)}, 6 steps per window, a 10 s closed loop",
    )
    p.add_argument("--no-closed-loop", action="store_true", help="skip the closed-loop runs")
    p.add_argument("--duration", type=float, help="closed-loop seconds (default 120, --quick 10)")
    p.add_argument("--steps", type=int, help="states per recorded window (default all)")
    p.add_argument("--states", default=str(STATES_PATH), help="the recorded states (.npz)")
    p.add_argument(
        "--cache-dir", help="folder of compiled stage functions (default $RECON_CACHE_DIR or ~/.cache/recon)"
    )
    p.add_argument(
        "--out",
        help=f"JSON output (default {BENCH_OUT}; with --scaling {SCALING_OUT}, its figure beside it, same stem)",
    )
    p.add_argument(
        "--record-states",
        metavar="PATH",
        help="record the states file from IPOPT closed loops of the five scenarios, then exit",
    )
    p.add_argument(
        "--scaling",
        action="store_true",
        help="latency against the number of POIs (5, 10, 20, 50, 100) and the horizon (15, 30, 60), then exit",
    )
    p.add_argument(
        "--peer",
        help="also solve the default's problems on the same states with a peer solver in its own environment: "
        "acados (SQP_RTI + HPIPM; install with `make acados`)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--loop", action="store_true", help="time the closed loop per component (plant, sensors, ...), then exit"
    )
    from sandbox.bench.loop import add_arguments

    add_arguments(p)  # on the parser itself, whose add_argument checks numeric flags
    p.set_defaults(func=cmd_bench)
