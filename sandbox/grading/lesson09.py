"""Graders of lesson 9 (safety filter): cbf_rows, safe_acceleration.

References are computed here from the definitions, not from the library's safety layer (whose
row and QP code the student may not call: `forbidden`):
- cbf_rows: N a - b must equal h'' + 2 k h' + k^2 h of h = |p - q| - d_safe, obtained by finite
  differences of h along p(t) = p + v t + a t^2 / 2 on seeded states, points and accelerations
  (no formula of the lesson involved); the unit normals; shapes for one and many points;
- safe_acceleration: the QP's optimum against the closed forms that hold for it (an input that
  meets every row comes back unchanged; one active row inside the box: the projection
  a_des + max(0, b - n.a_des) n; two rows met at their intersection; a box that cannot meet a
  row: the braking corner), then seeded rows against the optimality conditions of the QP
  (feasibility, the box, and no feasible direction of descent), and a closed loop of the two
  exercises on a planar double integrator flying at 2 m/s at a wall: the clearance stays >= 0.
"""

from __future__ import annotations

import numpy as np

from sandbox.grading.grader import Exercise
from sandbox.grading.probes import check, close

#: The library's own rows and QP solve the exercises: the student may not call them.
FORBIDDEN = (
    "sandbox.control.safety.SafetyLayer.cbf_rows",
    "sandbox.control.safety.SafetyLayer._filter",
    "sandbox.control.safety.CBFQP",
)


def _fd_condition(p, v, a, pts, d_safe, k, eps=1e-4):
    """h'' + 2 k h' + k^2 h at t = 0 along p + v t + a t^2 / 2, by central differences of h."""

    def h(t):
        return np.linalg.norm(p + v * t + 0.5 * a * t * t - pts, axis=1) - d_safe

    h0 = h(0.0)
    h_dot = (h(eps) - h(-eps)) / (2 * eps)
    h_ddot = (h(eps) - 2 * h0 + h(-eps)) / (eps * eps)
    return h_ddot + 2 * k * h_dot + k * k * h0


def _pair(out):
    if not (isinstance(out, (tuple, list)) and len(out) == 2):
        return None
    N, b = (np.asarray(m, dtype=float) for m in out)
    return N, b


def grade_cbf_rows(ctx):
    rng = ctx.rng(90)
    p, v = np.array([2.0, 5.0]), np.array([0.9, 0.3])
    pts = np.array([[4.0, 5.2], [4.0, 5.9], [3.1, 6.4]])
    out = _pair(ctx.call(p, v, pts, 0.4, 3.0))
    yield check("returns a pair (N, b)", out is not None, f"returned {type(out).__name__}")
    if out is None:
        return
    N, b = out
    yield check(
        "shapes (3, 2) and (3,) for three points",
        N.shape == (3, 2) and b.shape == (3,),
        f"shapes {N.shape} and {b.shape}",
    )
    if N.shape != (3, 2) or b.shape != (3,):
        return
    want_n = (p - pts) / np.linalg.norm(p - pts, axis=1)[:, None]
    yield close("row j of N is the unit normal (p - q_j) / |p - q_j|, away from the point", N, want_n, atol=1e-9)
    for trial in range(4):
        p = rng.uniform(0.0, 10.0, 2)
        v = rng.uniform(-1.5, 1.5, 2)
        a = rng.uniform(-3.0, 3.0, 2)
        m = int(rng.integers(1, 6))
        angles = rng.uniform(0, 2 * np.pi, m)
        pts = p + rng.uniform(0.6, 3.0, (m, 1)) * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        d_safe, k = float(rng.uniform(0.3, 0.6)), float(rng.uniform(1.0, 5.0))
        got = _pair(ctx.call(p, v, pts, d_safe, k))
        if got is None or got[0].shape != (m, 2) or got[1].shape != (m,):
            yield check(f"seeded case {trial}: shapes ({m}, 2) and ({m},)", False, "wrong shapes or not a pair")
            continue
        N, b = got
        yield close(
            f"seeded case {trial} ({m} points, d_safe {d_safe:.2f} m, k {k:.2f} /s): N a - b equals "
            "h'' + 2 k h' + k^2 h by finite differences",
            N @ a - b,
            _fd_condition(p, v, a, pts, d_safe, k),
            atol=2e-4,
        )
    # at rest the rows are -k^2 h: the curvature and velocity terms vanish
    p0 = np.array([5.0, 5.0])
    pts = np.array([[6.0, 5.0], [5.0, 3.5]])
    got = _pair(ctx.call(p0, np.zeros(2), pts, 0.4, 2.0))
    if got is not None and got[1].shape == (2,):
        yield close("at rest: b = -k^2 h", got[1], -4.0 * (np.array([1.0, 1.5]) - 0.4), atol=1e-9)
    # moving along the face (v normal to n): only the curvature term and -k^2 h remain
    got = _pair(ctx.call(p0, np.array([0.0, 1.2]), np.array([[6.0, 5.0]]), 0.4, 2.0))
    if got is not None and got[1].shape == (1,):
        yield close(
            "sliding past a point at 1.2 m/s, 1 m off: b = -k^2 h - |v|^2 / |p - q|",
            got[1],
            [-4.0 * 0.6 - 1.44 / 1.0],
            atol=1e-9,
        )


def _qp_optimality(a, a_des, N, b, a_max, tol=1e-4):
    """'' if a is the QP's optimum (no slack needed: the rows meet inside the box), else why not.

    KKT of min |a - a_des|^2 s.t. N a >= b, -a_max <= a <= a_max: a is feasible, and
    a_des - a = -sum_j mu_j n_j + box multipliers with mu >= 0 on the active rows only. Checked by
    a non-negative least squares over the active constraints' normals."""
    from scipy.optimize import nnls

    if a.shape != (2,) or not np.all(np.isfinite(a)):
        return f"not a finite 2-vector: {a!r}"
    if np.any(N @ a < b - tol):
        return f"a row is violated: min(N a - b) = {np.min(N @ a - b):.3g}"
    if np.any(np.abs(a) > a_max + tol):
        return f"outside the box: |a| = {np.abs(a)} > {a_max}"
    normals = [n for n, bj in zip(N, b, strict=True) if n @ a - bj < 10 * tol]
    for i in range(2):
        e = np.zeros(2)
        e[i] = 1.0
        if a[i] > a_max - 10 * tol:
            normals.append(-e)
        if a[i] < -a_max + 10 * tol:
            normals.append(e)
    g = a - a_des  # gradient / 2 of the cost: must be a non-negative combination of the active normals
    if not normals:
        return (
            ""
            if np.linalg.norm(g) < 10 * tol
            else f"nothing active, yet a != a_des (|a - a_des| = {np.linalg.norm(g):.3g})"
        )
    _mu, residual = nnls(np.array(normals).T, g)
    return "" if residual < 1e-3 else f"not the closest safe acceleration (a descent direction is left: {residual:.3g})"


def grade_safe_acceleration(ctx):
    a_max = 7.0
    # 1. already safe: unchanged
    N = np.array([[1.0, 0.0], [0.0, 1.0]])
    b = np.array([-5.0, -5.0])
    a_des = np.array([1.0, -0.5])
    yield close("a_des meets every row: returned unchanged", ctx.call(a_des, N, b, a_max), a_des, atol=1e-5)
    # 2. one active row: the projection onto the half-plane
    n = np.array([-0.6, 0.8])
    N1, b1 = n[None, :], np.array([2.0])
    a_des = np.array([1.0, 0.0])
    want = a_des + max(0.0, 2.0 - n @ a_des) * n
    yield close(
        "one active row inside the box: the projection a_des + (b - n.a_des) n",
        ctx.call(a_des, N1, b1, a_max),
        want,
        atol=1e-4,
    )
    # 3. two active rows: their intersection
    N2, b2 = np.array([[-1.0, 0.0], [0.0, -1.0]]), np.array([-0.5, -0.2])
    yield close(
        "two walls ahead (rows -a_x >= -0.5, -a_y >= -0.2), asked (3, 3): the corner (0.5, 0.2)",
        ctx.call(np.array([3.0, 3.0]), N2, b2, a_max),
        [0.5, 0.2],
        atol=1e-4,
    )
    # 4. the box cannot meet the row: brake at a_max (the slack takes the rest)
    yield close(
        "a row asking a_x <= -9 with a_max = 7: brakes at the box, a = (-7, 0)",
        ctx.call(np.array([1.0, 0.0]), np.array([[-1.0, 0.0]]), np.array([9.0]), a_max),
        [-a_max, 0.0],
        atol=1e-3,
    )
    # 5. the box bounds a_des too
    yield close(
        "nothing active but the box: a_des = (9, -8) comes back as (7, -7)",
        ctx.call(np.array([9.0, -8.0]), N, b - 45.0, a_max),
        [7.0, -7.0],
        atol=1e-4,
    )
    # 6. seeded rows: the optimality conditions
    rng = ctx.rng(91)
    for trial in range(5):
        m = int(rng.integers(1, 7))
        angles = rng.uniform(0, 2 * np.pi, m)
        N = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        a_feas = rng.uniform(-2.0, 2.0, 2)  # the rows are built to hold at a_feas: feasible, no slack
        b = N @ a_feas - rng.uniform(0.0, 1.5, m)
        a_des = rng.uniform(-5.0, 5.0, 2)
        got = np.asarray(ctx.call(a_des, N, b, a_max), dtype=float).ravel()
        why = _qp_optimality(got, a_des, N, b, a_max)
        yield check(
            f"seeded rows {trial} ({m} rows): the closest acceleration meeting them within the box", not why, why
        )
    # 7. closed loop: a planar double integrator at 2 m/s towards a wall 1.5 m ahead, 50 ms steps,
    # the rows of the wall's points (the reference's), the student's QP; the clearance must hold
    wall_x = np.array([[3.5, y] for y in np.linspace(3.0, 7.0, 9)])
    k, d_safe, dt = 3.0, 0.4, 0.05

    def loop(fn):
        p, v = np.array([2.0, 5.0]), np.array([2.0, 0.0])
        gaps = []
        for _ in range(40):
            r = p - wall_x
            dist = np.linalg.norm(r, axis=1)
            nn = r / dist[:, None]
            hd = nn @ v
            rows_b = -2 * k * hd - k * k * (dist - d_safe) - (v @ v - hd**2) / dist
            a = np.asarray(fn(np.array([1.0, 0.0]), nn, rows_b, a_max), dtype=float).ravel()
            if a.shape != (2,) or not np.all(np.isfinite(a)):
                return {"gap": -1.0, "note": f"returned {a!r}"}
            p, v = p + v * dt + 0.5 * a * dt * dt, v + a * dt
            gaps.append(float(np.min(np.linalg.norm(p - wall_x, axis=1)) - d_safe))
        return {"gap": min(gaps), "note": ""}

    out = ctx.run(loop)
    yield check(
        "closed loop, 2 m/s at a wall 1.5 m ahead: the distance never drops below d_safe",
        out["gap"] >= -1e-3,
        out["note"] or f"the clearance beyond d_safe fell to {out['gap']:.3f} m",
    )


EXERCISES = (
    Exercise(
        "cbf_rows",
        grade_cbf_rows,
        points=1,
        hint="n = (p - q) / |p - q|, h = |p - q| - d_safe, h_dot = n.v; "
        "b = -2 k h_dot - k^2 h - (|v|^2 - h_dot^2) / |p - q|; N's rows are the normals",
        forbidden=FORBIDDEN,
    ),
    Exercise(
        "safe_acceleration",
        grade_safe_acceleration,
        points=1,
        hint="minimise sum_squares(a - a_des) + rho s subject to N @ a >= b - s, s >= 0 and "
        "cp.abs(a) <= a_max; solve with solver=cp.CLARABEL and return a.value",
        forbidden=FORBIDDEN,
        preload=("cvxpy",),
    ),
)
