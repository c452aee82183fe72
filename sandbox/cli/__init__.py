"""`recon`: the command line, thin over the library.

    recon list                                   the scenarios, a line each
    recon run SCENARIO [--controller NAME] [--solver NAME] [--duration S] [--out DIR] [--seed N]
                       [--set section.key=value ...] [--gui] [--record FILE.gif|.mp4] [--no-figures]
    recon reproduce [--out DIR]                  the five scenarios, the gallery, the claims table
    recon compare SCENARIO... [--controllers A,B] [--random-layouts N]   controllers side by side
    recon bench [--quick] [--configs A,B] [--no-closed-loop]   the NMPC solvers timed (docs/speed.md)
    recon figures RUN_DIR                        redraw a run's figures from its log
    recon lessons ... / recon grade FILE         the lessons and their autograder

The package: `common` (what every command shares: CLIError, the exit statuses, parse_set,
Progress, check_writable, summary_text, write_figures), `main` (the parser and `main`), `run`
(list, run, figures). The other commands live beside their library code and are listed in
`main.COMMAND_MODULES`.

Errors are one line on stderr and exit code 2; never a traceback. A run that is flown but FAILS
its verdict (sandbox/verdict.py) exits 3.
"""

from sandbox.cli.common import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_RUN_FAILED,
    EXIT_USER_ERROR,
    CLIError,
    Progress,
    check_writable,
    parse_set,
    summary_text,
    write_figures,
)
from sandbox.cli.main import COMMAND_MODULES, build_parser, main

#: the former private name, kept for modules written against sandbox/cli.py
_check_writable = check_writable

__all__ = [
    "main",
    "build_parser",
    "COMMAND_MODULES",
    "CLIError",
    "parse_set",
    "Progress",
    "check_writable",
    "summary_text",
    "write_figures",
    "EXIT_OK",
    "EXIT_USER_ERROR",
    "EXIT_RUN_FAILED",
    "EXIT_INTERRUPTED",
]
