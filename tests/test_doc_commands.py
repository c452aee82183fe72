"""Every `recon ...` command the documentation shows is one the real parser takes, and every
`from sandbox... import X` of its Python examples imports.

The commands are found, not listed: every line of a fenced or indented code block, and every
inline code span, of README.md, lessons/README.md, docs/**/*.md, worlds/README.md and
CONTRIBUTING.md that runs `recon` (also as
`.venv/bin/recon`, `python -m sandbox`, after `$ `, `&&`, an environment assignment or
`xvfb-run -a`). Each is checked against the parser `sandbox.cli.build_parser()` builds, without
running it:

- the sub-command exists (`recon worlds generate`: each level), every option is spelt in full and
  exists for that sub-command, a flag that takes no value is given none;
- every concrete value parses with the option's own type and choices (`--duration -1` does not);
- the names a value holds exist: scenarios, controllers (`safe-`/`comp-` prefixes, or a user's
  `file.py:Class`), solvers, bench configurations, disturbance kinds, world kinds, lessons and
  exercises, sweep metrics, the keys of `--set`, `--grid` and `--random` (loaded with the
  scenario, as the command loads them) (`NAME_CHECKS`, by the option's dest);
- a complete command (a code block's line with no placeholder) parses as a whole with
  `parse_args`; an inline span may be a fragment (`recon compare --jobs N`), so only its
  required arguments may be missing.

Placeholders are not values: a word in capitals (`SCENARIO`, `DIR`, `N`, `tcp://HEAD:8786`), a
`...`, a shell variable, alternatives `a|b` (each alternative is checked) and the few lowercase
metavariables of `PLACEHOLDERS`. A usage synopsis (`[--out DIR]`) has its brackets removed and
is checked option by option.

**Commands meant to fail.** A block line `$ recon ...` directly followed by a line
`recon: error: MESSAGE` is an example of a refusal (docs/cli.md says so for writers): it must be
refused, with exit status 2, and its first line on stderr must start with MESSAGE (a trailing
`...` in the docs shortens it). It is run through `sandbox.cli.main` in a temporary folder with
the flight replaced by a failure, so a documented error that stops being one fails here. Those
are the only commands this file runs.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import difflib
import importlib
import io
import re
import shlex
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from sandbox.cli import build_parser, main
from sandbox.cli.common import EXIT_USER_ERROR, CLIError, parse_set
from sandbox.grading.grader import GRADER_MODULES, exercises_for

ROOT = Path(__file__).resolve().parent.parent


def doc_pages() -> list[Path]:
    """README.md, lessons/README.md, every page under docs/ (the build hooks have none), and the
    two other pages a user is sent to: worlds/README.md (the scenario format) and CONTRIBUTING.md.
    Not CHANGELOG.md: it records the commands of its day."""
    docs = sorted(p for p in (ROOT / "docs").rglob("*.md") if "hooks" not in p.parts)
    top = [ROOT / "README.md", ROOT / "lessons" / "README.md", ROOT / "worlds" / "README.md", ROOT / "CONTRIBUTING.md"]
    return [*top, *docs]


# --- finding the commands --------------------------------------------------------------------

FENCE = re.compile(r"^\s*(```+|~~~+)\s*([\w+-]*)")
#: how a line or a span starts `recon` (the program itself is dropped from the tokens)
PROGRAMS = (("recon",), (".venv/bin/recon",), ("python", "-m", "sandbox"), (".venv/bin/python", "-m", "sandbox"))
SHELL_SEPARATORS = {"&&", "||", ";", "|"}
REDIRECTS = re.compile(r"^(?:\d?>>?|<|\d?>&\d)$")
ENV_ASSIGNMENT = re.compile(r"^[A-Z_][A-Z0-9_]*=")
ERROR_LINE = re.compile(r"^\s*(?:\$\s+)?recon: error: (.*)$")
INLINE = re.compile(r"(?<!`)`([^`\n]+(?:\n[^`\n]+)?)`(?!`)")


@dataclass(frozen=True)
class DocCommand:
    """One `recon` command of a page: its tokens after the program name."""

    page: Path
    line: int
    text: str
    tokens: tuple[str, ...]
    inline: bool
    #: the `recon: error:` line that follows it in its block (a command meant to fail), or None
    expected_error: str | None = None

    def where(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}: {self.text.strip()}"


def _commands_of(text: str) -> Iterator[list[str]]:
    """The token lists of the `recon` commands in a shell line (after `&&`, `;`, a pipe)."""
    try:
        tokens = shlex.split(text, comments=True)
    except ValueError as exc:  # an unbalanced quote
        yield ["<unparsable>", f"{exc}"]
        return
    segment: list[str] = []
    for token in [*tokens, "&&"]:
        if token not in SHELL_SEPARATORS:
            segment.append(token)
            continue
        cleaned = _strip_shell(segment)
        if cleaned is not None:
            yield cleaned
        segment = []


def _strip_shell(segment: list[str]) -> list[str] | None:
    """The tokens after the program, without redirections and leading VAR=value, or None when
    the segment does not run recon."""
    out: list[str] = []
    skip = False
    for token in segment:
        if skip:
            skip = False
            continue
        if REDIRECTS.match(token):
            skip = not re.search(r"&\d$", token)  # "> file" names its file next; "2>&1" does not
            continue
        out.append(token)
    while out and ENV_ASSIGNMENT.match(out[0]):
        out.pop(0)
    if out[:2] == ["xvfb-run", "-a"]:
        out = out[2:]
    for program in PROGRAMS:
        if tuple(out[: len(program)]) == program:
            rest = out[len(program) :]
            if rest and rest[0].endswith(":"):  # output ("recon compare: runner: ..."), not a command
                return None
            return rest
    return None


#: a line or span that runs recon; "recon: error: ..." and "recon compare: runner: ..." are output
STARTS_RECON = re.compile(
    r"(?:[A-Z_][A-Z0-9_]*=\S*\s+)*(?:xvfb-run -a\s+)?(?:(?:\.venv/bin/)?recon|(?:\.venv/bin/)?python -m sandbox)"
    r"(?:\s+[\w-]+(?=\s|$)(?!:)|\s+-|\s*$)"
)


def _starts_recon(text: str) -> bool:
    return bool(STARTS_RECON.match(text.strip().removeprefix("$").strip()))


def extract(page: Path) -> list[DocCommand]:
    """The commands of one page: code-block lines (fenced or indented) and inline code spans."""
    lines = page.read_text(encoding="utf-8").splitlines()
    found: list[DocCommand] = []
    prose: list[tuple[int, str]] = []
    fence: str | None = None
    i = 0
    while i < len(lines):
        line = lines[i]
        m = FENCE.match(line)
        if m and (fence is None or m.group(1)[0] == fence[0]):
            fence = m.group(1) if fence is None else None
            i += 1
            continue
        in_block = fence is not None or (line.startswith(("    ", "\t")) and _starts_recon(line))
        if not in_block:
            prose.append((i + 1, line))
            i += 1
            continue
        start = i
        joined = line
        while joined.rstrip().endswith("\\") and i + 1 < len(lines):  # a continued shell line
            i += 1
            joined = joined.rstrip()[:-1] + " " + lines[i].strip()
        if _starts_recon(joined):
            after = next((lines[j] for j in range(i + 1, len(lines)) if lines[j].strip()), "")
            error = ERROR_LINE.match(after) if joined.strip().startswith("$") else None
            for tokens in _commands_of(joined.strip().removeprefix("$")):
                found.append(
                    DocCommand(page, start + 1, joined, tuple(tokens), False, error.group(1) if error else None)
                )
        i += 1
    # inline spans, a paragraph at a time (a span may wrap onto the next line)
    text = "\n".join(line for _, line in prose)
    numbers = [n for n, _ in prose]
    for m in INLINE.finditer(text):
        span = m.group(1).replace("\n", " ")
        if _starts_recon(span):
            line_no = numbers[text.count("\n", 0, m.start())]
            found.extend(DocCommand(page, line_no, span, tuple(t), True) for t in _commands_of(span))
    return found


def all_commands() -> list[DocCommand]:
    return [c for page in doc_pages() for c in extract(page)]


# --- placeholders and synopses ---------------------------------------------------------------

#: lowercase metavariables the pages use where capitals would read badly
PLACEHOLDERS = {"section.key=value", "section.key", "module:Class", "path/to/file.py:Class", "file.py:Class"}
CAPITAL_WORD = re.compile(r"(?<![A-Za-z])[A-Z][A-Z0-9_]*(?![a-z])")


def is_placeholder(token: str) -> bool:
    """A metavariable, not a value: a word in capitals, '...', a shell variable, <...>."""
    return (
        token in PLACEHOLDERS
        or "..." in token
        or "$" in token
        or token.startswith("<")
        or bool(CAPITAL_WORD.search(token.split("=", 1)[-1] if token.startswith("-") else token))
    )


def is_synopsis(tokens: tuple[str, ...]) -> bool:
    """A usage line: optional parts in brackets (`[--out DIR]`), alternatives as a separate `|`."""
    return any(t.startswith("[") or t == "|" or (t.endswith("]") and "=" not in t) for t in tokens)


def unbracket(tokens: tuple[str, ...]) -> list[str]:
    """A synopsis' tokens without brackets, defaults in parentheses and `|` between flags."""
    out = []
    for t in tokens:
        t = t.lstrip("[").rstrip("]") if "=" not in t else t.lstrip("[")
        if t.endswith("]") and t.count("[") < t.count("]"):
            t = t.rstrip("]")
        if not t or t == "|" or (t.startswith("(") and t.endswith(")")):
            continue
        out.append(t)
    return out


# --- what the values name --------------------------------------------------------------------


@dataclass
class Context:
    """A command's concrete values by dest, for the checks that need another option's value."""

    command: tuple[str, ...]
    values: dict[str, list[str]] = field(default_factory=dict)

    def first(self, dest: str, default: str | None = None) -> str | None:
        concrete = [v for v in self.values.get(dest, []) if not is_placeholder(v)]
        return concrete[0] if concrete else default


def _scenario_names() -> list[str]:
    from sandbox.scenario import WORLDS_DIR

    return sorted(p.stem for p in WORLDS_DIR.glob("*.toml"))


def check_scenario(value: str, ctx: Context) -> str | None:
    if value.endswith(".toml") or "/" in value:  # a file, often one the command before wrote
        if value.startswith("worlds/") and not (ROOT / value).is_file():
            return f"no scenario file {value} in the repository"
        return None
    names = _scenario_names()
    return None if value in names else f"no scenario '{value}'{_close(value, names)} (known: {', '.join(names)})"


def _one_controller(name: str, own: bool) -> str | None:
    from sandbox.cli.plugins import is_spec
    from sandbox.control.registry import is_registered, unknown_controller

    if is_spec(name):
        return None if own else f"'{name}': a module:Class is not taken here, only registered names"
    return None if is_registered(name) else unknown_controller(name, own=own)


def _names(value: str) -> list[str]:
    return [v.strip() for v in value.split(",")]


def check_controller(value: str, ctx: Context) -> str | None:
    return _one_controller(value, own=ctx.command[0] in ("run", "sweep", "compare"))


def check_controllers(value: str, ctx: Context) -> str | None:
    own = ctx.command[0] == "compare"
    return next((p for p in (_one_controller(n, own) for n in _names(value)) if p), None)


def check_solver(value: str, ctx: Context) -> str | None:
    from sandbox.control.nmpc import SOLVERS

    return None if value in SOLVERS else f"no solver '{value}'{_close(value, SOLVERS)} (known: {', '.join(SOLVERS)})"


def check_configs(value: str, ctx: Context) -> str | None:
    from sandbox.bench.measure import CONFIGS, KINEMATIC

    known = [*CONFIGS, KINEMATIC] if "--scaling" in ctx.values.get("_flags", []) else list(CONFIGS)
    bad = [c for c in _names(value) if c not in known]
    return f"no bench configuration {', '.join(bad)}{_close(bad[0], known)}" if bad else None


def check_robustness_kinds(value: str, ctx: Context) -> str | None:
    from sandbox.robustness import EXTRA_KINDS, KINDS

    known = KINDS + EXTRA_KINDS  # the matrix and the model errors beyond it
    bad = [k for k in _names(value) if k not in known]
    return f"no disturbance kind {', '.join(bad)} (known: {', '.join(known)})" if bad else None


def check_levels(value: str, ctx: Context) -> str | None:
    try:
        [float(v) for v in _names(value)]
    except ValueError:
        return f"--levels takes numbers, got '{value}'"
    return None


def check_world_kind(value: str, ctx: Context) -> str | None:
    from sandbox.userworlds import KINDS as USER_KINDS
    from sandbox.worldgen import KINDS

    known = [*(USER_KINDS if ctx.first("family") == "user" else KINDS), "all"]
    return None if value in known else f"no world kind '{value}' (known: {', '.join(known)})"


def _lessons() -> dict[str, list[str]]:
    """Every graded lesson and its exercises' names (what `recon grade --lesson/--exercise` take)."""
    return {lesson: [e.name for e in exercises_for(lesson)] for lesson in GRADER_MODULES}


def check_lesson(value: str, ctx: Context) -> str | None:
    known = list(_lessons())
    return None if value in known else f"no lesson '{value}'{_close(value, known)} (known: {', '.join(known)})"


def check_exercise(value: str, ctx: Context) -> str | None:
    lessons = _lessons()
    lesson = ctx.first("lesson") or next(
        (k for s in ctx.values.get("submissions", []) for k in lessons if Path(s).stem == k), None
    )
    known = lessons.get(lesson, []) if lesson else [e for ex in lessons.values() for e in ex]
    return None if value in known else f"no exercise '{value}' in {lesson or 'any lesson'}{_close(value, known)}"


def check_metric(value: str, ctx: Context) -> str | None:
    from sandbox.sweep import check_metric as library_check

    try:
        library_check(value)
    except ValueError as exc:
        return str(exc)
    return None


def check_peer(value: str, ctx: Context) -> str | None:
    from sandbox.bench.acados_peer import PEERS

    return None if value in PEERS else f"no peer '{value}' (known: {', '.join(PEERS)})"


def _load(scenario: str, overrides: dict) -> str | None:
    """The loader's message for these overrides on this scenario, or None (the loader checks
    every key and value, and a controller's settings are built, as `recon run --set` does)."""
    from sandbox.scenario import ScenarioError, load_scenario

    try:
        loaded = load_scenario(scenario, overrides)
    except KeyError as exc:
        return str(exc.args[0]) if exc.args else str(exc)
    except (ScenarioError, TypeError, ValueError) as exc:
        return str(exc)
    from sandbox.cli.common import check_controller_sets

    try:
        check_controller_sets(overrides, [loaded])
    except CLIError as exc:
        return str(exc)
    return None


def _scenario_of(ctx: Context) -> str:
    """The command's scenario when it names one this check can load, else `wall`."""
    for dest in ("scenario", "scenarios"):
        value = ctx.first(dest)
        if value and check_scenario(value, ctx) is None and (value in _scenario_names() or Path(value).is_file()):
            return value
    return "wall"


def check_set(value: str, ctx: Context) -> str | None:
    try:
        overrides = parse_set([value])
    except CLIError as exc:
        return str(exc)
    if ctx.command[0] == "robustness":  # CONTROLLER.key=value, CONTROLLER one of --controllers
        from sandbox.robustness import KINDS  # noqa: F401  (the command's own module)

        name = next(iter(overrides)).removeprefix("controller.").partition(".")[0]
        flown = _names(ctx.first("controllers", "comp-safe-nmpc") or "")
        return None if name in flown else f"--set {value}: '{name}' is not one of --controllers ({', '.join(flown)})"
    if ctx.command[0] == "reproduce" and any(k.startswith("controller.") for k in overrides):
        return f"--set {value}: recon reproduce takes no controller keys"
    return _load(_scenario_of(ctx), overrides)


def check_grid(value: str, ctx: Context) -> str | None:
    from sandbox.sweep import SPECIAL_KEYS, parse_grid

    try:
        axis = parse_grid(value)
    except ValueError as exc:
        return str(exc)
    if axis.key == "controller":
        return next((p for p in (_one_controller(str(v), True) for v in axis.values) if p), None)
    if axis.key in SPECIAL_KEYS:
        return None
    return next((p for p in (_load(_scenario_of(ctx), {axis.key: v}) for v in axis.values) if p), None)


def check_random(value: str, ctx: Context) -> str | None:
    from sandbox.sweep import parse_random

    try:
        axis = parse_random(value)
    except ValueError as exc:
        return str(exc)
    return _load(_scenario_of(ctx), {axis.key: axis.low})


def check_controller_set(value: str, ctx: Context) -> str | None:
    try:
        parse_set([value])
    except CLIError as exc:
        return str(exc)
    return None


def _close(name: str, known) -> str:
    match = difflib.get_close_matches(name, list(known), n=1)
    return f" (did you mean '{match[0]}'?)" if match else ""


#: What a value names, by the option's dest: the check that it exists. A value-taking option of
#: the parser is here or in FREE_VALUES (test_every_option_is_checked_or_free says which).
NAME_CHECKS: dict[str, Callable[[str, Context], str | None]] = {
    "scenario": check_scenario,
    "scenarios": check_scenario,
    "base": check_scenario,
    "controller": check_controller,
    "controllers": check_controllers,
    "solver": check_solver,
    "configs": check_configs,
    "kinds": check_robustness_kinds,
    "levels": check_levels,
    "kind": check_world_kind,
    "lesson": check_lesson,
    "exercise": check_exercise,
    "metric": check_metric,
    "peer": check_peer,
    "set": check_set,
    "grid": check_grid,
    "random": check_random,
    "controller_set": check_controller_set,
}
#: Values that name no registry entry: paths, addresses, identifiers of the user's own
FREE_VALUES = {
    "out",
    "record",
    "run_dir",
    "dir",
    "source",
    "submissions",
    "student_id",
    "run_as",
    "csv",
    "gradescope",
    "states",
    "cache_dir",
    "record_states",
    "json",
    "against",
    "scheduler",
}


# --- checking one command against the parser -------------------------------------------------


def _subparsers(parser: argparse.ArgumentParser) -> argparse._SubParsersAction | None:
    return next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)


def _takes_value(action: argparse.Action) -> bool:
    return action.nargs != 0


def _check_value(action: argparse.Action, value: str, problems: list[str], label: str) -> None:
    """The option's own type and choices on one concrete value; each alternative of a|b."""
    for alt in value.split("|") if "|" in value and action.choices else [value]:
        if is_placeholder(alt):
            continue
        converted: object = alt
        if callable(action.type):
            try:
                converted = action.type(alt)
            except (argparse.ArgumentTypeError, ValueError, TypeError) as exc:
                problems.append(f"{label} {alt}: {exc}")
                continue
        if action.choices is not None and converted not in action.choices:
            problems.append(f"{label} {alt}: not one of {', '.join(map(str, action.choices))}")


def check_command(cmd: DocCommand, parser: argparse.ArgumentParser) -> list[str]:
    """What is wrong with a documented command, as messages (empty: nothing)."""
    if cmd.tokens[:1] == ("<unparsable>",):
        return [f"the shell cannot split it: {cmd.tokens[1]}"]
    parser_root = parser
    synopsis = is_synopsis(cmd.tokens)
    tokens = unbracket(cmd.tokens) if synopsis else list(cmd.tokens)
    problems: list[str] = []
    words: list[str] = []
    pairs: list[tuple[argparse.Action, str]] = []
    positionals: list[str] = []
    flags: list[str] = []
    i = 0
    while i < len(tokens):
        token = tokens[i]
        i += 1
        if token.startswith("-") and len(token) > 1 and not re.match(r"^-\d", token):
            name, eq, inline_value = token.partition("=")
            action = parser._option_string_actions.get(name)
            if action is None:
                known = sorted(s for s in parser._option_string_actions if s.startswith("--"))
                problems.append(
                    f"recon {' '.join(words)}: no option {name}{_close(name, known)} (options: {', '.join(known)})"
                )
                if not eq and i < len(tokens) and not tokens[i].startswith("-"):
                    i += 1  # its value, probably
                continue
            flags.append(name)
            if isinstance(action, argparse._HelpAction) or action.dest == "version":
                return problems
            if not _takes_value(action):
                if eq:
                    problems.append(f"{name} takes no value, got '{inline_value}'")
                continue
            if eq:
                value = inline_value
            elif i < len(tokens):
                value = tokens[i]
                i += 1
            else:
                if not synopsis and not cmd.inline:
                    problems.append(f"{name} needs a value")
                continue
            pairs.append((action, value))
            continue
        sub = _subparsers(parser)
        if sub is not None and not positionals:
            if is_placeholder(token):
                return problems  # `recon COMMAND ...`: nothing more to check
            if token not in sub.choices:
                problems.append(
                    f"no sub-command 'recon {' '.join([*words, token])}'{_close(token, sub.choices)} "
                    f"(known: {', '.join(sub.choices)})"
                )
                return problems
            parser = sub.choices[token]
            words.append(token)
            continue
        positionals.append(token)
    if not words and not cmd.inline and _subparsers(parser) is not None and not flags:
        problems.append("no sub-command")
    # positionals, in order, to the parser's positional actions (a nargs '+' takes the rest)
    slots = [a for a in parser._actions if not a.option_strings and not isinstance(a, argparse._SubParsersAction)]
    rest = list(positionals)
    for action in slots:
        if not rest:
            break
        taken = rest if action.nargs in ("+", "*", argparse.REMAINDER) else rest[:1]
        pairs += [(action, v) for v in taken]
        rest = rest[len(taken) :]
    if rest and not any(is_placeholder(v) for v in rest):
        problems.append(f"recon {' '.join(words)}: unexpected argument(s) {' '.join(rest)}")
    label = {a: (a.option_strings[-1] if a.option_strings else a.dest) for a, _ in pairs}
    for action, value in pairs:
        _check_value(action, value, problems, label[action])
    ctx = Context(tuple(words) or ("",))
    for action, value in pairs:
        ctx.values.setdefault(action.dest, []).append(value)
    ctx.values["_flags"] = flags
    for action, value in pairs:
        check = NAME_CHECKS.get(action.dest)
        if check is None or is_placeholder(value):
            continue
        for alt in value.split("|") if "|" in value else [value]:
            problem = check(alt, ctx)
            if problem:
                problems.append(f"{label[action]} {alt}: {problem}")
    if not problems and not synopsis and not any(is_placeholder(t) for t in tokens):
        refusal = _argparse_refusal(parser_root, list(cmd.tokens))
        fragment = ("the following arguments are required", "expected one argument", "needs a command")
        if refusal and not (cmd.inline and any(f in refusal for f in fragment)):
            problems.append(f"argparse refuses it: {refusal}")
    return problems


def _argparse_refusal(parser: argparse.ArgumentParser, tokens: list[str]) -> str | None:
    """argparse's message for these tokens, or None when it takes them."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            parser.parse_args(tokens)
    except SystemExit as exc:
        return None if exc.code == 0 else err.getvalue().strip() or f"exit {exc.code}"
    return None


# --- the tests -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def parser() -> argparse.ArgumentParser:
    return build_parser()


@pytest.fixture(scope="module")
def commands() -> list[DocCommand]:
    return all_commands()


def test_the_pages_show_many_commands(commands):
    """The finder finds: a pattern that broke would make every other test here pass vacuously."""
    pages = {c.page for c in commands}
    assert len(commands) >= 150, len(commands)
    assert {ROOT / "README.md", ROOT / "docs" / "sweeps.md", ROOT / "docs" / "instructors.md"} <= pages
    assert sum(c.inline for c in commands) >= 50 and sum(not c.inline for c in commands) >= 50
    assert sum(c.expected_error is not None for c in commands) >= 4
    subcommands = {c.tokens[0] for c in commands if c.tokens}
    assert {"run", "compare", "sweep", "grade", "bench", "worlds", "robustness", "reproduce"} <= subcommands


def test_every_documented_command_parses(commands, parser):
    """Each command the docs show would be taken by `recon` as it is now."""
    broken = [
        f"{c.where()}\n    -> " + "\n    -> ".join(problems)
        for c in commands
        if c.expected_error is None
        for problems in [check_command(c, parser)]
        if problems
    ]
    assert not broken, f"{len(broken)} documented command(s) drifted from the parser:\n" + "\n".join(broken)


class _Flew(Exception):
    pass


def _no_flight(*args, **kwargs):
    raise _Flew("the command got as far as flying")


def _elided_match(actual: str, expected: str) -> bool:
    """Whether `actual` begins as `expected` does, where each "..." in `expected` stands for text
    left out (a machine's path, the rest of a long message): the pieces between them appear in
    order, the first at the start."""
    pieces = [p.strip() for p in expected.split("...")]
    if not actual.startswith(pieces[0]):
        return False
    at = len(pieces[0])
    for piece in pieces[1:]:
        found = actual.find(piece, at)
        if found < 0:
            return False
        at = found + len(piece)
    return True


def test_every_documented_refusal_is_refused_with_its_message(commands, tmp_path, monkeypatch, capsys):
    """`$ recon ...` followed by `recon: error: MESSAGE`: exit 2 and that message, nothing flown."""
    import sandbox.loop

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sandbox.loop, "run", _no_flight)
    wrong = []
    for cmd in (c for c in commands if c.expected_error is not None):
        capsys.readouterr()
        try:
            status = main(list(cmd.tokens))
        except _Flew:
            wrong.append(f"{cmd.where()}\n    -> it was not refused: it flew")
            continue
        first = (capsys.readouterr().err.strip().splitlines() or [""])[0]
        expected = cmd.expected_error.rstrip()
        if status != EXIT_USER_ERROR or not _elided_match(first.removeprefix("recon: error: "), expected):
            wrong.append(f"{cmd.where()}\n    -> exit {status}: {first}\n    the docs say: recon: error: {expected}")
    assert not wrong, "documented refusals that changed:\n" + "\n".join(wrong)


def test_every_option_is_checked_or_free(parser):
    """Each value-taking option of every sub-command either has choices or a numeric type, or its
    names are checked (NAME_CHECKS), or it takes free text (FREE_VALUES): a new option that
    names something gets a check, and the tables name only dests that exist."""
    dests: set[str] = set()
    unclassified = []

    def walk(p: argparse.ArgumentParser, path: list[str]) -> None:
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, child in action.choices.items():
                    walk(child, [*path, name])
                continue
            if isinstance(action, argparse._HelpAction) or not _takes_value(action):
                continue
            dests.add(action.dest)
            typed = action.choices is not None or callable(action.type)
            if not typed and action.dest not in NAME_CHECKS and action.dest not in FREE_VALUES:
                unclassified.append(f"recon {' '.join(path)} {action.option_strings or action.dest}")

    walk(parser, [])
    assert not unclassified, f"options with neither a check nor a FREE_VALUES entry: {unclassified}"
    stale = sorted((set(NAME_CHECKS) | FREE_VALUES) - dests - {"scenarios"})
    assert not stale, f"NAME_CHECKS / FREE_VALUES entries no option has: {stale}"


# --- the checker itself: it must catch what it exists to catch --------------------------------


def _doc(text: str, inline: bool = False) -> DocCommand:
    return DocCommand(ROOT / "README.md", 1, text, tuple(shlex.split(text)[1:]), inline)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("recon run wall --durations 20", "no option --durations (did you mean '--duration'?)"),
        ("recon run wall --duration -1", "--duration -1: must be positive"),
        ("recon run wall --duration soon", "--duration soon: needs a positive finite number"),
        ("recon runn wall", "no sub-command 'recon runn' (did you mean 'run'?)"),
        ("recon worlds generate --kind corridors", "not one of"),
        ("recon worlds make --kind corridor", "no sub-command 'recon worlds make'"),
        ("recon run walls", "no scenario 'walls' (did you mean 'wall'?)"),
        ("recon run wall --controller safe-nmcp", "unknown controller 'safe-nmcp'"),
        ("recon run wall --solver rti-hpipm-fast", "no solver 'rti-hpipm-fast'"),
        ("recon bench --configs ipopt,rti-hpipm-drect", "no bench configuration rti-hpipm-drect"),
        ("recon robustness wall --kinds wind,gust", "no disturbance kind gust"),
        ("recon grade 03_linear_mpc.py --exercise tracking_costs", "no exercise 'tracking_costs' in 03_linear_mpc"),
        ("recon grade alice.py --lesson 03_linear", "no lesson '03_linear'"),
        ("recon sweep wall --metric coverage_tme", "coverage_tme"),
        ("recon run wall --set heat.rate_factr=0.1", "rate_factr"),
        ("recon run wall --set controller.nmpc.cost_to_goo=1", "cost_to_goo"),
        ("recon sweep wall --grid heat.rate_factr=0.1,0.2", "rate_factr"),
        ("recon run wall --force=yes", "--force takes no value"),
        ("recon run wall extra", "unexpected argument(s) extra"),
        ("recon compare wall --controllers tsp,greedy --heat-law calibrated|papers", "--heat-law papers"),
        ("recon run", "argparse refuses it"),
    ],
)
def test_the_checker_catches_a_drifted_command(parser, text, needle):
    problems = check_command(_doc(text), parser)
    assert any(needle in p for p in problems), problems


@pytest.mark.parametrize(
    "text",
    [
        "recon run wall --controller baseline --duration 60 --out runs/wall",
        "recon compare SCENARIO... [--controllers nmpc,tsp] [--random-layouts N --seed S] [--duration S (120)]",
        "recon run SCENARIO --controller NAME",
        "recon --debug COMMAND ...",
        "recon sweep wall --grid mpc.q_xi=0.5,1,2 --grid heat.rate_factor=0.02,0.1 --jobs 2",
        "recon run distributed --controller my_controller.py:Hover --duration 20",
        "recon grade 03_linear_mpc.py --exercise tracking_cost --verbose",
    ],
)
def test_the_checker_takes_a_good_command(parser, text):
    assert check_command(_doc(text), parser) == []


def test_an_inline_fragment_may_leave_out_required_arguments(parser):
    assert check_command(_doc("recon compare --jobs 2", inline=True), parser) == []
    assert check_command(_doc("recon compare --jobs 2"), parser) != []  # a block's line is whole


def test_renaming_an_option_fails_the_documented_commands(commands):
    """The test this file exists for: with `--duration` of `recon run` renamed, documented
    commands fail (the rename is made on a parser of this test's own)."""
    renamed = build_parser()
    run = _subparsers(renamed).choices["run"]  # type: ignore[union-attr]
    action = run._option_string_actions.pop("--duration")
    action.option_strings = ["--length"]
    run._option_string_actions["--length"] = action
    flagged = [c for c in commands if c.tokens[:1] == ("run",) and "--duration" in c.tokens]
    assert flagged, "no documented `recon run ... --duration` to test the rename with"
    assert all(any("no option --duration" in p for p in check_command(c, renamed)) for c in flagged)


def test_extraction_reads_blocks_spans_prompts_and_refusals(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(
        "Run `recon run wall --duration 5` or `recon compare\n--jobs 2`.\n\n"
        "```bash\n$ recon sweep wall --grid heat.rate_factor=0.1,,0.2\n"
        "recon: error: --grid heat.rate_factor: an empty value ...\n"
        "recon worlds generate --kind corridor --seed 1 --out runs/w && recon run runs/w/corridor-001.toml\n"
        "RECON_DEBUG=1 .venv/bin/recon run wall \\\n  --duration 3   # a comment\n"
        "recon compare: runner: serial: 3 cases\n```\n\n"
        "    python -m sandbox list\n",
        encoding="utf-8",
    )
    found = [(c.line, c.tokens, c.inline, c.expected_error) for c in extract(page)]
    assert found == [
        (
            5,
            ("sweep", "wall", "--grid", "heat.rate_factor=0.1,,0.2"),
            False,
            "--grid heat.rate_factor: an empty value ...",
        ),
        (7, ("worlds", "generate", "--kind", "corridor", "--seed", "1", "--out", "runs/w"), False, None),
        (7, ("run", "runs/w/corridor-001.toml"), False, None),
        (8, ("run", "wall", "--duration", "3"), False, None),
        (13, ("list",), False, None),
        (1, ("run", "wall", "--duration", "5"), True, None),
        (1, ("compare", "--jobs", "2"), True, None),
    ]


# --- the Python examples' imports ------------------------------------------------------------

PY_FENCE_LANGS = {"python", "py", "pycon", "python3"}


def python_blocks(page: Path) -> Iterator[tuple[int, str]]:
    """(first line, source) of every fenced Python block of a page; `>>> ` prompts removed."""
    lines = page.read_text(encoding="utf-8").splitlines()
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if m and m.group(2).lower() in PY_FENCE_LANGS:
            indent = len(lines[i]) - len(lines[i].lstrip())
            body, start = [], i + 2
            i += 1
            while i < len(lines) and not FENCE.match(lines[i]):
                body.append(re.sub(r"^(>>>|\.\.\.) ?", "", lines[i][indent:]))
                i += 1
            yield start, "\n".join(body)
        elif m:  # another language's block: skip to its end
            i += 1
            while i < len(lines) and not FENCE.match(lines[i]):
                i += 1
        i += 1


IMPORT_LINE = re.compile(r"^\s*from\s+(sandbox[\w.]*)\s+import\s+\(?([\w\s,]+?)\)?\s*(?:#.*)?$", re.MULTILINE)


def sandbox_imports(source: str) -> list[tuple[str, list[str]]]:
    """(module, names) of every `from sandbox... import ...` and `import sandbox...` in a block;
    read with ast when the block parses, line by line when it is a fragment."""
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return [
            (m.group(1), [n.split(" as ")[0].strip() for n in m.group(2).split(",") if n.strip()])
            for m in IMPORT_LINE.finditer(source)
        ]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "sandbox":
            out.append((node.module or "", [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            out += [(a.name, []) for a in node.names if a.name.split(".")[0] == "sandbox"]
    return out


def test_every_documented_import_imports():
    checked, missing = 0, []
    for page in doc_pages():
        for line, source in python_blocks(page):
            for module, names in sandbox_imports(source):
                where = f"{page.relative_to(ROOT)}:{line}: from {module} import {', '.join(names) or '*'}"
                try:
                    mod = importlib.import_module(module)
                except ImportError as exc:
                    missing.append(f"{where} -> {exc}")
                    continue
                for name in names:
                    checked += 1
                    if name != "*" and not hasattr(mod, name):
                        try:
                            importlib.import_module(f"{module}.{name}")
                        except ImportError:
                            missing.append(f"{where} -> {module} has no {name}")
    assert checked >= 5, f"only {checked} imported names found in the docs' Python blocks: did the finder break?"
    assert not missing, "documented imports that fail:\n" + "\n".join(missing)


def test_the_import_finder_reads_fragments():
    assert sandbox_imports("from sandbox.scenario import load_scenario, Scenario\nx = ...\n  bad indent") == [
        ("sandbox.scenario", ["load_scenario", "Scenario"])
    ]
    assert sandbox_imports("import sandbox.model.heat as h\nfrom numpy import pi") == [("sandbox.model.heat", [])]


#: an inline code span naming a module or an object by its dotted path (`sandbox.loop.run`,
#: `sandbox.metrics.patrol_metrics(run)`)
DOTTED = re.compile(r"`(sandbox(?:\.\w+)+)(?:\([^`]*\))?`")


def resolve(dotted: str) -> str | None:
    """None when `dotted` names a module or an attribute of one; else what is missing."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for i, name in enumerate(parts[cut:], cut):
            if not hasattr(obj, name):
                return f"{'.'.join(parts[:i])} has no {name}"
            obj = getattr(obj, name)
        return None
    return f"no module {parts[0]}"


def test_every_dotted_name_in_the_prose_exists():
    names = {
        (page.relative_to(ROOT), m.group(1))
        for page in doc_pages()
        for m in DOTTED.finditer(page.read_text(encoding="utf-8"))
    }
    assert len(names) >= 20, f"only {len(names)} dotted sandbox names found: did the pattern break?"
    missing = sorted(f"{page}: `{name}`: {problem}" for page, name in names if (problem := resolve(name)))
    assert not missing, "names the docs give that the package does not have:\n" + "\n".join(missing)


def test_resolve_says_what_is_missing():
    assert resolve("sandbox.loop.run") is None and resolve("sandbox.metrics") is None
    assert resolve("sandbox.loop.runn") == "sandbox.loop has no runn"
    assert resolve("sandbox.nowhere.x") == "sandbox has no nowhere"


MAKE_LINE = re.compile(r"^\s*(?:\$\s+)?make ([a-z][\w-]*)")
MAKE_SPAN = re.compile(r"`make ([a-z][\w-]*)[^`]*`")


def make_targets_named(page: Path) -> set[str]:
    """The targets of the `make X` lines of code blocks (fenced or indented) and inline spans."""
    named, fence = set(), False
    for line in page.read_text(encoding="utf-8").splitlines():
        if FENCE.match(line):
            fence = not fence
            continue
        if fence or line.startswith(("    ", "\t")):
            named |= set(MAKE_LINE.findall(line))
        else:
            named |= set(MAKE_SPAN.findall(line))
    return named


def test_every_make_target_the_docs_name_exists():
    makefile = (ROOT / "Makefile").read_text(encoding="utf-8")
    targets = set(re.findall(r"^([\w.-]+):", makefile, flags=re.MULTILINE))
    named = {(page.relative_to(ROOT), t) for page in doc_pages() for t in make_targets_named(page)}
    assert {"demo", "test", "docs", "notebooks"} <= {t for _, t in named}, (
        "the finder missed the README's make commands"
    )
    missing = sorted(f"{page}: make {t}" for page, t in named if t not in targets)
    assert not missing, f"make targets the Makefile does not have ({', '.join(sorted(targets))}):\n" + "\n".join(
        missing
    )


# --- the lesson tables -----------------------------------------------------------------------

LESSON_ROW = re.compile(r"^\|.*?`(?:lessons/)?(\d\d_\w+)\.py`.*\|\s*((?:`\w+` \(\d+\)(?:, )?)+)\s*\|\s*$", re.MULTILINE)


@pytest.mark.parametrize("page", ["lessons/README.md", "docs/lessons.md"])
def test_the_lesson_tables_list_every_lesson_with_its_graded_exercises(page):
    """A table row per lesson, its exercises and points those of the grader (a lesson added,
    or an exercise renamed or re-weighted, shows here)."""
    graded = {lesson: [(e.name, e.points) for e in exercises_for(lesson)] for lesson in GRADER_MODULES}
    rows = {
        m.group(1): [(name, int(points)) for name, points in re.findall(r"`(\w+)` \((\d+)\)", m.group(2))]
        for m in LESSON_ROW.finditer((ROOT / page).read_text(encoding="utf-8"))
    }
    assert rows == graded


PYTHON_FILE = re.compile(r"(?:^|[\s`$])(?:\.venv/bin/)?python3? ([\w./-]+\.py)\b")


def test_every_python_file_the_docs_run_exists():
    """`python docs/examples/x.py`, `.venv/bin/python lessons/NN_name.py`: a file of the
    repository (a path outside it, like /tmp/..., is the reader's own)."""
    named = {
        (page.relative_to(ROOT), m.group(1))
        for page in doc_pages()
        for m in PYTHON_FILE.finditer(page.read_text(encoding="utf-8"))
        if not m.group(1).startswith("/")
    }
    assert len(named) >= 5, f"only {len(named)} `python FILE.py` found: did the pattern break?"
    missing = sorted(f"{page}: python {path}" for page, path in named if not (ROOT / path).is_file())
    assert not missing, "the docs run files the repository does not have:\n" + "\n".join(missing)


@pytest.mark.parametrize(
    ("actual", "expected", "ok"),
    [
        ("unknown scenario 'x'; choose one of: a, b", "unknown scenario 'x'", True),
        ("unknown scenario 'x'; choose one of: a, b", "unknown scenario 'x'; ...", True),
        ("/tmp/u/worlds/c.toml: drone.mass_kg = 1e-308 kg cannot", "...: drone.mass_kg = 1e-308 kg cannot", True),
        ("/tmp/u/worlds/c.toml: drone.mass_kg = 2 kg", "...: drone.mass_kg = 1e-308 kg", False),
        ("a b c", "a ... c", True),
        ("a b c", "c ... a", False),
    ],
)
def test_an_elided_refusal_matches_its_pieces_in_order(actual, expected, ok):
    assert _elided_match(actual, expected) is ok
