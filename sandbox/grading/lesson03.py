"""Graders of lesson 3 (linear MPC): dynamics_constraints, tracking_cost.

Each block is dropped into the library's LinearMPCProblem in place of the library's own block
(the other block stays the library's), then probed: the tracking cost's value at elementary
points (each isolating one term) and at seeded points, against the cost's definition evaluated
in NumPy here; the optimum against the reference problem's on
seeded states, the model residual of the prediction, DPP and "compiled once" over several
re-solves, and a short closed loop on the nonlinear model (RK4 of equation (1)).
"""

from __future__ import annotations

import numpy as np

from sandbox.grading.grader import Exercise
from sandbox.grading.probes import INPUT, STATE, Probe, check, close
from sandbox.model.layout import N_STATE, POS, make_state
from sandbox.params import paper

STEPS = 10


def _build_setup():
    from sandbox.control.linear_mpc import LinearModel, LinearMPCProblem, LinearMPCSettings

    params = paper()
    model = LinearModel.hover(params)  # a CasADi Jacobian and a matrix exponential: ~0.01 CPU s
    settings = LinearMPCSettings(steps=STEPS)
    return params, model, settings, LinearMPCProblem


def _setup(ctx=None):
    """The paper's parameters, the hover model, the settings, the problem class: built afresh
    (the child, the references), or once per batch in the judge (`ctx.setup`)."""
    return _build_setup() if ctx is None else ctx.setup("lesson03 setup", _build_setup)


def _probe_states(rng, n=3):
    states = []
    for _ in range(n):
        x = make_state(
            (rng.uniform(2, 8), rng.uniform(2, 8), rng.uniform(1.7, 2.5)),
            (rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(-0.2, 0.2)),
            (rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.2, 0.2)),
        )
        goal = make_state(x[POS] + rng.uniform(-1.5, 1.5, 3) * np.array([1, 1, 0.2]))
        states.append((x, goal))
    return states


def reference_solutions(ctx) -> list:
    """The reference problem's solutions at the seeded probe states (shared: once per process
    and seed; `Exercise.references` computes it in the grading server, before the forks)."""

    def solve():
        params, model, settings, Problem = _setup()
        reference = Problem(model, params, settings)
        return [reference.solve(x, goal) for x, goal in _probe_states(ctx.rng(11))]

    return ctx.shared("lesson03 reference solutions", solve)


def reference_weights(ctx) -> tuple:
    """Q, R, P of the library's problem (shared, as `reference_solutions`)."""

    def weights():
        params, model, settings, Problem = _setup()
        ref_problem = Problem(model, params, settings)
        return ref_problem.Q, ref_problem.R, ref_problem.P

    return ctx.shared("lesson03 weights", weights)


def _solution(sol) -> dict:
    """What the parent needs of an MPCSolution (plain data)."""
    return {"status": str(sol.status), "U": sol.U, "X": sol.X, "cost": float(sol.cost), "u0": sol.u0}


def _closed_loop(problem, params, model) -> dict:
    """100 steps (5 s) of the student's MPC on RK4 of equation (1), 1.1 m from the waypoint."""
    from sandbox.control.linear_mpc import USABLE_STATUSES
    from sandbox.model.quadrotor import QuadrotorModel

    quad = QuadrotorModel(params.drone)
    x = make_state((3.0, 3.0, 2.0))
    goal = make_state((4.0, 3.5, 2.2))
    for k in range(100):
        sol = problem.solve(x, goal)
        if sol.status not in USABLE_STATUSES:
            return {"status": str(sol.status), "step": k, "x": x}
        x = quad.step_rk4(x, np.clip(sol.u0, problem.u_lo, problem.u_hi), model.dt_s)
    return {"status": "optimal", "step": 100, "x": x}


def _compare_with_reference(ctx, make_student, label, hint=""):
    """Probes shared by both exercises: optimum vs reference, DPP, compiled once, closed loop."""
    from sandbox.control.linear_mpc import USABLE_STATUSES, is_dpp

    params, model, settings, Problem = _setup(ctx)
    student = ctx.keep(lambda fn: make_student(fn, Problem, model, params, settings))
    probes = _probe_states(ctx.rng(11))
    wanted = reference_solutions(ctx)
    yield check(
        "the problem is DPP",
        ctx.run(lambda fn: bool(is_dpp(student.problem))),
        "CVXPY does not accept the problem as DPP (for a QP solver): it would recompile at every solve",
        hint="a parameter (x0, x_ref) must not be multiplied by another parameter nor sit inside quad_form: "
        "write each weighted norm as cp.sum_squares(M @ e)",
    )
    for i, ((x, goal), want) in enumerate(zip(probes, wanted, strict=True)):
        got = ctx.run(lambda fn, x=x, goal=goal: _solution(student.solve(x, goal)))
        if got["status"] not in USABLE_STATUSES:
            yield Probe(
                f"seeded state {i}: solves", False, f"solver status {got['status']} (reference: {want.status})", hint
            )
            return
        yield close(
            f"seeded state {i}: optimal inputs u_0..u_N-1 match the reference",
            got["U"],
            want.U,
            atol=2e-3,
            rtol=1e-3,
            labels=(INPUT, "k"),
            hint=hint,
        )
        yield close(
            f"seeded state {i}: predicted states match the reference",
            got["X"],
            want.X,
            atol=1e-4,
            rtol=1e-4,
            labels=(STATE, "k"),
            hint=hint,
        )
        yield close(
            f"seeded state {i}: optimal cost matches the reference",
            got["cost"],
            want.cost,
            atol=1e-3,
            rtol=1e-4,
            hint=hint,
        )
    compilations = ctx.run(lambda fn: int(student.compilations))
    yield check(
        "compiled once over three solves",
        compilations == 1,
        f"CVXPY compiled the problem {compilations} times (expected 1): the parametric program "
        "was rebuilt, so the problem is not DPP for this solver",
        hint="quad_form(x - x_ref, P) with x_ref a parameter recompiles at every solve; use "
        "cp.sum_squares(L.T @ (x - x_ref)) with P = L L^T",
    )
    loop = ctx.run(lambda fn: _closed_loop(student, params, model))
    if loop["status"] not in USABLE_STATUSES:
        yield Probe(
            f"closed loop on equation (1) with your {label}",
            False,
            f"solver status {loop['status']} at step {loop['step']}",
            hint,
        )
        return
    goal = make_state((4.0, 3.5, 2.2))
    err = float(np.linalg.norm(np.asarray(loop["x"], dtype=float)[POS] - goal[POS]))
    yield check(
        "closed loop on equation (1): 5 s from 1.1 m away ends within 5 cm",
        err < 0.05,
        f"ended {err:.3f} m from the waypoint",
        hint=hint,
    )


def _dynamics_residual(fn, model, u_val, x0_val) -> dict:
    """Pin U to seeded values (nothing else in the cost): X must follow the model exactly."""
    import cvxpy as cp

    X = cp.Variable((model.n, STEPS + 1))
    U = cp.Variable((4, STEPS))
    x0 = cp.Parameter(model.n)
    cons = fn(X, U, x0, model.Ad, model.Bd, model.c)
    ok = isinstance(cons, (list, tuple)) and all(isinstance(c, cp.constraints.constraint.Constraint) for c in cons)
    out = {"ok": ok, "type": type(cons).__name__}
    if not ok:
        return out
    x0.value = x0_val
    prob = cp.Problem(cp.Minimize(cp.sum_squares(U - u_val)), list(cons))
    prob.solve(solver="CLARABEL")
    out.update(status=str(prob.status), X=X.value, U=U.value)
    return out


def grade_dynamics_constraints(ctx):
    _params, model, _settings, _Problem = _setup(ctx)
    hint = "x_0 == x0, then x_{k+1} == Ad x_k + Bd u_k + c for every k = 0..N-1 (c carries gravity)"
    rng = ctx.rng(2)
    x0_val = make_state((5.0, 5.0, 2.0), (0.05, -0.05, 0.1), (0.2, -0.1, 0.0))
    u_val = model.u_hover[:, None] + rng.normal(scale=[[0.5], [0.01], [0.01], [0.005]], size=(4, STEPS))
    out = ctx.run(lambda fn: _dynamics_residual(fn, model, u_val, x0_val))
    yield check("returns a list of CVXPY constraints", out["ok"], f"returned {out['type']}")
    if not out["ok"]:
        return
    if out["X"] is None:
        yield Probe("the model constraints are feasible for any input sequence", False, f"status {out['status']}", hint)
        return
    X, U = np.asarray(out["X"], dtype=float), np.asarray(out["U"], dtype=float)
    yield close("x_0 equals the parameter x0", X[:, 0], x0_val, atol=1e-7, labels=(STATE,), hint=hint)
    xs = [x0_val]
    for k in range(STEPS):
        xs.append(model.step(xs[-1], U[:, k]))
    yield close(
        "the predicted X follows x_{k+1} = Ad x_k + Bd u_k + c",
        X,
        np.array(xs).T,
        atol=1e-6,
        rtol=1e-6,
        labels=(STATE, "k"),
        hint=hint,
    )

    def make(fn, Problem, model, params, settings):
        return Problem(model, params, settings, dynamics=fn, require_dpp=False)

    yield from _compare_with_reference(ctx, make, "dynamics", hint)


def numeric_tracking_cost(X, U, x_ref, u_ref, Q, R, P) -> float:
    """The value of the tracking cost at numbers (the definition, summed term by term)."""
    N = U.shape[1]
    e = X - x_ref
    du = U - u_ref[:, None]
    stage = sum(float(e[:, k] @ Q @ e[:, k]) + float(du[:, k] @ R @ du[:, k]) for k in range(N))
    return stage + float(e[:, N] @ P @ e[:, N])


def _cost_values(fn, model, Q, R, P, cases) -> dict:
    """The student's expression built once on variables, evaluated at each case (X, U, x_ref)."""
    import cvxpy as cp

    X = cp.Variable((N_STATE, STEPS + 1))
    U = cp.Variable((4, STEPS))
    x_ref = cp.Parameter((N_STATE, STEPS + 1))
    expr = fn(X, U, x_ref, model.u_hover, Q, R, P)
    ok = isinstance(expr, cp.Expression) and expr.is_scalar()
    out = {
        "ok": ok,
        "type": type(expr).__name__,
        "shape": list(expr.shape) if isinstance(expr, cp.Expression) else None,
    }
    if not ok:
        return out
    out["convex"] = bool(expr.is_convex())
    values = []
    for Xv, Uv, rv in cases:
        X.value, U.value, x_ref.value = Xv, Uv, rv
        v = expr.value
        values.append(float(np.asarray(v, dtype=float).reshape(())) if v is not None else float("nan"))
    out["values"] = values
    return out


def grade_tracking_cost(ctx):
    _params, model, _settings, _Problem = _setup(ctx)
    Q, R, P = reference_weights(ctx)
    u_ref = model.u_hover
    rng = ctx.rng(4)
    N = STEPS
    hover_U = np.outer(u_ref, np.ones(N))
    zeros = np.zeros((N_STATE, N + 1))
    # the elementary cases first: each isolates one term of the cost (the report shows the first failure)
    r = make_state((rng.uniform(2, 8), rng.uniform(2, 8), 2.0))[:, None] * np.ones((1, N + 1))
    e0, eN, du = rng.normal(size=N_STATE), rng.normal(size=N_STATE), rng.normal(size=4)
    X0 = r.copy()
    X0[:, 0] += e0
    XN = zeros.copy()
    XN[:, N] = eN
    U0 = hover_U.copy()
    U0[:, 0] += du
    cases = [
        (
            "at X = x_ref, U = u_ref (the cost is 0)",
            r.copy(),
            hover_U,
            r.copy(),
            "at the reference every term must vanish: measure x from x_ref and u from u_ref (not from 0)",
        ),
        (
            "only x_0 off the reference: e^T Q e",
            X0,
            hover_U,
            r.copy(),
            "the stage term is ||x_k - r_k||_Q^2 for k = 0..N-1, weighted by diag(sqrt(q))",
        ),
        (
            "only x_N off the reference: e^T P e",
            XN,
            hover_U,
            zeros,
            "the terminal term is ||x_N - r_N||_P^2 = ||L^T e||^2 with P = L L^T (L = cholesky(P))",
        ),
        (
            "only u_0 off u_ref: du^T R du",
            zeros,
            U0,
            zeros,
            "the input term is ||u_k - u_ref||_R^2: measure u from the hover input u_ref, not from 0",
        ),
    ]
    for i in range(3):
        cases.append(
            (
                f"value at seeded X, U, x_ref ({i})",
                rng.normal(size=(N_STATE, N + 1)),
                u_ref[:, None] + rng.normal(size=(4, N)),
                rng.normal(size=(N_STATE, N + 1)),
                "",
            )
        )
    out = ctx.run(lambda fn: _cost_values(fn, model, Q, R, P, [(c[1], c[2], c[3]) for c in cases]))
    shape = f" of shape {tuple(out['shape'])}" if out.get("shape") is not None else ""
    yield check(
        "returns a scalar CVXPY expression",
        out["ok"],
        f"returned {out['type']}{shape}",
        hint="add the three sums of squares into one scalar expression",
    )
    if not out["ok"]:
        return
    yield check(
        "the expression is convex",
        out["convex"],
        "not convex (DCP): a QP needs a convex cost",
        hint="every term must be a sum of squares with a plus sign",
    )
    for (name, Xv, Uv, rv, hint), got in zip(cases, out["values"], strict=True):
        want = numeric_tracking_cost(Xv, Uv, rv, u_ref, Q, R, P)
        p = close(name, got, want, atol=1e-8, rtol=1e-9, hint=hint)
        if not p.passed and isinstance(got, float):
            p = type(p)(
                p.name, False, f"the cost is {got:.6g}, expected {want:.6g} (off by {abs(got - want):.3g})", p.hint
            )
        yield p

    def make(fn, Problem, model, params, settings):
        return Problem(model, params, settings, cost=fn, require_dpp=False)

    yield from _compare_with_reference(
        ctx, make, "cost", "check each of the cost's three terms (the elementary probes above)"
    )


EXERCISES = (
    Exercise(
        "dynamics_constraints",
        grade_dynamics_constraints,
        points=2,
        hint="x_0 == x0, then x_{k+1} == Ad x_k + Bd u_k + c for k = 0..N-1, as CVXPY constraints",
        preload=("cvxpy",),
        references=(reference_solutions,),
    ),
    Exercise(
        "tracking_cost",
        grade_tracking_cost,
        points=2,
        hint="sum_{k<N} ||x_k - r_k||_Q^2 + ||u_k - u_ref||_R^2 + ||x_N - r_N||_P^2, each as "
        "cp.sum_squares(M @ e) with M^T M = W",
        preload=("cvxpy",),
        references=(reference_weights, reference_solutions),
    ),
)
