"""The `recon` parser and entry point: every sub-command comes from a command module.

Errors are one line on stderr and exit code 2; never a traceback: a CLIError, and any
ValueError, OSError, KeyError, TypeError or RuntimeError reaching `main` (library code raises
those with a message saying what to fix). `recon --debug ...` or RECON_DEBUG=1 prints the
traceback as well.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback
import warnings
from collections.abc import Sequence

from sandbox.cli.common import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USER_ERROR,
    CLIError,
    Parser,
    debug_enabled,
    forget_shown_warnings,
    import_pybullet_quietly,
    one_line,
    show_warning,
)

#: Modules that add sub-commands, in the order `recon --help` lists them: each has
#: `register(subparsers)` adding its parsers, with `set_defaults(func=...)`; a func raises
#: CLIError (or ValueError) for user errors. They are imported when the parser is built.
COMMAND_MODULES: tuple[str, ...] = (
    "sandbox.cli.run",
    "sandbox.reproduce",
    "sandbox.compare",
    "sandbox.cli.sweep",
    "sandbox.grading.commands",
    "sandbox.bench",
    "sandbox.worldgen",
    "sandbox.robustness",
)


#: Exceptions library code raises for what a user can fix; main prints them as one line. A bug
#: of another kind keeps its traceback.
USER_ERRORS = (ValueError, OSError, KeyError, TypeError, RuntimeError)


def _version() -> str:
    from sandbox.log import code_version

    return code_version()


class _Version(argparse.Action):
    """--version: the code version and which HPIPM the NMPC uses (evaluated only when asked)."""

    def __call__(self, parser, namespace, values, option_string=None):
        from sandbox.control import hpipm_lib

        try:
            hpipm = hpipm_lib.describe()
        except (OSError, ValueError) as exc:  # e.g. RECON_HPIPM set to an unknown value
            parser.error(one_line(exc))
        sys.stdout.write(f"recon-sandbox {_version()}\nHPIPM: {hpipm}\n")
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    import_pybullet_quietly()  # the command modules import it; its banner is noise on every command
    parser = Parser(prog="recon", description="MPC reconnaissance sandbox on a PyBullet quadrotor")
    parser.add_argument("--version", action=_Version, nargs=0, help="show the version and which HPIPM is used")
    parser.add_argument(
        "--debug", action="store_true", help="print the traceback of an error too (or set RECON_DEBUG=1)"
    )
    # COMMAND, not the brace list of eleven names, in the usage line; the list follows, one a line
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMAND_MODULES:
        importlib.import_module(module).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    nul = next((a for a in (sys.argv[1:] if argv is None else argv) if "\x00" in a), None)
    if nul is not None:  # no path, name or value can hold one (the OS refuses it deep inside)
        print(f"recon: error: the argument {nul!r} holds a NUL byte; remove it", file=sys.stderr)
        return EXIT_USER_ERROR
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a usage error (one line printed, status 2), --help or --version (0)
        return exc.code if isinstance(exc.code, int) else EXIT_USER_ERROR
    debug = debug_enabled(args.debug)
    try:
        with warnings.catch_warnings():
            forget_shown_warnings()  # once per command
            warnings.showwarning = show_warning  # the library's warnings as one line each, once
            _installed_data_defaults(args)
            return args.func(args)
    except CLIError as exc:
        if debug:
            traceback.print_exc()
        print(f"recon: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_USER_ERROR
    except USER_ERRORS as exc:
        if debug:
            traceback.print_exc()
        print(
            f"recon: error: {_message(exc)}"
            f"{'' if debug else ' (' + type(exc).__name__ + '; --debug shows the traceback)'}",
            file=sys.stderr,
        )
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("recon: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # `recon list | head`: the reader left; nothing to report
        sys.stdout = open(os.devnull, "w")  # so that the interpreter's final flush does not raise again
        return EXIT_OK


def _message(exc: BaseException) -> str:
    """The one line for a library exception: a KeyError without its repr quotes, an OSError with
    its file name."""
    if isinstance(exc, KeyError) and exc.args:
        return one_line(exc.args[0])
    if isinstance(exc, OSError) and exc.strerror:
        where = f": {exc.filename}" if exc.filename else ""
        return one_line(f"{exc.strerror}{where}")
    return one_line(exc) or type(exc).__name__


def _installed_data_defaults(args: argparse.Namespace) -> None:
    """Point `recon lessons export` at the shipped lessons (sandbox/resources.py) when --from is not
    given: sandbox/grading/export.py's LESSONS_DIR is the clone's lessons/ only, which an
    installed wheel does not have."""
    if getattr(args, "lessons_command", None) == "export" and getattr(args, "source", None) is None:
        from sandbox.resources import lessons_dir

        args.source = str(lessons_dir())


if __name__ == "__main__":
    raise SystemExit(main())
