"""Grader of lesson 8 (the flying arena): l_max_auto, visit_starts.

References: sandbox.scenario.farthest_corner_m (the scenario's l_max_m = "auto") on seeded POIs
in several map sizes, corners and centres; the visit counter sandbox.metrics.visit_starts (what
visit_times counts; strict < radius, strict > re-arm, armed at the start) on seeded random-walk signals
and on hand-made edge cases (chatter at the radius, a start inside it, equality at the bounds).
"""

from __future__ import annotations

import numpy as np

from sandbox.grading.grader import Exercise
from sandbox.grading.probes import check, close
from sandbox.metrics import visit_starts  # the one visit definition: the grader checks against it


def grade_l_max_auto(ctx):
    from sandbox.scenario import farthest_corner_m

    rng = ctx.rng(8)
    for size in ((3.0, 5.0), (10.0, 10.0), (7.0, 2.0)):
        xy = rng.uniform(0.0, 1.0, (6, 2)) * np.array(size)
        want = [farthest_corner_m(tuple(p), size) for p in xy]
        yield close(
            f"seeded POIs in a {size[0]:g} x {size[1]:g} m map", ctx.call(xy, size), want, atol=1e-12, rtol=1e-12
        )
    arena_pois = np.array([[0.8, 1.0], [2.2, 2.5], [0.8, 4.0]])
    yield close(
        "the arena's POIs (4.565, 3.330, 4.565 m)",
        ctx.call(arena_pois, (3.0, 5.0)),
        [farthest_corner_m(tuple(p), (3.0, 5.0)) for p in arena_pois],
        atol=1e-12,
    )
    yield close(
        "a POI in a corner: the map's diagonal", ctx.call(np.array([[0.0, 0.0]]), (3.0, 4.0)), [5.0], atol=1e-12
    )
    yield close(
        "a POI in the centre: half the diagonal", ctx.call(np.array([[1.5, 2.0]]), (3.0, 4.0)), [2.5], atol=1e-12
    )


def _same(name, got, want):
    try:
        got_l = [float(x) for x in got]
    except TypeError:
        return check(name, False, f"returned {type(got).__name__}, not a list of times")
    ok = len(got_l) == len(want) and np.allclose(got_l, want, atol=1e-12)
    return check(
        name,
        ok,
        f"got {len(got_l)} visit(s) at {got_l[:6]}, expected {len(want)} at {want[:6]}",
        f"{len(want)} visit(s)",
    )


def grade_visit_starts(ctx):
    t = np.arange(12) * 0.5
    chatter = np.array([3.0, 1.2, 0.99, 1.01, 0.95, 1.2, 1.4, 0.9, 1.6, 0.8, 2.0, 3.0])
    yield _same(
        "chatter at the radius: one visit until the drone leaves beyond 1.5 m",
        ctx.call(t, chatter, 1.0, 1.5),
        visit_starts(t, chatter, 1.0, 1.5),
    )
    inside = np.array([0.2, 0.3, 0.5, 2.0, 0.4, 0.4, 0.4, 0.4, 0.4, 0.4, 0.4, 0.4])
    yield _same(
        "starting on the POI counts a visit at t = 0", ctx.call(t, inside, 1.0, 1.5), visit_starts(t, inside, 1.0, 1.5)
    )
    edges = np.array([1.0, 1.0, 0.5, 1.5, 1.5, 0.5, 1.50001, 0.5, 3.0, 1.0, 0.999, 3.0])
    yield _same(
        "strict inequalities: l = r is no visit, l = r_re-arm does not re-arm",
        ctx.call(t, edges, 1.0, 1.5),
        visit_starts(t, edges, 1.0, 1.5),
    )
    yield _same("never close: no visit", ctx.call(t, np.full(12, 2.0), 1.0, 1.5), [])
    rng = ctx.rng(88)
    for j in range(4):
        tt = np.arange(400) * 0.05
        d = np.abs(2.0 + np.cumsum(rng.normal(0.0, 0.12, 400)))
        radius, rearm = (1.0, 1.5) if j < 3 else (0.8, 0.8)
        yield _same(
            f"seeded random walk {j} (r = {radius:g} m, re-arm {rearm:g} m)",
            ctx.call(tt, d, radius, rearm),
            visit_starts(tt, d, radius, rearm),
        )


EXERCISES = (
    Exercise(
        "l_max_auto",
        grade_l_max_auto,
        points=1,
        hint="the farthest corner of the map: per axis the larger of p and L - p, then the hypotenuse",
        forbidden=("sandbox.scenario.farthest_corner_m",),
    ),
    Exercise(
        "visit_starts",
        grade_visit_starts,
        points=2,
        hint="a visit starts when an armed drone gets strictly closer than the radius; it re-arms only "
        "strictly beyond the re-arm distance; armed at the start",
        forbidden=("sandbox.metrics.visit_starts", "sandbox.metrics.visit_times"),
    ),
)
