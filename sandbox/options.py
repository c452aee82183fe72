"""Validation of option values, shared by every settings object (one wording everywhere).

A settings field that takes one of a fixed set of strings is checked when the settings object
is built, not when the value is first used, and the error lists the allowed values and the
closest one (python-control's and acados' habit: refuse a bad value at once).
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable
from typing import Any, get_args


def did_you_mean(word: str, options: Iterable[str]) -> str:
    """`" (did you mean 'x'?)"` for the option closest to `word`, or "" when none is close."""
    close = difflib.get_close_matches(str(word), [str(o) for o in options], n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def check_choice(value: Any, allowed: object, what: str) -> Any:
    """Return `value` if it is one of `allowed`; else raise ValueError naming them all.

    Parameters
    ----------
    value
        The value given by the user.
    allowed
        The accepted values (an iterable of strings, booleans, ...), or a ``typing.Literal`` type
        (typed ``object``: Python has no annotation for "a Literal type" until PEP 747's TypeForm).
    what
        What the value is, as the user wrote it, e.g. ``"NMPCSettings.solver"``.
    """
    options = get_args(allowed)
    if not options:
        if not isinstance(allowed, Iterable):
            raise TypeError(f"check_choice: allowed must be an iterable or a Literal type, got {allowed!r}")
        options = tuple(allowed)
    # `True in (1, ...)` would accept 1 for True: compare types as well as values
    if any(value == o and type(value) is type(o) for o in options):
        return value
    listing = ", ".join(repr(o) for o in options)
    hint = did_you_mean(value, [o for o in options if isinstance(o, str)]) if isinstance(value, str) else ""
    raise ValueError(f"{what} must be one of {listing}, got {value!r}{hint}")


def check_known_keys(table: Any, known: Iterable[str], what: str) -> dict[str, Any]:
    """A copy of the settings `table` (a dict or None) after refusing any key not in `known`.

    Raises ValueError naming the first unknown key, the closest known one and all of them:
    ``unknown safety setting 'd_saf' (did you mean 'd_safe_m'?); known: ...``, `what` being
    "safety setting" there.
    """
    table = dict(table or {})
    known = set(known)
    unknown = sorted(set(table) - known)
    if unknown:
        raise ValueError(
            f"unknown {what} '{unknown[0]}'{did_you_mean(unknown[0], known)}; known: {', '.join(sorted(known))}"
        )
    return table


__all__ = ["check_choice", "check_known_keys", "did_you_mean"]
