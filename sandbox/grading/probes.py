"""Probes: one behavioural check each, with a pass flag and a reason a student can act on.

Graders return lists of probes built with these helpers; they never look at code text.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sandbox.grading.harness import Opaque  # at the top: the child hides the grading modules from imports


@dataclass(frozen=True)
class Probe:
    name: str
    passed: bool
    detail: str = ""
    hint: str = ""  # what to check when this probe fails (shown under the first failed probe)


#: Display names of the drone state iota (layout S) and the input u (layout U), in order.
STATE = ("x", "y", "z", "phi", "theta", "psi", "v_x", "v_y", "v_z", "phi_dot", "theta_dot", "psi_dot")
INPUT = ("f_z", "tau_phi", "tau_theta", "tau_psi")


def augmented_state(n_d: int = 0, n_xi: int = 0) -> tuple[str, ...]:
    """Names of zeta = [iota, d_1..d_nd, xi_1..xi_nxi] (the rays and POIs numbered from 1)."""
    return STATE + tuple(f"d_{i + 1}" for i in range(n_d)) + tuple(f"xi_{i + 1}" for i in range(n_xi))


def check(name: str, condition: bool, fail_detail: str, pass_detail: str = "", hint: str = "") -> Probe:
    return Probe(name, bool(condition), pass_detail if condition else fail_detail, hint)


def _where(idx: tuple[int, ...], labels) -> str:
    """' at v_z, k = 10' for labels (STATE, "k"); ' at index (8, 10)' without labels."""
    if not labels:
        return f" at index {tuple(int(i) for i in idx)}"
    parts = []
    for axis, i in enumerate(idx):
        spec = labels[axis] if axis < len(labels) else None
        if isinstance(spec, str):
            parts.append(f"{spec} = {int(i)}")
        elif spec is not None and int(i) < len(spec):
            parts.append(str(spec[int(i)]))
        else:
            parts.append(f"index {int(i)}")
    return " at " + ", ".join(parts)


def _kind(value) -> str:
    return value.type_name if isinstance(value, Opaque) else type(value).__name__


def close(name: str, got, want, atol: float = 1e-8, rtol: float = 1e-6, labels=None, hint: str = "") -> Probe:
    """got == want elementwise within atol + rtol |want|; the reason names the worst entry.

    labels: per axis, a sequence of entry names (e.g. `STATE`) or a string used as "k = i";
    the reason then says "at v_z, k = 10" instead of "at index (8, 10)".
    """
    try:
        got_a = np.asarray(got, dtype=float)
    except (TypeError, ValueError) as exc:
        return Probe(name, False, f"returned {_kind(got)}, not numbers ({exc})", hint)
    want_a = np.asarray(want, dtype=float)
    if got_a.shape != want_a.shape:
        transposed = " (transposed?)" if got_a.shape == want_a.shape[::-1] and got_a.ndim == 2 else ""
        return Probe(name, False, f"shape {got_a.shape}, expected {want_a.shape}{transposed}", hint)
    if not np.all(np.isfinite(got_a)) and np.all(np.isfinite(want_a)):
        bad = np.unravel_index(np.argmax(~np.isfinite(got_a)), got_a.shape) if got_a.ndim else ()
        return Probe(
            name, False, "contains NaN or inf" + (_where(tuple(map(int, bad)), labels) if got_a.ndim else ""), hint
        )
    err = np.abs(got_a - want_a)
    tol = atol + rtol * np.abs(want_a)
    if np.all(err <= tol) or got_a.size == 0:
        return Probe(name, True, f"max error {err.max() if err.size else 0.0:.2e}")
    idx = np.unravel_index(np.argmax(err - tol), err.shape)
    where = _where(tuple(map(int, idx)), labels) if got_a.ndim else ""
    n_bad = int(np.sum(err > tol))
    spread = f"; {n_bad} of {err.size} entries off" if err.size > 1 else ""
    return Probe(
        name,
        False,
        f"off by {err[idx]:.3g}{where} (got {got_a[idx]:.6g}, expected {want_a[idx]:.6g}, "
        f"tolerance {tol[idx]:.1g}){spread}",
        hint,
    )


__all__ = ["Probe", "check", "close", "STATE", "INPUT", "augmented_state"]
