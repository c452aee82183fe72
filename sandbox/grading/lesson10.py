"""Grader of lesson 10 (a constant wind, and integral action): steady_tilt_rad, integral_update.

References: the tilt from the force balance computed another way (the angle between the thrust
T = m g e3 - c w and e3, arccos(T_z / |T|)) on seeded winds, masses and drag coefficients, plus
hand cases (no wind, a vertical wind, a wind strong enough to tilt past 45 deg); the clamped
integral np.clip(I + e dt, -I_max, I_max) per axis on seeded inputs, with a scalar and a per-axis
limit, an integral at its clamp that must unwind at once, and a sign check.
"""

from __future__ import annotations

import numpy as np

from sandbox.grading.grader import Exercise
from sandbox.grading.probes import check, close


def _tilt(wind, c, m, g):
    thrust = np.array([0.0, 0.0, m * g]) - c * np.asarray(wind, dtype=float)
    return float(np.arccos(np.clip(thrust[2] / np.linalg.norm(thrust), -1.0, 1.0)))


def grade_steady_tilt_rad(ctx):
    rng = ctx.rng(10)
    for j in range(5):
        wind = rng.uniform(-4.0, 4.0, 3) * np.array([1.0, 1.0, 0.3])
        c, m = rng.uniform(0.05, 0.8), rng.uniform(0.5, 3.0)
        yield close(
            f"seeded wind {j}: w = {np.round(wind, 2)} m/s, c = {c:.2f} N s/m, m = {m:.2f} kg",
            ctx.call(wind, c, m, 9.81),
            _tilt(wind, c, m, 9.81),
            atol=1e-10,
        )
    yield close("no wind: level", ctx.call([0.0, 0.0, 0.0], 0.3, 1.282, 9.81), 0.0, atol=1e-12)
    yield close("a purely vertical wind: level", ctx.call([0.0, 0.0, 2.0], 0.3, 1.282, 9.81), 0.0, atol=1e-12)
    yield close(
        "a wind that needs more than 45 deg (c |w| > m g)",
        ctx.call([30.0, 0.0, 0.0], 0.5, 1.0, 9.81),
        _tilt([30.0, 0.0, 0.0], 0.5, 1.0, 9.81),
        atol=1e-10,
    )
    yield close(
        "an updraft lightens the drone: the same side wind needs more tilt",
        ctx.call([2.0, 0.0, 3.0], 0.3, 1.282, 9.81),
        _tilt([2.0, 0.0, 3.0], 0.3, 1.282, 9.81),
        atol=1e-10,
    )


def _integral(i, e, dt, limit):
    limit = np.asarray(limit, dtype=float)
    return np.clip(np.asarray(i, float) + np.asarray(e, float) * dt, -limit, limit)


def grade_integral_update(ctx):
    rng = ctx.rng(1010)
    for j in range(4):
        i, e = rng.uniform(-1.0, 1.0, 3), rng.uniform(-0.5, 0.5, 3)
        yield close(
            f"seeded step {j}, scalar limit 2 m s", ctx.call(i, e, 0.05, 2.0), _integral(i, e, 0.05, 2.0), atol=1e-12
        )
    i, e, limit = np.array([0.9, -0.2, 0.0]), np.array([3.0, -3.0, 0.1]), np.array([1.0, 0.25, 0.5])
    yield close("per-axis limits (3,) clamp each axis", ctx.call(i, e, 0.1, limit), _integral(i, e, 0.1, limit))
    at_clamp = np.array([2.0, -2.0, 2.0])
    back = np.array([-1.0, 1.0, 0.5])
    yield close(
        "at the clamp, an error of the other sign unwinds at once",
        ctx.call(at_clamp, back, 0.05, 2.0),
        _integral(at_clamp, back, 0.05, 2.0),
        atol=1e-12,
    )
    got = np.asarray(ctx.call(np.zeros(3), np.array([0.1, -0.2, 0.0]), 0.05, 2.0), dtype=float)
    yield check(
        "the integral follows the error's sign (error = target - position)",
        got.shape == (3,) and got[0] > 0 > got[1] and got[2] == 0.0,
        f"got {got}",
    )
    i = np.zeros(3)
    for _ in range(200):
        i = np.asarray(ctx.call(i, np.array([1.0, -1.0, 0.2]), 0.05, 1.5), dtype=float)
    yield close("200 steps of a constant error saturate at the limit", i, [1.5, -1.5, 1.5], atol=1e-12)


EXERCISES = (
    Exercise(
        "steady_tilt_rad",
        grade_steady_tilt_rad,
        points=1,
        hint="the drag at rest is c w; the thrust is m g e3 minus it; its angle from vertical uses both the "
        "horizontal norm and the vertical part",
    ),
    Exercise(
        "integral_update",
        grade_integral_update,
        points=2,
        hint="add error * dt, then clip each axis to [-limit, limit] (the clip comes after the sum)",
    ),
)
