"""Graders of lesson 2 (the model): discretize_zoh, controllability_matrix.

References: QuadrotorModel.linearize / discretize (the library), scipy's expm on seeded random
systems, and a fine RK4 integration of x_dot = A x + B u with the input held (behaviour).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from sandbox.grading.grader import Exercise
from sandbox.grading.probes import INPUT, STATE, check, close
from sandbox.params import paper


def _hover_pair():
    from sandbox.model.quadrotor import QuadrotorModel

    model = QuadrotorModel(paper().drone)
    return model.linearize(model.hover_state(), model.hover_input())


def _zoh(A, B, dt):
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * dt)
    return E[:n, :n], E[:n, n:]


def _held_input_step(A, B, x, u, dt, substeps=2000):
    h = dt / substeps
    for _ in range(substeps):
        k1 = A @ x + B @ u
        k2 = A @ (x + h / 2 * k1) + B @ u
        k3 = A @ (x + h / 2 * k2) + B @ u
        k4 = A @ (x + h * k3) + B @ u
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def grade_discretize_zoh(ctx):
    from sandbox.model.quadrotor import QuadrotorModel

    A, B = _hover_pair()
    out = ctx.call(A, B, 0.05)
    yield check(
        "returns a pair (Ad, Bd)",
        isinstance(out, (tuple, list)) and len(out) == 2,
        f"returned {type(out).__name__}, expected a tuple (Ad, Bd)",
    )
    if not (isinstance(out, (tuple, list)) and len(out) == 2):
        return
    Ad, Bd = out
    ref_Ad, ref_Bd = QuadrotorModel.discretize(A, B, 0.05, "zoh")
    yield close("hover model at 50 ms: Ad equals the library's ZOH", Ad, ref_Ad, atol=1e-9, labels=(STATE, STATE))
    yield close("hover model at 50 ms: Bd equals the library's ZOH", Bd, ref_Bd, atol=1e-9, labels=(STATE, INPUT))
    rng = ctx.rng(3)
    for n, m, dt in [(3, 1, 0.01), (5, 2, 0.2), (4, 3, 1.5)]:
        An = rng.normal(size=(n, n))
        Bn = rng.normal(size=(n, m))
        x0, u = rng.normal(size=n), rng.normal(size=m)
        Adn, Bdn = ctx.call(An, Bn, dt)
        ref = _zoh(An, Bn, dt)
        yield close(f"random {n}x{n} system, {m} input(s), dt = {dt} s: Ad", Adn, ref[0], atol=1e-8, rtol=1e-7)
        yield close(f"random {n}x{n} system, {m} input(s), dt = {dt} s: Bd", Bdn, ref[1], atol=1e-8, rtol=1e-7)
        want = _held_input_step(An, Bn, x0, u, dt)
        yield close(
            f"one step equals integrating x_dot = A x + B u with u held for {dt} s",
            np.asarray(Adn) @ x0 + np.asarray(Bdn) @ u,
            want,
            atol=1e-7,
            rtol=1e-6,
        )
    # a singular A (a double integrator): no A^-1 allowed
    Ai = np.array([[0.0, 1.0], [0.0, 0.0]])
    Bi = np.array([[0.0], [1.0]])
    _Adi, Bdi = ctx.call(Ai, Bi, 0.1)
    yield close("double integrator (singular A): Bd = [dt^2/2, dt]", Bdi, [[0.005], [0.1]], atol=1e-12)


def _ctrb(Ad, Bd):
    blocks = [Bd]
    for _ in range(Ad.shape[0] - 1):
        blocks.append(Ad @ blocks[-1])
    return np.hstack(blocks)


def grade_controllability_matrix(ctx):
    rng = ctx.rng(5)
    for n, m in [(2, 1), (4, 2), (6, 1)]:
        Ad = 0.5 * rng.normal(size=(n, n))
        Bd = rng.normal(size=(n, m))
        C = ctx.call(Ad, Bd)
        yield close(
            f"random {n}x{n} system with {m} input(s): blocks [B, AB, ..., A^{n - 1}B]",
            C,
            _ctrb(Ad, Bd),
            atol=1e-10,
            rtol=1e-8,
        )
    from sandbox.model.quadrotor import QuadrotorModel

    A, B = _hover_pair()
    Ad, Bd = QuadrotorModel.discretize(A, B, 0.05, "zoh")
    C = np.asarray(ctx.call(Ad, Bd), dtype=float)
    yield check("hover model: shape (12, 48)", C.shape == (12, 48), f"shape {C.shape}")
    rank = np.linalg.matrix_rank(C) if C.ndim == 2 else -1
    yield check("hover model with four inputs: rank 12", rank == 12, f"rank {rank}")
    C3 = np.asarray(ctx.call(Ad, Bd[:, :3]), dtype=float)
    rank3 = np.linalg.matrix_rank(C3) if C3.ndim == 2 else -1
    yield check("hover model without the yaw torque: rank 10", rank3 == 10, f"rank {rank3}")
    # a pair that is not controllable: two identical decoupled modes, one input
    Cu = np.asarray(ctx.call(np.diag([0.9, 0.9]), np.array([[1.0], [1.0]])), dtype=float)
    ranku = np.linalg.matrix_rank(Cu) if Cu.ndim == 2 else -1
    yield check("two identical modes driven alike: rank 1 (not controllable)", ranku == 1, f"rank {ranku}")


EXERCISES = (
    Exercise(
        "discretize_zoh",
        grade_discretize_zoh,
        points=1,
        hint="build the block matrix [[A, B], [0, 0]], multiply it by dt before expm, and read Ad, Bd from its "
        "top rows; no inverse of A (it is singular at hover)",
        forbidden=("sandbox.model.quadrotor.QuadrotorModel.discretize",),
    ),
    Exercise(
        "controllability_matrix",
        grade_controllability_matrix,
        points=1,
        hint="n blocks side by side, [Bd, Ad Bd, ..., Ad^(n-1) Bd], each block Ad times the previous one",
    ),
)
