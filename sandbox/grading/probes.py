"""Probes: one behavioural check each, with a pass flag and a reason a student can act on.

Graders return lists of probes built with these helpers; they never look at code text.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Probe:
    name: str
    passed: bool
    detail: str = ""


def check(name: str, condition: bool, fail_detail: str, pass_detail: str = "") -> Probe:
    return Probe(name, bool(condition), pass_detail if condition else fail_detail)


def close(name: str, got, want, atol: float = 1e-8, rtol: float = 1e-6) -> Probe:
    """got == want elementwise within atol + rtol |want|; the reason names the worst entry."""
    try:
        got_a = np.asarray(got, dtype=float)
    except (TypeError, ValueError) as exc:
        return Probe(name, False, f"returned {type(got).__name__}, not numbers ({exc})")
    want_a = np.asarray(want, dtype=float)
    if got_a.shape != want_a.shape:
        hint = " (transposed?)" if got_a.shape == want_a.shape[::-1] and got_a.ndim == 2 else ""
        return Probe(name, False, f"shape {got_a.shape}, expected {want_a.shape}{hint}")
    if not np.all(np.isfinite(got_a)) and np.all(np.isfinite(want_a)):
        return Probe(name, False, "contains NaN or inf")
    err = np.abs(got_a - want_a)
    tol = atol + rtol * np.abs(want_a)
    if np.all(err <= tol) or got_a.size == 0:
        return Probe(name, True, f"max error {err.max() if err.size else 0.0:.2e}")
    idx = np.unravel_index(np.argmax(err - tol), err.shape)
    where = f" at index {tuple(int(i) for i in idx)}" if got_a.ndim else ""
    return Probe(name, False, f"off by {err[idx]:.3g}{where} (got {got_a[idx]:.6g}, expected {want_a[idx]:.6g}, "
                              f"tolerance {tol[idx]:.1g})")


__all__ = ["Probe", "check", "close"]
