"""The two halves of a grader: collect the student's outputs (child), judge them (parent).

A grader is a generator `grade(ctx)` that yields `Probe`s. It never holds the student's
function: it asks `ctx` to run it. The same generator runs twice:

- in the child process (`Collect`): `ctx.call(*args)` runs the student's function on `args`
  and `ctx.run(f)` runs `f(fn)` (the student's function inside the library's harness, e.g. a
  `LinearMPCProblem(..., cost=fn)`); each result is reduced to plain data (numbers, strings,
  arrays, tuples, lists, dicts: `encode`) and sent to the parent. The probes the child computes
  are thrown away: the child is not trusted.
- in the parent (`Replay`): `ctx.call` and `ctx.run` return, in order, the plain values the
  child sent, without running anything; the probes are computed here, against references the
  parent computes itself. The student's code never runs in the parent.

Both halves see the same values (the child also gets the decoded plain copy), and every seeded
input is drawn in the generator itself, outside `ctx.run`, so both draw the same numbers: the
control flow of the generator is identical in both processes.

`ctx.shared(key, f)` memoises a reference (per process and seed) so that a batch computes it
once; `ctx.setup(key, f)` memoises the grader's inputs in the parent only (the child builds
them afresh: the student's code is handed them and may change them). `ctx.keep(f)` runs
`f(fn)` in the child and keeps the live object there (a CVXPY problem built with the student's
block); the parent gets a placeholder that only later `ctx.run` lambdas may use.
`ctx.reference(f)` runs an expensive reference in the parent only; it must come after the
generator's last `call`/`run` (the child stops collecting there).
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Largest message (characters) the parent accepts from a child; a larger one fails the exercise.
MAX_MESSAGE_CHARS = 20_000_000


@dataclass(frozen=True)
class Opaque:
    """A value that is not plain data (a CVXPY object, a class instance...): its type and repr."""

    type_name: str
    text: str = ""

    def __repr__(self) -> str:
        return f"<{self.type_name}>"


class Remote:
    """Placeholder, in the parent, for an object that lives in the child (`ctx.keep`)."""

    def __getattr__(self, name):
        raise RuntimeError("a Remote object lives in the child: use it only inside ctx.run lambdas")


class StopCollecting(Exception):
    """The child has collected everything the parent needs (raised by `ctx.reference`)."""


class StudentFailed(Exception):
    """The parent ran out of recorded values: the child ended with this error."""


# -- plain data --------------------------------------------------------------------------------
def encode(value: Any, depth: int = 0) -> Any:
    """A JSON-able tree of plain data; anything else becomes an Opaque description."""
    if depth > 20:
        return {"o": "deeply nested value", "r": ""}
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "biuf":
            return {"a": value.dtype.kind, "s": list(value.shape), "v": value.astype(float).ravel().tolist()}
        return {"o": f"ndarray of {value.dtype}", "r": _short_repr(value)}
    if isinstance(value, tuple):
        return {"t": [encode(v, depth + 1) for v in value]}
    if isinstance(value, list):
        return [encode(v, depth + 1) for v in value]
    if isinstance(value, dict) and all(isinstance(k, str) for k in value):
        return {"d": [[k, encode(v, depth + 1)] for k, v in value.items()]}
    return {"o": type(value).__name__, "r": _short_repr(value)}


def _short_repr(value) -> str:
    try:
        text = repr(value)
    except Exception:  # noqa: BLE001 - a student's object whose __repr__ fails
        text = "?"
    return text[:200]


def decode(tree: Any) -> Any:
    """The inverse of `encode`; builds only plain types (safe on untrusted input)."""
    if tree is None or isinstance(tree, (bool, int, float, str)):
        return tree
    if isinstance(tree, list):
        return [decode(v) for v in tree]
    if isinstance(tree, dict):
        if "a" in tree:
            kind = {"b": bool, "i": np.int64, "u": np.int64, "f": float}.get(tree["a"], float)
            shape = tuple(int(n) for n in tree["s"])
            values = np.asarray(tree["v"], dtype=float)
            if values.size != math.prod(shape):
                raise ValueError("array message with a wrong size")
            return values.reshape(shape).astype(kind)
        if "t" in tree:
            return tuple(decode(v) for v in tree["t"])
        if "d" in tree:
            return {str(k): decode(v) for k, v in tree["d"]}
        if "o" in tree:
            return Opaque(str(tree["o"]), str(tree.get("r", "")))
    raise ValueError(f"unexpected value in a child's message: {type(tree).__name__}")


def plain(value: Any) -> Any:
    """What the parent will see of `value`: encode, then decode."""
    return decode(json.loads(json.dumps(encode(value))))


# -- the two contexts --------------------------------------------------------------------------
_SHARED: dict = {}
_SHARED_LOCK = threading.Lock()


class _Context:
    def __init__(self, seed: int | None = None):
        self.seed = seed

    def shared(self, key: str, f: Callable[[], Any]):
        """f(), computed once per process and seed: a reference that does not depend on the
        student's code (batch grading judges many submissions against the same references)."""
        full = (key, self.seed)
        with _SHARED_LOCK:
            if full not in _SHARED:
                _SHARED[full] = f()
            return _SHARED[full]

    def setup(self, key: str, f: Callable[[], Any]):
        """f(), for the grader's own inputs (models, parameters) that the student's code is
        also handed: once per process and seed where nothing untrusted runs (the judge, a
        preparation), afresh at each call in the child, where the student's code may change
        them in place (so each exercise, and each call, starts from untouched ones)."""
        return self.shared(key, f)

    def rng(self, stream: int) -> np.random.Generator:
        """The random stream `stream` of this grading run: the published probes when no seed
        is set (seed None), the instructor's own when `--seed` is given."""
        return np.random.default_rng(stream if self.seed is None else [int(self.seed), stream])


class Prepare(_Context):
    """A context with `shared` and `rng` only: computes references ahead of any submission
    (`grader.prepare_references`); it has no student's function to run."""


class Collect(_Context):
    """Child side: run the student's function, record each result as plain data."""

    def __init__(
        self,
        fn: Callable,
        send: Callable[[Any], None],
        seed: int | None = None,
        check: Callable[[], None] | None = None,
    ):
        """check: raises when the library was tampered with (`guard.Integrity.check`); called
        around each `run` and `keep`, whose values the library computes here, in the child."""
        super().__init__(seed)
        self._fn, self._send = fn, send
        self._check = check or (lambda: None)

    def setup(self, key: str, f: Callable[[], Any]):
        return f()

    def call(self, *args, **kwargs):
        # the student's own value: nothing of the library's in it, nothing to check
        return self._collect(lambda fn: fn(*args, **kwargs))

    def run(self, f: Callable[[Callable], Any]):
        self._check()
        return self._collect(f, self._check)

    def _collect(self, f: Callable[[Callable], Any], check: Callable[[], None] | None = None):
        value = f(self._fn)  # exceptions propagate: the student's code failed
        if check is not None:
            check()
        plain_tree = encode(value)
        self._send(plain_tree)
        return decode(json.loads(json.dumps(plain_tree)))

    def keep(self, f: Callable[[Callable], Any]):
        self._check()
        obj = f(self._fn)
        self._check()
        self._send(None)
        return obj

    def reference(self, f: Callable[[], Any]):
        raise StopCollecting


class Replay(_Context):
    """Parent side: hand back the child's values in order; never runs student code."""

    def __init__(self, values: list, error: str | None, seed: int | None = None):
        super().__init__(seed)
        self._values, self._error, self._i = list(values), error, 0

    def _next(self):
        if self._i >= len(self._values):
            raise StudentFailed(self._error or "the grading process ended before this exercise finished")
        value = self._values[self._i]
        self._i += 1
        return value

    def call(self, *args, **kwargs):
        return decode(self._next())

    def run(self, f):
        return decode(self._next())

    def keep(self, f):
        self._next()
        return Remote()

    def reference(self, f):
        return f()


__all__ = [
    "Prepare",
    "Collect",
    "Replay",
    "Opaque",
    "Remote",
    "StopCollecting",
    "StudentFailed",
    "encode",
    "decode",
    "plain",
    "MAX_MESSAGE_CHARS",
]
