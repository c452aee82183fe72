"""Linear MPC in CVXPY: waypoint tracking under the paper's bounds, built once, re-solved each step.

Model: equation (1) linearised at hover (x*, u* = [m g, 0, 0, 0]) and held over the control
period dt with a zero-order hold (`QuadrotorModel.discretize(..., "zoh")`), written in absolute
coordinates so that the bounds are the paper's numbers:

    x_{k+1} = Ad x_k + Bd u_k + c,        c = (I - Ad) x* - Bd u*        (gravity lives in c)

Optional distance states of equation (4), linearised at v = 0 and yaw psi0 (default 4 of
docs/deviations.md: the ray's world heading is alpha_i + psi):

    d_dot = D [vx, vy],     D_i = -[cos(alpha_i + psi0), sin(alpha_i + psi0)]

are appended to the state, z = [iota, d], and the augmented continuous system is discretised
with the same zero-order hold (so d integrates the velocity exactly as the model flies it).

The optimal control problem, with r the reference and P the terminal weight:

    min   sum_{k=0}^{N-1} ||x_k - r_k||_Q^2 + ||u_k - u*||_R^2 + ||x_N - r_N||_P^2 + rho sum_k s_k
    s.t.  x_0 = x_measured,  d_0 = d_measured                         (parameters)
          z_{k+1} = Ad z_k + Bd u_k + c                                 k = 0 .. N-1
          x_lo <= x_k <= x_hi                                            k = 1 .. N   (hard)
          u_lo <= u_k <= u_hi                                            k = 0 .. N-1 (hard)
          d_k >= d_min - s_k,  s_k >= 0                                  k = 1 .. N   (soft, L1)

Every number that changes between steps (x_0, d_0, r) is a `cp.Parameter`; the problem is
disciplined parametrised (DPP), so CVXPY compiles it to a parametric cone program once and each
re-solve only re-assigns the parameters. `LinearMPCProblem.compilations` counts CVXPY's
compilations: each time its cached parametric program (Problem._cache.param_prog) changes
identity, plus every solve of a problem that has none (not DPP). It must stay 1.
`LinearMPCProblem.builds` counts how often a `cp.Problem` was constructed.

Why the d bound is soft (default 10 of docs/deviations.md): d_1 depends on the measured
velocity only, so a reading already below d_min (the plant overshoots by a millimetre) would
make a hard bound infeasible. The exact penalty rho makes the slack zero whenever the hard
problem is feasible.

Layout (CasADi/rockit style): settings; the model; the problem builder, read top to bottom under
banners variables -> dynamics -> constraints -> cost -> problem; the controller (reset, act).
Library code: no printing.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
import scipy.linalg

from sandbox.control.base import ControllerInfo, Observation
from sandbox.model.layout import N_INPUT, N_STATE, POS, S, make_state
from sandbox.model.quadrotor import QuadrotorModel
from sandbox.options import as_points, check_choice, check_cvxpy_solver, settings_class
from sandbox.params import Params
from sandbox.scenario import Scenario

#: CVXPY statuses whose solution the controller uses.
USABLE_STATUSES = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)

#: A user-supplied dynamics block (lesson 3's exercise): (X, U, x0, Ad, Bd, c) -> constraints.
DynamicsFn = Callable[[cp.Variable, cp.Variable, cp.Parameter, np.ndarray, np.ndarray, np.ndarray], list]
#: A user-supplied cost (lesson 3's exercise): (X_iota, U, x_ref, u_ref, Q, R, P) -> expression.
CostFn = Callable[..., cp.Expression]


# ================================================================================================
# Settings
# ================================================================================================
@settings_class
@dataclass(frozen=True)
class LinearMPCSettings:
    """Choices of the linear MPC (everything else comes from the scenario's Params).

    Weights are per squared unit of the state / input (SI units). `None` takes the paper's
    Q and R of Section IV (params.mpc.q_iota, params.mpc.r_u).
    """

    steps: int = 20  # horizon N, in control periods (20 x 50 ms = 1 s)
    q_iota: tuple[float, ...] | None = None  # diag(Q); None: the paper's Q
    r_u: tuple[float, ...] | None = None  # diag(R); None: the paper's R
    terminal: str = "dare"  # "dare": P from the discrete Riccati equation; "q": P = Q
    with_distances: bool | None = None  # distance states (4) and d >= d_min; None: if the world has obstacles
    slack_weight: float = 1e4  # rho, per metre of d below d_min (exact penalty)
    slack_weight_quad: float = 1e2  # a small quadratic slack term keeps the QP strictly convex
    bound_margin: float = 0.0  # shrink every state bound by this fraction of its half-width
    solver: str = "CLARABEL"  # any CVXPY QP solver: "CLARABEL", "OSQP", ...
    solver_options: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> LinearMPCSettings:
        """Raise ValueError naming the field and what it takes; return self when all are valid."""
        if self.steps < 1:
            raise ValueError(f"LinearMPCSettings.steps must be at least 1, got {self.steps}")
        check_choice(self.terminal, ("dare", "q"), "LinearMPCSettings.terminal")
        for name in ("slack_weight", "slack_weight_quad"):
            if getattr(self, name) < 0:
                raise ValueError(f"LinearMPCSettings.{name} must be >= 0, got {getattr(self, name)}")
        check_cvxpy_solver(self.solver, "LinearMPCSettings.solver")
        if self.q_iota is not None and len(self.q_iota) != N_STATE:
            raise ValueError(f"LinearMPCSettings.q_iota needs {N_STATE} weights, got {len(self.q_iota)}")
        if self.r_u is not None and len(self.r_u) != N_INPUT:
            raise ValueError(f"LinearMPCSettings.r_u needs {N_INPUT} weights, got {len(self.r_u)}")
        if not 0.0 <= self.bound_margin < 1.0:
            raise ValueError(f"LinearMPCSettings.bound_margin must lie in [0, 1), got {self.bound_margin}")
        return self


# ================================================================================================
# The model: hover linearisation, optional distance states, zero-order hold
# ================================================================================================
def distance_matrix(angles_rad: Sequence[float], psi_rad: float = 0.0) -> np.ndarray:
    """D (N_d x 2) of equation (4): d_dot = D [vx, vy], D_i = -[cos(a_i + psi), sin(a_i + psi)]."""
    heading = np.asarray(angles_rad, dtype=float) + psi_rad
    return -np.column_stack([np.cos(heading), np.sin(heading)])


def augment_with_distances(
    A: np.ndarray, B: np.ndarray, angles_rad: Sequence[float], psi_rad: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Continuous (A_z, B_z) of z = [iota, d]: d_dot = D [vx, vy], the d columns are zero."""
    n, m = B.shape
    n_d = len(angles_rad)
    Az = np.zeros((n + n_d, n + n_d))
    Az[:n, :n] = A
    Az[n:, [S.VX, S.VY]] = distance_matrix(angles_rad, psi_rad)
    Bz = np.zeros((n + n_d, m))
    Bz[:n] = B
    return Az, Bz


@dataclass(frozen=True)
class LinearModel:
    """z_{k+1} = Ad z_k + Bd u_k + c, z = [iota (12), d (n_d)], held over dt_s."""

    Ad: np.ndarray
    Bd: np.ndarray
    c: np.ndarray
    dt_s: float
    x_hover: np.ndarray  # the linearisation point (12,)
    u_hover: np.ndarray  # u* = [m g, 0, 0, 0]
    n_d: int = 0

    @property
    def n(self) -> int:
        return self.Ad.shape[0]

    def step(self, z, u) -> np.ndarray:
        return self.Ad @ np.asarray(z, dtype=float) + self.Bd @ np.asarray(u, dtype=float) + self.c

    @classmethod
    def hover(
        cls,
        params: Params,
        dt_s: float | None = None,
        angles_rad: Sequence[float] = (),
        psi_rad: float = 0.0,
        method: str = "zoh",
        augment=None,
    ) -> LinearModel:
        """Equation (1) linearised at hover with yaw psi_rad, discretised over dt_s (default: the
        control period); rays at body angles `angles_rad` add distance states, with `augment`
        (A, B, angles_rad, psi_rad) -> (A_z, B_z) (default `augment_with_distances`)."""
        model = QuadrotorModel(params.drone)
        dt_s = params.sim.control_period_s if dt_s is None else dt_s
        x_star, u_star = model.hover_state(psi_rad=psi_rad), model.hover_input()
        A, B = model.linearize(x_star, u_star)
        n_d = len(angles_rad)
        if n_d:
            A, B = (augment or augment_with_distances)(A, B, angles_rad, psi_rad)
        Ad, Bd = QuadrotorModel.discretize(A, B, dt_s, method)
        z_star = np.concatenate([x_star, np.zeros(n_d)])
        # d has no equilibrium value: its columns of Ad are identity, so (I - Ad) z* ignores it.
        c = (np.eye(len(z_star)) - Ad) @ z_star - Bd @ u_star
        return cls(Ad, Bd, c, dt_s, x_star, u_star, n_d)


def is_dpp(problem: cp.Problem) -> bool:
    """DPP as CVXPY checks it before compiling for a QP solver (stricter than `is_dpp()` alone:
    its QP path also needs quadratic forms of parameter-affine arguments to be sum_squares)."""
    if not problem.is_dpp():
        return False
    try:
        return problem.is_dpp("dcp", quad_form_dpp="qp")  # type: ignore[call-arg]
    except TypeError:  # an older CVXPY without the QP-specific check
        return True


# ================================================================================================
# The problem, built once
# ================================================================================================
@dataclass
class MPCSolution:
    """One solve: the first input, the predicted trajectories, timing and status."""

    u0: np.ndarray  # (4,) the input to apply now
    X: np.ndarray  # (n, N+1) predicted states z_0 .. z_N
    U: np.ndarray  # (4, N) predicted inputs
    slack: np.ndarray  # (n_d, N) d slack (empty without distances)
    status: str
    solve_time_s: float  # as the solver reports it (Clarabel's own clock; not always below wall_time_s)
    wall_time_s: float  # wall clock of the whole `Problem.solve` call: what the controller waits for
    cost: float


class LinearMPCProblem:
    """The QP of the module docstring, as one `cp.Problem` with parameters x0, d0 and x_ref.

    `solve(x0, x_ref, d0)` assigns the parameters and re-solves; nothing is rebuilt.
    """

    def __init__(
        self,
        model: LinearModel,
        params: Params,
        settings: LinearMPCSettings | None = None,
        dynamics: DynamicsFn | None = None,
        cost: CostFn | None = None,
        require_dpp: bool = True,
    ):
        self.settings = s = (settings or LinearMPCSettings()).validate()
        self.model, self.params = model, params
        self.builds = 0
        self.compilations = 0
        self._param_prog_id: int | None = None
        self._dynamics = dynamics  # None: the library's own blocks (in _build)
        self._cost = cost
        self.require_dpp = require_dpp
        N, n, n_d = s.steps, model.n, model.n_d

        # ---- weights --------------------------------------------------------------------------
        q = np.asarray(s.q_iota if s.q_iota is not None else params.mpc.q_iota, dtype=float)
        r = np.asarray(s.r_u if s.r_u is not None else params.mpc.r_u, dtype=float)
        self.Q, self.R = np.diag(q), np.diag(r)
        Ad_i, Bd_i = model.Ad[:N_STATE, :N_STATE], model.Bd[:N_STATE]
        if s.terminal == "dare":
            P = scipy.linalg.solve_discrete_are(Ad_i, Bd_i, self.Q + 1e-9 * np.eye(N_STATE), self.R)
            self.P = 0.5 * (P + P.T)
        else:
            self.P = self.Q.copy()

        # ---- bounds ---------------------------------------------------------------------------
        lo, hi = params.bounds.state_lower(), params.bounds.state_upper()
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        self.x_lo, self.x_hi = mid - (1 - s.bound_margin) * half, mid + (1 - s.bound_margin) * half
        self.u_lo, self.u_hi = params.u_lower(), params.u_upper()
        self.d_min_m = params.bounds.d_min_m
        self._build(N, n, n_d)

    # ------------------------------------------------------------------------------------------
    def _build(self, N: int, n: int, n_d: int) -> None:
        m, s = N_INPUT, self.settings
        # ==== variables ========================================================================
        self.X = cp.Variable((n, N + 1), name="z")  # [iota; d] over the horizon
        self.U = cp.Variable((m, N), name="u")
        self.S = cp.Variable((n_d, N), name="slack_d", nonneg=True) if n_d else None
        # ==== parameters (assigned each step) ==================================================
        self.x0 = cp.Parameter(n, name="z0")  # measured [iota, d]
        self.x_ref = cp.Parameter((N_STATE, N + 1), name="x_ref")
        iota = self.X[:N_STATE, :]

        # ==== dynamics =========================================================================
        # Lesson 3 asks the student for this block (`dynamics=`); the library writes it step by
        # step, so the installed package does not hand out the lesson's vectorised solution.
        Ad, Bd, c = self.model.Ad, self.model.Bd, self.model.c
        if self._dynamics is not None:
            constraints = list(self._dynamics(self.X, self.U, self.x0, Ad, Bd, c))
        else:
            constraints = [self.X[:, 0] == self.x0]
            constraints += [self.X[:, k + 1] == Ad @ self.X[:, k] + Bd @ self.U[:, k] + c for k in range(N)]

        # ==== constraints ======================================================================
        constraints += [
            iota[:, 1:] >= np.outer(self.x_lo, np.ones(N)),
            iota[:, 1:] <= np.outer(self.x_hi, np.ones(N)),
            self.U >= np.outer(self.u_lo, np.ones(N)),
            self.U <= np.outer(self.u_hi, np.ones(N)),
        ]
        if self.S is not None:
            constraints.append(self.X[N_STATE:, 1:] >= self.d_min_m - self.S)

        # ==== cost =============================================================================
        # sum_k ||x_k - r_k||_Q^2 + ||u_k - u*||_R^2 + ||x_N - r_N||_P^2, each term ||M e||^2 with
        # M^T M = W: quad_form of a parameter-affine argument is not DPP on CVXPY's QP path, the
        # sum of squares of an affine expression is. Lesson 3 asks the student for this block
        # (`cost=`); here the weights multiply elementwise and P's factor is its symmetric root.
        if self._cost is not None:
            cost = self._cost(iota, self.U, self.x_ref, self.model.u_hover, self.Q, self.R, self.P)
        else:
            w, V = np.linalg.eigh(self.P)
            P_half = (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T
            q_half = np.sqrt(np.diag(self.Q))[:, None] * np.ones((1, N))
            r_half = np.sqrt(np.diag(self.R))[:, None] * np.ones((1, N))
            cost = (
                cp.sum_squares(cp.multiply(q_half, iota[:, :N] - self.x_ref[:, :N]))
                + cp.sum_squares(cp.multiply(r_half, self.U - self.model.u_hover[:, None] * np.ones((1, N))))
                + cp.sum_squares(P_half @ (iota[:, N] - self.x_ref[:, N]))
            )
        if n_d:
            cost += s.slack_weight * cp.sum(self.S) + s.slack_weight_quad * cp.sum_squares(self.S)

        # ==== problem ==========================================================================
        self.problem = cp.Problem(cp.Minimize(cost), constraints)
        self.builds += 1
        if self.require_dpp and not is_dpp(self.problem):
            raise ValueError(
                "LinearMPCProblem: the problem is not DPP for CVXPY's QP path (a block multiplies "
                "two parameters, or takes quad_form of a parameter-affine expression): CVXPY would "
                "recompile it at every solve"
            )

    # ------------------------------------------------------------------------------------------
    @property
    def steps(self) -> int:
        return self.settings.steps

    def set_reference(self, x_ref) -> None:
        """Assign the reference: one 12-state (held over the horizon) or an array (12, N+1)."""
        x_ref = np.asarray(x_ref, dtype=float)
        if x_ref.shape == (N_STATE,):
            x_ref = np.outer(x_ref, np.ones(self.steps + 1))
        if x_ref.shape != (N_STATE, self.steps + 1):
            raise ValueError(f"x_ref needs shape ({N_STATE},) or ({N_STATE}, {self.steps + 1}), got {x_ref.shape}")
        self.x_ref.value = x_ref

    def solve(self, x0, x_ref=None, d0=None, warm_start: bool = True) -> MPCSolution:
        """Assign x0 (12,), the reference and d0 (n_d,), re-solve, return the solution.

        Raises nothing on solver failure: the status says what happened (X, U are NaN then).
        """
        x0 = np.asarray(x0, dtype=float).ravel()
        if x0.size != N_STATE:
            raise ValueError(f"x0 needs {N_STATE} entries (layout S), got {x0.size}")
        if self.model.n_d:
            if d0 is None:
                raise ValueError(f"this MPC has {self.model.n_d} distance states: pass d0")
            x0 = np.concatenate([x0, np.asarray(d0, dtype=float).ravel()])
        self.x0.value = x0
        if x_ref is not None:
            self.set_reference(x_ref)
        if self.x_ref.value is None:
            raise ValueError("LinearMPCProblem.solve: no reference yet; pass x_ref")
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():  # an inaccurate solve shows in the status, not as a warning
                warnings.simplefilter("ignore", UserWarning)
                self.problem.solve(solver=self.settings.solver, warm_start=warm_start, **self.settings.solver_options)
            status = self.problem.status
        except cp.error.SolverError as exc:
            status = f"solver_error: {exc}"
        wall = time.perf_counter() - t0
        self._count_compilation()
        usable = status in USABLE_STATUSES and self.U.value is not None
        N, n = self.steps, self.model.n
        X = np.asarray(self.X.value) if usable else np.full((n, N + 1), np.nan)
        Uv = np.asarray(self.U.value) if usable else np.full((N_INPUT, N), np.nan)
        slack = np.asarray(self.S.value) if (usable and self.S is not None) else np.zeros((self.model.n_d, N))
        stats = self.problem.solver_stats
        solve_time = stats.solve_time if (stats is not None and stats.solve_time is not None) else wall
        return MPCSolution(
            u0=Uv[:, 0].copy(),
            X=X,
            U=Uv,
            slack=slack,
            status=status,
            solve_time_s=float(solve_time),
            wall_time_s=wall,
            cost=float(self.problem.value) if usable else np.nan,
        )

    def _count_compilation(self) -> None:
        """CVXPY keeps the compiled parametric program in Problem._cache; a recompile replaces it."""
        prog = getattr(getattr(self.problem, "_cache", None), "param_prog", None)
        if prog is None:  # not DPP: CVXPY substituted the parameters and compiled from scratch
            self.compilations += 1
        elif id(prog) != self._param_prog_id:
            self._param_prog_id = id(prog)
            self.compilations += 1


def bound_violation(mpc: LinearMPCProblem, sol: MPCSolution) -> dict[str, float]:
    """Largest violation (>= 0, in the bound's unit) of each bound family on a predicted trajectory:
    "state" over x_1 .. x_N, "input" over u_0 .. u_{N-1}, "d" (d_min - d_k, k >= 1, if any)."""
    iota = sol.X[:N_STATE, 1:]
    out = {
        "state": float(max(0.0, np.max(mpc.x_lo[:, None] - iota), np.max(iota - mpc.x_hi[:, None]))),
        "input": float(max(0.0, np.max(mpc.u_lo[:, None] - sol.U), np.max(sol.U - mpc.u_hi[:, None]))),
    }
    if mpc.model.n_d:
        out["d"] = float(max(0.0, np.max(mpc.d_min_m - sol.X[N_STATE:, 1:])))
    return out


# ================================================================================================
# The controller
# ================================================================================================
class LinearMPC:
    """Controller: fly waypoints in order with the linear MPC (Controller protocol).

    LinearMPC(waypoints_m=None, tolerance_m=0.15, loop=True, **settings): waypoints (K, 3) in
    metres; None flies the scenario's POIs at the start altitude, in file order. Settings are
    the fields of `LinearMPCSettings` (e.g. steps=25, with_distances=True, solver="OSQP").
    `dynamics`, `cost` and `augment` replace the library's blocks (the lessons pass the
    student's functions); `record=True` keeps every solution in `history`.
    `info.extra` holds the last solution ("solution") and the problem ("problem") for lessons
    and tests. On a failed solve it applies the previous plan's next input (or hover) and sets
    info.fallback.
    """

    name = "linear_mpc"

    def __init__(
        self,
        waypoints_m=None,
        tolerance_m: float = 0.15,
        loop: bool = True,
        settings: LinearMPCSettings | None = None,
        dynamics: DynamicsFn | None = None,
        cost: CostFn | None = None,
        augment=None,
        record: bool = False,
        **changes,
    ):
        base = settings or LinearMPCSettings()
        self.settings = LinearMPCSettings(**{**base.__dict__, **changes}).validate()
        self._waypoints_arg = None if waypoints_m is None else as_points(waypoints_m, 3, "LinearMPC.waypoints_m")
        self.tolerance_m, self.loop = tolerance_m, loop
        self._dynamics, self._cost, self._augment = dynamics, cost, augment
        self.record = record  # keep every MPCSolution in self.history (lessons, tests)
        self.info = ControllerInfo()
        self.mpc: LinearMPCProblem | None = None

    def reset(self, scenario: Scenario) -> None:
        params = scenario.params
        use_d = self.settings.with_distances
        if use_d is None:
            use_d = bool(scenario.obstacles)
        angles = params.sensors.angles_rad if use_d else ()
        model = LinearModel.hover(params, angles_rad=angles, psi_rad=scenario.start_yaw_rad, augment=self._augment)
        self.mpc = LinearMPCProblem(model, params, self.settings, self._dynamics, self._cost)
        self.waypoints = self._waypoints_arg if self._waypoints_arg is not None else scenario.poi_waypoints_m()
        if len(self.waypoints) == 0:
            raise ValueError("LinearMPC: no waypoints (the scenario has no POIs; pass waypoints_m)")
        self.yaw_rad = scenario.start_yaw_rad
        self.target = 0
        self._last: MPCSolution | None = None
        self._since_last = 0
        self.solutions = 0
        self.history: list[MPCSolution] = []
        self.info = ControllerInfo(extra={"target": 0})

    def reference(self) -> np.ndarray:
        """The 12-state reference: hover at the current waypoint with the start yaw."""
        return make_state(self.waypoints[self.target], (0.0, 0.0, self.yaw_rad))

    def act(self, obs: Observation) -> np.ndarray:
        if self.mpc is None:
            raise RuntimeError("LinearMPC.act before reset(scenario)")
        x = obs.state
        if np.linalg.norm(x[POS] - self.waypoints[self.target]) < self.tolerance_m:
            if self.target + 1 < len(self.waypoints) or self.loop:
                self.target = (self.target + 1) % len(self.waypoints)
        d0 = obs.distances_m if self.mpc.model.n_d else None
        sol = self.mpc.solve(x, self.reference(), d0)
        self.solutions += 1
        if self.record:
            self.history.append(sol)
        ok = sol.status in USABLE_STATUSES
        if ok:
            u, self._last, self._since_last = sol.u0, sol, 0
        else:
            self._since_last += 1
            k = self._since_last
            u = self._last.U[:, k] if (self._last is not None and k < self.mpc.steps) else self.mpc.model.u_hover
        u = np.clip(u, self.mpc.u_lo, self.mpc.u_hi)
        self.info = ControllerInfo(
            solve_time_s=sol.wall_time_s,
            status=sol.status,
            fallback=not ok,
            extra={
                "target": self.target,
                "cost": sol.cost,
                "solution": sol,
                "solver_reported_time_s": sol.solve_time_s,
                "max_slack_m": float(sol.slack.max()) if sol.slack.size else 0.0,
            },
        )
        return u


__all__ = [
    "bound_violation",
    "LinearMPC",
    "LinearMPCProblem",
    "LinearMPCSettings",
    "LinearModel",
    "MPCSolution",
    "augment_with_distances",
    "distance_matrix",
    "is_dpp",
    "USABLE_STATUSES",
]
