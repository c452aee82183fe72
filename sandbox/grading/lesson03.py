"""Graders of lesson 3 (linear MPC): dynamics_constraints, tracking_cost.

Each block is dropped into the library's LinearMPCProblem in place of the reference block (the
other block stays the library's), then probed: the optimum against the reference problem's on
seeded states, the model residual of the prediction, DPP and "compiled once" over several
re-solves, and a short closed loop on the nonlinear model (RK4 of equation (1)).
"""

from __future__ import annotations

import numpy as np

from sandbox.grading.grader import Exercise
from sandbox.grading.probes import Probe, check, close
from sandbox.model.layout import N_STATE, POS, make_state
from sandbox.params import paper

STEPS = 10


def _setup():
    from sandbox.control.linear_mpc import LinearMPCProblem, LinearMPCSettings, LinearModel
    params = paper()
    model = LinearModel.hover(params)
    settings = LinearMPCSettings(steps=STEPS)
    return params, model, settings, LinearMPCProblem


def _probe_states(rng, n=3):
    states = []
    for _ in range(n):
        x = make_state((rng.uniform(2, 8), rng.uniform(2, 8), rng.uniform(1.7, 2.5)),
                       (rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(-0.2, 0.2)),
                       (rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.2, 0.2)))
        goal = make_state(x[POS] + rng.uniform(-1.5, 1.5, 3) * np.array([1, 1, 0.2]))
        states.append((x, goal))
    return states


def _compare_with_reference(make_student, label):
    """Probes shared by both exercises: optimum vs reference, DPP, compiled once, closed loop."""
    from sandbox.control.linear_mpc import USABLE_STATUSES, is_dpp
    params, model, settings, Problem = _setup()
    student = make_student(Problem, model, params, settings)
    reference = Problem(model, params, settings)
    yield check("the problem is DPP", is_dpp(student.problem),
                "CVXPY does not accept the problem as DPP (for a QP solver): it would recompile at every solve")
    rng = np.random.default_rng(11)
    for i, (x, goal) in enumerate(_probe_states(rng)):
        got, want = student.solve(x, goal), reference.solve(x, goal)
        if got.status not in USABLE_STATUSES:
            yield Probe(f"seeded state {i}: solves", False, f"solver status {got.status} (reference: {want.status})")
            return
        yield close(f"seeded state {i}: optimal inputs u_0..u_N-1 match the reference", got.U, want.U,
                    atol=2e-3, rtol=1e-3)
        yield close(f"seeded state {i}: predicted states match the reference", got.X, want.X, atol=1e-4, rtol=1e-4)
        yield close(f"seeded state {i}: optimal cost matches the reference", got.cost, want.cost, atol=1e-3, rtol=1e-4)
    yield check("compiled once over three solves", student.compilations == 1,
                f"CVXPY compiled the problem {student.compilations} times (expected 1): the parametric program "
                "was rebuilt, so the problem is not DPP for this solver")
    # a short closed loop on the nonlinear model, 1 m away
    from sandbox.model.quadrotor import QuadrotorModel
    quad = QuadrotorModel(params.drone)
    x = make_state((3.0, 3.0, 2.0))
    goal = make_state((4.0, 3.5, 2.2))
    for _ in range(100):
        sol = student.solve(x, goal)
        if sol.status not in USABLE_STATUSES:
            yield Probe(f"closed loop on equation (1) with your {label}", False, f"solver status {sol.status}")
            return
        x = quad.step_rk4(x, np.clip(sol.u0, student.u_lo, student.u_hi), model.dt_s)
    err = float(np.linalg.norm(x[POS] - goal[POS]))
    yield check(f"closed loop on equation (1): 5 s from 1.1 m away ends within 5 cm", err < 0.05,
                f"ended {err:.3f} m from the waypoint")


def grade_dynamics_constraints(fn):
    import cvxpy as cp
    params, model, settings, Problem = _setup()
    X = cp.Variable((model.n, STEPS + 1))
    U = cp.Variable((4, STEPS))
    x0 = cp.Parameter(model.n)
    cons = fn(X, U, x0, model.Ad, model.Bd, model.c)
    ok = isinstance(cons, (list, tuple)) and all(isinstance(c, cp.constraints.constraint.Constraint) for c in cons)
    yield check("returns a list of CVXPY constraints", ok, f"returned {type(cons).__name__}")
    if not ok:
        return
    # residual: minimise nothing but pin U to seeded values; X must follow the model exactly
    rng = np.random.default_rng(2)
    x0.value = make_state((5.0, 5.0, 2.0), (0.05, -0.05, 0.1), (0.2, -0.1, 0.0))
    u_val = model.u_hover[:, None] + rng.normal(scale=[[0.5], [0.01], [0.01], [0.005]], size=(4, STEPS))
    prob = cp.Problem(cp.Minimize(cp.sum_squares(U - u_val)), list(cons))
    prob.solve(solver="CLARABEL")
    if X.value is None:
        yield Probe("the model constraints are feasible for any input sequence", False, f"status {prob.status}")
        return
    yield close("x_0 equals the parameter x0", X.value[:, 0], x0.value, atol=1e-7)
    xs = [x0.value]
    for k in range(STEPS):
        xs.append(model.step(xs[-1], U.value[:, k]))
    yield close("the predicted X follows x_{k+1} = Ad x_k + Bd u_k + c", X.value, np.array(xs).T, atol=1e-6, rtol=1e-6)

    def make(Problem, model, params, settings):
        return Problem(model, params, settings, dynamics=fn, require_dpp=False)
    yield from _compare_with_reference(make, "dynamics")


def grade_tracking_cost(fn):
    import cvxpy as cp
    from sandbox.control.linear_mpc import LinearMPCProblem, tracking_cost
    params, model, settings, Problem = _setup()
    ref_problem = LinearMPCProblem(model, params, settings)
    Q, R, P = ref_problem.Q, ref_problem.R, ref_problem.P
    rng = np.random.default_rng(4)
    X = cp.Variable((N_STATE, STEPS + 1))
    U = cp.Variable((4, STEPS))
    x_ref = cp.Parameter((N_STATE, STEPS + 1))
    expr = fn(X, U, x_ref, model.u_hover, Q, R, P)
    ok = isinstance(expr, cp.Expression) and expr.is_scalar()
    yield check("returns a scalar CVXPY expression", ok, f"returned {type(expr).__name__}"
                + (f" of shape {expr.shape}" if isinstance(expr, cp.Expression) else ""))
    if not ok:
        return
    yield check("the expression is convex", expr.is_convex(), "not convex (DCP): a QP needs a convex cost")
    want_expr = tracking_cost(X, U, x_ref, model.u_hover, Q, R, P)
    for i in range(3):
        X.value = rng.normal(size=X.shape)
        U.value = model.u_hover[:, None] + rng.normal(size=U.shape)
        x_ref.value = rng.normal(size=x_ref.shape)
        yield close(f"value at seeded X, U, r ({i})", expr.value, want_expr.value, atol=1e-8, rtol=1e-9)
    # the terminal term alone (only x_N off the reference) and the input term alone
    X.value = np.zeros(X.shape)
    x_ref.value = np.zeros(x_ref.shape)
    U.value = np.outer(model.u_hover, np.ones(STEPS))
    e = rng.normal(size=N_STATE)
    X.value = np.column_stack([np.zeros((N_STATE, STEPS)), e])
    yield close("only x_N off the reference: the value is e^T P e", expr.value, e @ P @ e, atol=1e-8, rtol=1e-9)
    X.value = np.zeros(X.shape)
    du = rng.normal(size=4)
    Uv = np.outer(model.u_hover, np.ones(STEPS))
    Uv[:, 0] += du
    U.value = Uv
    yield close("only u_0 off u_ref: the value is du^T R du", expr.value, du @ R @ du, atol=1e-8, rtol=1e-9)

    def make(Problem, model, params, settings):
        return Problem(model, params, settings, cost=fn, require_dpp=False)
    yield from _compare_with_reference(make, "cost")


EXERCISES = (
    Exercise("dynamics_constraints", grade_dynamics_constraints, points=2),
    Exercise("tracking_cost", grade_tracking_cost, points=2),
)
