"""Validation of option values, shared by every settings object (one wording everywhere).

A settings field that takes one of a fixed set of strings is checked when the settings object
is built, not when the value is first used, and the error lists the allowed values and the
closest one (python-control's and acados' habit: refuse a bad value at once).

`settings_class` makes a settings dataclass refuse, when it is built, an unknown field (naming
it, the closest known one and all of them) and a value whose type does not match the field's
annotation (naming the field and what it takes), before the class's own `__post_init__` checks
the ranges. `check_keywords` does the same for a controller's plain keyword arguments (the
baselines'), from its constructor's signature. Both raise SettingError, a ValueError that is
also a TypeError (Python's own type for an unexpected keyword argument), so code catching
either keeps working.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import inspect
import math
import numbers
import os
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from typing import Any, Literal, TypeVar, Union, get_args, get_origin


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
    if table is not None and not isinstance(table, Mapping):
        raise SettingError(f"{what}s must be given as a table (key = value), got {table!r}")
    table = dict(table or {})
    known = set(known)
    unknown = sorted(set(table) - known)
    if unknown:
        raise ValueError(
            f"unknown {what} '{unknown[0]}'{did_you_mean(unknown[0], known)}; known: {', '.join(sorted(known))}"
        )
    return table


class SettingError(ValueError, TypeError):
    """A setting the object does not have, or a value of the wrong type: the message names the
    field and what it takes (a ValueError, and a TypeError as Python's own message was)."""


def describe(annotation: Any) -> str:
    """What a field annotated `annotation` takes, in words: "a number", "'a' or 'b'", ..."""
    origin, args = get_origin(annotation), get_args(annotation)
    if annotation is Any or annotation is inspect.Parameter.empty:
        return "anything"
    if annotation is type(None) or annotation is None:
        return "None"
    if origin is Literal:
        return " or ".join(repr(a) for a in args)
    if origin in (Union, types.UnionType):
        return " or ".join(describe(a) for a in args)
    if annotation is bool:
        return "true or false"
    if annotation is int:
        return "an integer"
    if annotation is float:
        return "a finite number"
    if annotation is str:
        return "a string"
    if origin is tuple or annotation is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_plural(args[0])}"
        if args:
            return f"a list of {len(args)} {_plural(args[0]) if len(set(args)) == 1 else 'values'}"
        return "a list"
    if origin in (dict, Mapping) or annotation is dict:
        return "a table (dict)"
    if isinstance(annotation, type):
        return f"{'an' if annotation.__name__[:1] in 'AEIOU' else 'a'} {annotation.__name__}"
    return str(annotation)


def _plural(annotation: Any) -> str:
    word = {int: "integers", float: "finite numbers", str: "strings", bool: "booleans"}.get(annotation)
    return word or describe(annotation)


def _matches(value: Any, annotation: Any, allow_inf: bool) -> bool:
    """True when `value` is of the type `annotation` names (unknown annotations match anything)."""
    origin, args = get_origin(annotation), get_args(annotation)
    if annotation is Any or annotation is inspect.Parameter.empty or isinstance(annotation, (str, TypeVar)):
        return True
    if annotation is type(None) or annotation is None:
        return value is None
    if origin is Literal:
        return any(value == o and type(value) is type(o) for o in args)
    if origin in (Union, types.UnionType):
        return any(_matches(value, a, allow_inf) for a in args)
    if annotation is bool:
        return isinstance(value, (bool, _np_bool()))
    if isinstance(value, (bool, _np_bool())):
        return False  # True is an int to Python, never a number to a setting
    if annotation is int:
        return isinstance(value, numbers.Integral)
    if annotation is float:
        return isinstance(value, numbers.Real) and (allow_inf or math.isfinite(value)) and not math.isnan(value)
    if annotation is str:
        return isinstance(value, str)
    if origin is tuple or annotation is tuple:
        if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Iterable):
            return False
        items = list(value)
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_matches(v, args[0], allow_inf) for v in items)
        if args:
            return len(items) == len(args) and all(_matches(v, a, allow_inf) for v, a in zip(items, args, strict=True))
        return True
    if origin in (dict, Mapping) or annotation is dict:
        return isinstance(value, Mapping)
    if origin is not None:  # Callable[...], list[...], ...: not checked here
        return True
    if isinstance(annotation, type):
        return isinstance(value, annotation) or (annotation is os.PathLike and isinstance(value, str))
    return True


@functools.cache
def _np_bool() -> type:
    import numpy as np

    return np.bool_


def check_value(value: Any, annotation: Any, what: str, allow_inf: bool = False) -> Any:
    """Return `value` when it has the type `annotation` names; else SettingError naming `what` and
    what it takes. A number must be finite (`allow_inf`: +-inf too, never NaN); a Literal's value
    must be one of its values (with the closest one suggested); an unknown annotation takes anything."""
    if _matches(value, annotation, allow_inf):
        return value
    if get_origin(annotation) is Literal or annotation is bool:  # check_choice's wording
        try:
            check_choice(value, (True, False) if annotation is bool else annotation, what)
        except ValueError as exc:
            raise SettingError(str(exc)) from None
    choices = [o for a in get_args(annotation) if get_origin(a) is Literal for o in get_args(a)]
    hint = did_you_mean(value, [o for o in choices if isinstance(o, str)]) if isinstance(value, str) else ""
    raise SettingError(f"{what} must be {describe(annotation)}, got {value!r}{hint}")


def _hints(owner: Any) -> dict[str, Any]:
    """The resolved annotations of a class or function; when one name is importable only for type
    checkers, the others one by one (a field that cannot be resolved is not checked)."""
    try:
        return typing.get_type_hints(owner)
    except (NameError, AttributeError, TypeError, SyntaxError):  # a type-checking-only import: the others
        pass
    import sys

    module = sys.modules.get(getattr(owner, "__module__", ""), None)
    namespace = dict(vars(module)) if module else {}
    out = {}
    for klass in reversed(inspect.getmro(owner)) if isinstance(owner, type) else (owner,):
        for name, annotation in getattr(klass, "__annotations__", {}).items():
            try:
                out[name] = eval(annotation, namespace) if isinstance(annotation, str) else annotation
            except (NameError, AttributeError, TypeError, SyntaxError):  # that field stays unchecked
                out.pop(name, None)
    return out


def check_fields(cls: type, given: Mapping[str, Any], what: str | None = None) -> None:
    """Refuse, for the dataclass `cls`, an unknown key of `given` and a value of the wrong type.

    Raises SettingError: ``unknown NMPCSettings field 'cost_to_goo' (did you mean
    'cost_to_go'?); known: ...``, or ``NMPCSettings.max_iter must be an integer, got 'many'``.
    """
    what = what or cls.__name__
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(given) - set(fields))
    if unknown:
        raise SettingError(
            f"unknown {what} field '{unknown[0]}'{did_you_mean(unknown[0], fields)}; known: {', '.join(fields)}"
        )
    hints = _class_hints(cls)
    for name, value in given.items():
        default = fields[name].default
        allow_inf = isinstance(default, float) and math.isinf(default)
        check_value(value, hints.get(name, Any), f"{what}.{name}", allow_inf)


@functools.cache
def _class_hints(cls: type) -> dict[str, Any]:
    return _hints(cls)


C = TypeVar("C", bound=type)


def settings_class(cls: C) -> C:
    """Class decorator (put it above ``@dataclass``): the class refuses an unknown field and a
    value of the wrong type when it is built (`check_fields`), in its constructor, in
    `dataclasses.replace` and in a from_dict alike; its `__post_init__` then checks the ranges."""
    init = cls.__init__  # type: ignore[misc]
    names = [f.name for f in dataclasses.fields(cls) if f.init]

    @functools.wraps(init)
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        given = dict(zip(names, args, strict=False))
        given.update(kwargs)
        unknown = sorted(set(given) - set(names))
        if unknown:
            check_fields(cls, {unknown[0]: given[unknown[0]]})
        try:
            # the class's own checks first: their messages name the range as well as the type
            init(self, *args, **kwargs)
        except SettingError:
            raise
        except (TypeError, AttributeError) as exc:  # "'<' not supported between 'str' and 'int'": which field
            check_fields(cls, given)
            raise SettingError(f"{cls.__name__}: {exc}") from exc
        check_fields(cls, given)  # what the class's own checks let through

    cls.__init__ = __init__  # type: ignore[misc]
    cls.__settings_class__ = True  # type: ignore[attr-defined]  # tests/test_options.py finds them
    return cls


def _constructors(func: Callable[..., Any]) -> list[Callable[..., Any]]:
    """The callables a call of `func` passes keywords to: a class's own ``__init__`` and, through
    each ``**kwargs``, its base classes' (up to, not including, object's)."""
    if not isinstance(func, type):
        return [func]
    out = []
    for owner in inspect.getmro(func):
        target = owner.__dict__.get("__init__")
        if owner is object or target is None:  # object's, or inherited: look further up
            continue
        out.append(target)
        if not any(p.kind is p.VAR_KEYWORD for p in inspect.signature(target).parameters.values()):
            break
    return out


def keyword_parameters(func: Callable[..., Any]) -> tuple[dict[str, inspect.Parameter], bool]:
    """The keyword parameters a call of `func` takes by name (a class: its constructor's, and
    through ``**kwargs`` its base classes'), and whether a ``**kwargs`` still takes any other."""
    found: dict[str, inspect.Parameter] = {}
    open_ended = True
    for target in _constructors(func):
        params = inspect.signature(target).parameters.values()
        for p in params:
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "self":
                found.setdefault(p.name, p)
        open_ended = any(p.kind is p.VAR_KEYWORD for p in params)
    return found, open_ended


def check_keywords(
    func: Callable[..., Any], kwargs: Mapping[str, Any], what: str, settings: type | None = None
) -> None:
    """Refuse a keyword `func` does not take (with the closest and all of them) and a value of the
    wrong type for its annotation: SettingError, e.g. ``unknown tsp setting 'inflaton_m' (did you
    mean 'inflation_m'?); known: ...`` for `what` = "tsp" ("unknown setting ..." for "").

    `settings`: the settings dataclass a ``**changes`` of `func` feeds (NMPC(**changes) ->
    NMPCSettings): its fields are known keywords too, checked by its annotations. A ``**kwargs``
    that leads elsewhere, without `settings`, leaves the unknown-key check to the callee.
    """
    subject = f"{what} setting " if what else "setting "
    params, open_ended = keyword_parameters(func)
    fields = {f.name: f.default for f in dataclasses.fields(settings) if f.init} if settings is not None else {}
    if settings is not None or not open_ended:
        # the settings object itself (NMPC(settings=...)) is no key a table can give: not listed
        known = list(dict.fromkeys([*(p for p in params if settings is None or p != "settings"), *fields]))
        unknown = sorted(set(kwargs) - set(known) - set(params))
        if unknown:
            raise SettingError(
                f"unknown {subject}'{unknown[0]}'{did_you_mean(unknown[0], known)}; known: {', '.join(known)}"
            )
    hints = dict(_class_hints(settings)) if settings is not None else {}
    for target in reversed(_constructors(func)):
        hints.update(_hints(target))
    defaults = {**fields, **{name: p.default for name, p in params.items()}}
    for name, value in kwargs.items():
        if name in fields and name not in params:
            continue  # the settings class checks its own fields (settings_class), ranges as well
        default = defaults.get(name)
        allow_inf = isinstance(default, float) and math.isinf(default)
        check_value(value, hints.get(name, Any), f"{subject}'{name}'", allow_inf)


def check_range(value: Any, what: str, low: float | None = None, strict: bool = False, optional: bool = False) -> Any:
    """Return `value`, a finite number (None too when `optional`) at least `low` (above it when
    `strict`); else ValueError naming `what` and the range: ``TSPTour.accel_m_s2 must be a
    finite number > 0, got -1``."""
    if value is None and optional:
        return value
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
    if ok and low is not None:
        ok = value > low if strict else value >= low
    if not ok:
        bound = "" if low is None else f" {'>' if strict else '>='} {low:g}"
        raise ValueError(f"{what} must be a finite number{bound}{' or None' if optional else ''}, got {value!r}")
    return value


def check_cvxpy_solver(name: Any, what: str) -> str:
    """`name` if it is a CVXPY solver installed here (any case); else ValueError listing them."""
    import cvxpy as cp

    installed = cp.installed_solvers()
    if not isinstance(name, str) or name.upper() not in installed:
        hint = did_you_mean(name.upper(), installed) if isinstance(name, str) else ""
        raise ValueError(
            f"{what} must be a CVXPY solver installed here, one of {', '.join(installed)}, got {name!r}{hint}"
        )
    return name


def as_points(value: Any, width: int, what: str) -> Any:
    """`value` as a float array of shape (K, width), K >= 1, every entry finite: e.g. waypoints
    (K, 3) in metres. SettingError naming `what` otherwise."""
    import numpy as np

    try:
        points = np.asarray(value, dtype=float)
        ok = points.size > 0 and points.size % width == 0 and bool(np.isfinite(points).all())
    except (TypeError, ValueError):
        ok = False
    if not ok or isinstance(value, (str, bytes)):
        raise SettingError(
            f"{what} must be a list of points of {width} finite numbers each (e.g. [[1.0, 2.0, 1.5]]), got {value!r}"
        )
    return points.reshape(-1, width)


__all__ = [
    "SettingError",
    "as_points",
    "check_choice",
    "check_cvxpy_solver",
    "check_fields",
    "check_keywords",
    "check_known_keys",
    "check_range",
    "check_value",
    "describe",
    "did_you_mean",
    "keyword_parameters",
    "settings_class",
]
