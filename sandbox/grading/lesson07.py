"""Grader of lesson 7 (obstacles in the NMPC): soft_slack.

References: max(0, lower - z, z - upper) elementwise, on seeded arrays with finite and infinite
bounds, scalars and 2-D arrays (a run's distances); behaviour: the slack is zero exactly inside
the box, and the exact penalty rho * s of a one-variable soft problem solved by IPOPT.
"""

from __future__ import annotations

import numpy as np

from sandbox.grading.grader import Exercise
from sandbox.grading.probes import check, close


def _ref(z, lo, hi):
    z = np.asarray(z, float)
    return np.maximum(0.0, np.maximum(np.asarray(lo, float) - z, z - np.asarray(hi, float)))


def grade_soft_slack(ctx):
    rng = ctx.rng(7)
    z = rng.uniform(-2.0, 3.0, 12)
    lo, hi = rng.uniform(-1.0, 0.5, 12), rng.uniform(0.8, 2.0, 12)
    yield close("both bounds finite, seeded (12,)", ctx.call(z, lo, hi), _ref(z, lo, hi), atol=1e-12)
    yield close(
        "lower bound only (upper = +inf): d >= d_min", ctx.call(z, 0.4, np.inf), _ref(z, 0.4, np.inf), atol=1e-12
    )
    yield close(
        "upper bound only (lower = -inf): xi <= 1", ctx.call(z, -np.inf, 1.0), _ref(z, -np.inf, 1.0), atol=1e-12
    )
    d = rng.uniform(0.2, 3.0, (50, 4))
    yield close(
        "a run's distances (50, 4) against d_min = 0.40 m", ctx.call(d, 0.40, np.inf), _ref(d, 0.40, np.inf), atol=1e-12
    )
    inside = rng.uniform(0.1, 0.9, 20)
    got = np.asarray(ctx.call(inside, 0.0, 1.0), float)
    yield check(
        "zero everywhere inside the box",
        bool(got.shape == inside.shape and np.all(got == 0.0)),
        f"got {got[:4]}... (shape {got.shape})",
    )
    yield close("scalar below the box", ctx.call(-0.25, 0.0, 1.0), 0.25, atol=1e-12)
    yield close("scalar above the box", ctx.call(1.5, 0.0, 1.0), 0.5, atol=1e-12)
    yield close("on the bound", ctx.call(0.4, 0.4, np.inf), 0.0, atol=1e-12)
    # the exact penalty: IPOPT on min (x - 2)^2 + rho s, x - s <= 1, s >= 0; the solver's s is the smallest slack
    import casadi as ca

    x, s, rho = ca.SX.sym("x"), ca.SX.sym("s"), ca.SX.sym("rho")
    nlp = ca.nlpsol(
        "toy",
        "ipopt",
        {"x": ca.vertcat(x, s), "p": rho, "f": (x - 2) ** 2 + rho * s, "g": x - s},
        {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"},
    )
    for r in (0.5, 1.0):
        sol = np.asarray(nlp(x0=[0, 0], p=r, lbx=[-np.inf, 0], ubx=[np.inf, np.inf], ubg=1.0, lbg=-np.inf)["x"]).ravel()
        yield close(
            f"the slack of x = {sol[0]:.3f} for x <= 1 equals IPOPT's s (rho = {r:g})",
            ctx.call(sol[0], -np.inf, 1.0),
            sol[1],
            atol=1e-6,
        )


EXERCISES = (
    Exercise(
        "soft_slack",
        grade_soft_slack,
        points=1,
        hint="elementwise max(0, lower - z, z - upper): zero inside the box, the violation outside; "
        "infinite bounds must work (lower = -inf, upper = +inf)",
        preload=("casadi",),
    ),
)
