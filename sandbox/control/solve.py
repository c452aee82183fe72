"""What every OCP backend takes and returns: a `Guess` in, a `SolveResult` out (`Backend`).

A backend (sandbox/control/ipopt_backend.py, nmpc_solvers.RTISolver, hpipm_solver.DirectRTISolver)
is built from an `OCP` description and its own options; `solve` never raises for a failed solve:
the status says what happened. An exception escaping `solve` is a bug, which the NMPC records
with its traceback (or re-raises with NMPCSettings.debug).
"""

from __future__ import annotations

import math
import traceback as tb
import warnings
from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol

import numpy as np


class SolveStatus(str, Enum):  # noqa: UP042 - str() stays "SolveStatus.X" in messages and logs
    """How a solve ended; only SOLVED gives a plan the controller uses."""

    SOLVED = "solved"
    MAX_ITER = "max_iter"  # iteration (or time) cap reached first
    INFEASIBLE = "infeasible"  # the solver reports the problem infeasible
    NUMERICAL = "numerical"  # any other solver failure (step too small, NaN, restoration failed)
    EXCEPTION = "exception"  # an unexpected exception (a bug): see SolveResult.traceback
    INVALID_INPUT = "invalid_input"  # the measured state is not finite: nothing was solved


@dataclass
class Guess:
    """A starting point: Z (nz, N+1), U (nu, N), S (n_soft, N) and, for IPOPT, the multipliers as
    matrices that shift column by column (lam_x: (LZ, LU, LS), lam_g: (dynamics, soft rows)).
    `cold`: no previous plan (a hover guess), so an RTI backend takes more SQP steps."""

    Z: np.ndarray
    U: np.ndarray
    S: np.ndarray
    lam_x: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    lam_g: tuple[np.ndarray, np.ndarray] | None = None
    cold: bool = True


@dataclass
class SolveResult:
    """The outcome of one solve.

    Attributes
    ----------
    status : SolveStatus
    Z, U : ndarray or None
        The plan (nz, N+1) and (nu, N); for a failure, the last linearisation point or None.
    S : ndarray or None
        The slacks (n_soft, N) when the backend has the NLP's per-bound slacks (IPOPT), else None.
    lam_x, lam_g : as in Guess, or None
        The multipliers (IPOPT), for the next warm start.
    objective : float
        The scaled objective of the plan (nan when unknown).
    iterations : int
        Solver iterations (IPOPT iterations; the RTI backends' QP iterations, summed).
    linearise_s, qp_s, total_s : float
        Wall times, s: the stage linearisation, the QP solves (0 for IPOPT) and the whole solve.
    message : str
        The solver's own words (IPOPT's return status, HPIPM's status, ...).
    traceback : str or None
        The formatted traceback of an unexpected exception.
    finite_plan : (Z, U) or None
        The very arrays Z and U a backend found finite itself (the direct RTI, in its compiled
        call): while they are still this result's Z and U, `ok` checks only S. None, or another
        array put in Z or U since: `ok` checks them all.
    """

    status: SolveStatus
    Z: np.ndarray | None = None
    U: np.ndarray | None = None
    S: np.ndarray | None = None
    lam_x: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    lam_g: tuple[np.ndarray, np.ndarray] | None = None
    objective: float = float("nan")
    iterations: int = 0
    linearise_s: float = 0.0
    qp_s: float = 0.0
    total_s: float = 0.0
    message: str = ""
    traceback: str | None = None
    finite_plan: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def ok(self) -> bool:
        """SOLVED with a finite plan."""
        if self.status is not SolveStatus.SOLVED or self.Z is None or self.U is None:
            return False
        checked = self.finite_plan
        if checked is not None and checked[0] is self.Z and checked[1] is self.U:  # the backend checked them
            return self.S is None or bool(np.isfinite(self.S).all())
        return all(bool(np.isfinite(a).all()) for a in (self.Z, self.U, self.S) if a is not None)

    @classmethod
    def from_exception(cls, exc: BaseException) -> SolveResult:
        """An EXCEPTION result carrying `exc`'s type, message and traceback."""
        return cls(
            SolveStatus.EXCEPTION,
            message=f"{type(exc).__name__}: {exc}",
            traceback="".join(tb.format_exception(type(exc), exc, exc.__traceback__)),
        )


class RealTimeWarning(RuntimeWarning):
    """A configuration solves more slowly than its control period on this machine."""


@dataclass
class RealTimeMonitor:
    """Warns once (`RealTimeWarning`) when the median of a backend's first `n_check` warm solves
    exceeds `period_s`: the controller cannot run in real time on this machine (a simulation
    still runs, slower than real time). A measurement, not an estimate; `what` names the problem
    in the message (e.g. its state size and POIs).

    Attributes
    ----------
    period_s : float
        The time a solve may take, s (the OCP's shooting step: the NMPC replans every period).
    what : str
        What is being solved, for the message.
    n_check : int
        Warm solves measured before the check (cold starts take more iterations and are skipped).
    """

    period_s: float
    what: str
    n_check: int = 10
    times_s: list[float] = field(default_factory=list)
    warned: bool = False

    def record(self, seconds: float, cold: bool) -> None:
        """One solve's wall time; warns at the `n_check`-th warm one if the median is too slow."""
        if cold or self.warned or len(self.times_s) >= self.n_check or not math.isfinite(seconds):
            return
        self.times_s.append(seconds)
        if len(self.times_s) == self.n_check:
            med = sorted(self.times_s)[self.n_check // 2]
            if med > self.period_s:
                self.warned = True
                warnings.warn(
                    f"{self.what}: the median solve takes {1e3 * med:.1f} ms over {self.n_check} warm steps, "
                    f"more than the {1e3 * self.period_s:.0f} ms control period: it cannot run in real time on "
                    "this machine (fewer POIs, a shorter horizon mpc.steps, the rti-hpipm-direct solver, or with "
                    "many POIs fewer heat slots in its QP: qp_heats in the scenario's [controller.nmpc] table, "
                    "'auto' by default; docs/speed.md has the scaling)",
                    RealTimeWarning,
                    stacklevel=4,
                )


class Backend(Protocol):
    """A solver of one OCP description: `solve(zeta0, stage_params, guess) -> SolveResult`."""

    def solve(
        self, zeta0: np.ndarray, stage_params: np.ndarray, guess: Guess, rows: np.ndarray | None = None
    ) -> SolveResult:
        """Solve the OCP from the measured state.

        Parameters
        ----------
        zeta0 : ndarray (nz,)
            The measured state zeta_0 (finite).
        stage_params : ndarray (StageParamLayout.size,)
            The stage parameters q of F.
        guess : Guess
            The starting point (the shifted previous plan, or a hover guess).
        rows : ndarray (N, n_rows, 3) or None
            The half-spaces of this solve (OCPConstraints.halfspaces; None: all inactive).

        Returns
        -------
        SolveResult
            The plan and how the solve ended; a failed solve is a status, not an exception.
        """
        ...


__all__ = ["Backend", "Guess", "RealTimeMonitor", "RealTimeWarning", "SolveResult", "SolveStatus"]
