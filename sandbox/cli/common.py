"""What every `recon` sub-command shares: the user-error type, the exit statuses, `--set` parsing,
the progress bar, the output-folder check and the run summary.

The command modules (sandbox/cli/run.py, sandbox/reproduce.py, sandbox/compare.py,
sandbox/bench/command.py, sandbox/grading/commands.py) import from here; this module imports
none of them, so there is no import cycle between the parser and its commands.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import signal
import sys
import time
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: Exit statuses of `recon` (documented in `recon run --help` and the README).
EXIT_OK = 0
#: the command could not do what was asked (one line on stderr: what to fix)
EXIT_USER_ERROR = 2
#: the command ran and wrote its outputs, but a run it flew FAILED its verdict (sandbox/verdict.py)
EXIT_RUN_FAILED = 3
#: interrupted with Ctrl-C
EXIT_INTERRUPTED = 130


class CLIError(Exception):
    """A user error: printed as one line, exit code 2."""


# --- numeric flags ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Number:
    """An argparse `type=` for a number: finite, whole if `integer`, within [lo, hi] (None: open;
    `lo_open` excludes lo itself). The message names the range."""

    lo: float | None = None
    hi: float | None = None
    integer: bool = False
    lo_open: bool = False

    @property
    def __name__(self) -> str:  # argparse names the type in "invalid <name> value" messages
        return "integer" if self.integer else "number"

    def range_text(self) -> str:
        fmt = "d" if self.integer else "g"
        lo = None if self.lo is None else format(int(self.lo) if self.integer else self.lo, fmt)
        hi = None if self.hi is None else format(int(self.hi) if self.integer else self.hi, fmt)
        if lo is not None and hi is not None:
            return f"in {'(' if self.lo_open else '['}{lo}, {hi}]"
        if lo is not None and self.lo == 0:
            return "positive" if self.lo_open else "non-negative"
        if lo is not None:
            return f"{'>' if self.lo_open else '>='} {lo}"
        return f"<= {hi}" if hi is not None else ""

    def __call__(self, text: str) -> float | int:
        kind = "whole number" if self.integer else "finite number"
        rng = self.range_text()
        wanted = f"a {rng} {kind}" if rng in ("positive", "non-negative") else f"a {kind} {rng}".rstrip()
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"needs {wanted}, got '{text}'") from None
        if not math.isfinite(value) or (self.integer and not value.is_integer()):
            raise argparse.ArgumentTypeError(f"needs {wanted}, got '{text}'")
        below = self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo)
        if below or (self.hi is not None and value > self.hi):
            raise argparse.ArgumentTypeError(f"must be {self.range_text()}, got {text}")
        return int(value) if self.integer else value


#: numpy's and PyBullet's seeds: 0 .. 2**32 - 1
SEED = Number(0, 2**32 - 1, integer=True)
#: The range of every numeric flag of every command, by its dest; a flag declared `type=float`
#: or `type=int` and not listed here is still refused when not finite or not whole. Applied by
#: `Parser.add_argument`, so the command modules keep declaring plain float/int.
NUMERIC_FLAGS: dict[str, Number] = {
    "duration": Number(0, None, lo_open=True),  # simulated seconds; the control period is checked per scenario
    "seed": SEED,
    "visit_radius": Number(0, None, lo_open=True),
    "random_layouts": Number(0, 10_000, integer=True),
    "count": Number(1, 10_000, integer=True),
    "pois": Number(1, 1_000, integer=True),
    "max_tries": Number(1, 1_000_000, integer=True),
    "steps": Number(1, None, integer=True),
    "jobs": Number(1, 1024, integer=True),  # worker processes of a sweep (sandbox/sweep.py)
    "samples": Number(1, 1_000_000, integer=True),  # random cases of `recon sweep`
    "loop_duration": Number(0, None, lo_open=True),  # `recon bench --loop`: simulated seconds
    "repeats": Number(1, 1_000, integer=True),
}


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (`recon: error: ...`, exit 2) and every numeric flag checked
    (finite, in its NUMERIC_FLAGS range) where it enters. Sub-parsers are of this class too."""

    def add_argument(self, *args, **kwargs):
        kind = kwargs.get("type")
        if kind in (float, int):
            dest = kwargs.get("dest") or next((a.lstrip("-") for a in args if a.startswith("--")), args[0])
            dest = dest.replace("-", "_")
            kwargs["type"] = NUMERIC_FLAGS.get(dest, Number(integer=kind is int))
        return super().add_argument(*args, **kwargs)

    def _get_values(self, action, arg_strings):
        # Python 3.11's argparse drops a lone '--' value ("--duration=--") and hands the flag an
        # empty list instead of an error: refuse it as a missing value
        if action.nargs is None and action.option_strings and arg_strings == ["--"]:
            self.error(f"argument {'/'.join(action.option_strings)}: expected a value, got '--'")
        return super()._get_values(action, arg_strings)

    def _check_value(self, action, value):
        # argparse's own text, "argument command: invalid choice: 'runn' (choose from 'list', ...)",
        # read "command invalid choice" once made one line; this names what was given, the closest
        # known value and every one
        if action.choices is not None and value not in action.choices:
            from sandbox.options import did_you_mean

            known = [str(c) for c in action.choices]
            close = did_you_mean(value, known)
            if isinstance(action, argparse._SubParsersAction):
                text = f"no command '{self.prog} {value}'{close}; the commands: {', '.join(known)}"
            else:
                flag = "/".join(action.option_strings) or action.dest
                text = f"{flag} '{value}' is not one of: {', '.join(known)}{close}"
            raise argparse.ArgumentError(None, text)
        super()._check_value(action, value)

    def error(self, message: str):  # argparse's usage block + message, made one line
        message = one_line(message)
        sub = next((a for a in self._actions if isinstance(a, argparse._SubParsersAction)), None)
        if sub is not None and message == f"the following arguments are required: {argparse._get_action_name(sub)}":
            # not "required: {generate,list-kinds,fly}" (or the parser's dest, "lessons_command")
            message = f"{self.prog} needs a command: {', '.join(sub.choices)}"
        message = re.sub(r"^argument ([^:]+): ", r"\1 ", message)  # "--duration must be positive"
        self.exit(EXIT_USER_ERROR, f"recon: error: {message} (see {self.prog} --help)\n")


def one_line(text: object) -> str:
    """A message as one line: inner newlines become '; '."""
    return "; ".join(part.strip() for part in str(text).strip().splitlines() if part.strip())


def debug_enabled(argv_flag: bool = False) -> bool:
    """--debug, or RECON_DEBUG set to anything but '', '0', 'false', 'no'."""
    return argv_flag or os.environ.get("RECON_DEBUG", "").strip().lower() not in ("", "0", "false", "no")


def check_duration(duration_s: float, control_period_s: float, what: str = "--duration") -> float:
    """A flight length that holds at least one control period; CLIError otherwise."""
    if not math.isfinite(duration_s) or duration_s < control_period_s - 1e-12:
        raise CLIError(
            f"{what} must be at least one control period ({control_period_s:g} s, sim.control_period_s), "
            f"got {duration_s:g}"
        )
    return duration_s


def split_list(text: str, flag: str, example: str) -> list[str]:
    """The names of a comma-separated flag ("tsp,hover"), each once, in order; CLIError for none
    at all or an empty one between commas ("tsp,,hover": a name left out?)."""
    items = [part.strip() for part in text.split(",")]
    if not any(items):
        raise CLIError(f"{flag} needs at least one name, e.g. {flag} {example}")
    if "" in items:
        raise CLIError(f"{flag} '{text}' has an empty name between commas: give the names, e.g. {flag} {example}")
    return list(dict.fromkeys(items))


def parse_set(items: Sequence[str]) -> dict[str, Any]:
    """['heat.rate_factor=0.1', 'bounds.x_m=[0, 5]'] -> dict; values are read as TOML values."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise CLIError(f"--set needs section.key=value, got '{item}'")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()  # a bare word: let the type check say what is expected
        if key.strip() in out and out[key.strip()] != value:
            raise CLIError(
                f"--set {key.strip()} given twice ({out[key.strip()]!r}, then {value!r}): give each key once"
            )
        out[key.strip()] = value
    return out


class Progress:
    """Progress of a run on stderr: sim time, solve time, summed heat, fallbacks, wall time.

    On a terminal, one live bar redrawn in place (at most every `min_interval_s`); elsewhere (a
    file, a CI log, a pipe) a plain line at every tenth of the run, so a log gets ten lines and
    no carriage returns. `live` forces either.
    """

    def __init__(
        self, stream=None, width: int = 28, min_interval_s: float = 0.1, live: bool | None = None, lines: int = 10
    ):
        self.stream = sys.stderr if stream is None else stream
        self.width, self.min_interval_s, self.lines = width, min_interval_s, lines
        self.live = self.live_on(self.stream) if live is None else live
        self.t_wall0 = time.perf_counter()
        self._last = 0.0
        self._next_line = 1

    @staticmethod
    def live_on(stream) -> bool:
        """True when `stream` is a terminal (and TERM is not 'dumb')."""
        isatty = getattr(stream, "isatty", None)
        return bool(isatty and isatty()) and os.environ.get("TERM", "") != "dumb"

    def _text(self, step: int, n_steps: int, row: dict, now: float) -> str:
        return (
            f"t={row['t_s']:6.1f} s  solve={1e3 * row['solve_time_s']:6.1f} ms  sum(xi)={row['heat_sum']:5.2f}  "
            f"fallbacks={row['fallbacks']}  wall={now - self.t_wall0:5.1f} s"
        )

    def __call__(self, step: int, n_steps: int, row: dict) -> None:
        now = time.perf_counter()
        frac = step / n_steps
        if not self.live:
            if step < n_steps and frac * self.lines < self._next_line:
                return
            self._next_line = int(frac * self.lines) + 1
            self.stream.write(f"{100 * frac:3.0f}%  {self._text(step, n_steps, row, now)}\n")
            self.stream.flush()
            return
        if step < n_steps and now - self._last < self.min_interval_s:
            return
        self._last = now
        bar = "#" * int(frac * self.width) + "-" * (self.width - int(frac * self.width))
        self.stream.write(f"\r[{bar}] {self._text(step, n_steps, row, now)}")
        if step == n_steps:
            self.stream.write("\n")
        self.stream.flush()


@contextlib.contextmanager
def sigterm_as_interrupt():
    """Within the block SIGTERM raises KeyboardInterrupt("terminated (SIGTERM)"), as Ctrl-C
    does, so the closed loop keeps what it flew (sandbox.loop.RunInterrupted)."""

    def handler(signum, frame):
        raise KeyboardInterrupt("terminated (SIGTERM)")

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread: leave SIGTERM alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def import_pybullet_quietly() -> None:
    """Import pybullet with its C-level "pybullet build time" banner sent to /dev/null (the
    extension writes it to file descriptor 2 itself, past sys.stderr)."""
    if "pybullet" in sys.modules:
        return
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = [os.dup(1), os.dup(2)]
    except (OSError, ValueError):  # no real descriptors (an embedded interpreter): import as it is
        import pybullet

        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
            try:
                import pybullet  # noqa: F401
            finally:
                try:  # flush what C's stdio buffered while the descriptors pointed at /dev/null
                    import ctypes

                    ctypes.CDLL(None).fflush(None)
                except (OSError, AttributeError):
                    pass
    finally:
        for fd, copy in ((1, saved[0]), (2, saved[1])):
            os.dup2(copy, fd)
            os.close(copy)


def check_writable(out: Path) -> None:
    """Create the output folder `out` if needed; CLIError (one line) if nothing can be written there."""
    from sandbox.log import ensure_writable_dir

    check_out_folder(out)
    try:
        ensure_writable_dir(out)
    except OSError as exc:
        raise CLIError(str(exc)) from exc


def check_out_folder(out: str | Path, flag: str = "--out") -> None:
    """CLIError for an output folder that is a file already, or a path no file system takes."""
    check_path_text(out, flag)
    if Path(out).exists() and not Path(out).is_dir():
        raise CLIError(f"{flag} '{out}' is a file, not a folder; choose another {flag}")


def check_path_text(path: str | Path, flag: str) -> None:
    """CLIError for a path no file system takes: a NUL byte, or a name longer than the system's
    limit (os.pathconf NAME_MAX, 255 bytes on Linux) or a path longer than PATH_MAX."""
    text = os.fspath(path)
    if "\x00" in text:
        raise CLIError(f"{flag} {text!r}: a path cannot hold a NUL byte")
    try:
        name_max, path_max = os.pathconf("/", "PC_NAME_MAX"), os.pathconf("/", "PC_PATH_MAX")
    except (OSError, ValueError, AttributeError):  # not POSIX: the usual limits
        name_max, path_max = 255, 4096
    long_part = next((p for p in Path(text).parts if len(os.fsencode(p)) > name_max), None)
    if long_part is not None or len(os.fsencode(text)) >= path_max:
        what = f"a name of {len(os.fsencode(long_part))} bytes" if long_part else f"{len(os.fsencode(text))} bytes"
        raise CLIError(
            f"{flag} '{text[:40]}...': {what}, past the system's limit ({name_max} per name, {path_max} in all)"
        )


@contextlib.contextmanager
def output_folder(out: Path):
    """`check_writable(out)` at once (an unwritable --out is refused before any work), and when the
    block raises (a bad input found later, Ctrl-C), the folders this created removed again while
    still empty: a refused command leaves nothing behind."""
    out = Path(out)
    missing = [p for p in (out, *out.parents) if not p.exists()]  # deepest first
    check_writable(out)
    try:
        yield out
    except BaseException:
        for folder in missing:
            try:
                folder.rmdir()
            except OSError:  # not empty (something was written), or gone: keep the rest
                break
        raise


def check_controller_sets(overrides: dict[str, Any], scenarios: Sequence[Any]) -> None:
    """Build every registered controller a `controller.NAME.KEY=VALUE` override names, with each
    scenario's settings for it, so that a misspelt key or a bad value is refused before anything
    flies: a controller checks its settings when it is built, and one that is not flown would
    otherwise ignore them. CLIError naming the override."""
    named = sorted({k.split(".")[1] for k in overrides if k.startswith("controller.") and k.count(".") >= 2})
    if not named:
        return
    from sandbox.control.registry import ControllerNotAvailable, is_registered, make_controller, scenario_settings

    for name in named:
        if not is_registered(name):  # a user's class (module:Class) reads its own table
            continue
        for scenario in scenarios:
            try:
                make_controller(name, scenario_settings(scenario.controller, name))
            except ControllerNotAvailable:
                continue
            except (ValueError, TypeError) as exc:
                keys = ", ".join(k for k in overrides if k.split(".")[1] == name)
                raise CLIError(f"--set {keys}: {one_line(exc)}") from exc


def summary_text(run, visit_radius_m: float = 1.0) -> str:
    """The run summary `recon run` prints: solve time, heat, visits, patrol metrics, bounds, and
    last the verdict line (run.meta["verdict"] if recorded, else computed; sandbox/verdict.py)."""
    from sandbox.metrics import constraint_table, mean_summed_heat, patrol_metrics, summary_lines, visit_times
    from sandbox.verdict import Verdict, verdict

    st = run.solve_time_s[:-1] * 1e3
    lines = [
        (
            f"scenario {run.meta['scenario']['name']}, controller {run.meta['controller']}, "
            f"{run.meta['duration_s']:.1f} s simulated"
        ),
        (
            f"solve time: median {np.median(st):.2f} ms, p95 {np.percentile(st, 95):.2f} ms, "
            f"max {st.max():.2f} ms; fallbacks {int(run.fallback.sum())}"
        ),
        (
            f"time-averaged summed heat {mean_summed_heat(run):.3f}; peak heat {run.heat.max():.3f}; "
            f"contact steps {int(run.contact.sum())}; saturated steps {int(run.saturated.sum())}"
        ),
        f"visits (planar distance < {visit_radius_m:g} m):",
    ]
    for name, times in zip(run.poi_names, visit_times(run, visit_radius_m), strict=True):
        first = f"first at {times[0]:.1f} s" if times else "never"
        lines.append(f"  {name}: {len(times)} visit(s), {first}")
    lines.append("patrol metrics (definitions: sandbox/metrics.py, docs/baselines.md):")
    lines += summary_lines(patrol_metrics(run, visit_radius_m, max(1.5, visit_radius_m)))
    lines.append("constraints on the plant trajectory (tolerance 1% of the bound's range):")
    lines.append(f"  {'bound':<18}{'lower':>9}{'upper':>9}{'min seen':>11}{'max seen':>11}  holds")
    for row in constraint_table(run):
        lines.append(
            f"  {row.name:<18}{row.lower:>9.3g}{row.upper:>9.3g}{row.worst_low:>11.4g}"
            f"{row.worst_high:>11.4g}  {'yes' if row.holds else 'NO'}"
        )
    if run.meta.get("no_patrol"):
        lines.append(f"NO PATROL: {run.meta['no_patrol'].removeprefix('no patrol: ')}")
    v = Verdict.from_dict(run.meta["verdict"]) if "verdict" in run.meta else verdict(run)
    lines.append(v.line())
    return "\n".join(lines)


def write_figures(run, out_dir: Path) -> list[Path]:
    """A run's figures (sandbox.plots.run) as PNG and SVG in out_dir; returns the paths."""
    from sandbox.plots import save_figure
    from sandbox.plots.run import run_figures

    paths = []
    for stem, fig in run_figures(run).items():
        paths += save_figure(fig, out_dir / stem)
    return paths


_shown_warnings: set[str] = set()


def show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A library warning (e.g. `RealTimeWarning`, the CasADi fallback) as `recon: warning: ...`,
    without the file and line Python's default adds; a text already printed (by the command
    itself) is not repeated within one command."""
    text = one_line(message)
    if text in _shown_warnings:
        return
    _shown_warnings.add(text)
    print(f"recon: warning: {text}", file=sys.stderr)


def forget_shown_warnings() -> None:
    """A new command: every warning may be shown again."""
    _shown_warnings.clear()


def note_warning_shown(text: str) -> None:
    """Tell the warning printer a command has printed `text` itself (so it is shown once)."""
    _shown_warnings.add(one_line(text))


__all__ = [
    "show_warning",
    "forget_shown_warnings",
    "note_warning_shown",
    "CLIError",
    "Number",
    "NUMERIC_FLAGS",
    "SEED",
    "Parser",
    "one_line",
    "debug_enabled",
    "check_duration",
    "EXIT_OK",
    "EXIT_USER_ERROR",
    "EXIT_RUN_FAILED",
    "EXIT_INTERRUPTED",
    "parse_set",
    "split_list",
    "Progress",
    "check_writable",
    "check_path_text",
    "check_out_folder",
    "check_controller_sets",
    "output_folder",
    "summary_text",
    "write_figures",
]
