"""Grader of lesson 5 (heat SCP): heat_jacobians.

References: the library's heat law (sandbox.model.heat.heat_rates) and its central finite
differences, on seeded points of both Gaussian forms and two rate factors; behaviour: the SCP
controller with the student's Jacobians inside, one QP and a 10 s closed loop on the PyBullet
`distributed` world, against the same controller with the library's Jacobians.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sandbox.grading.grader import Exercise
from sandbox.grading.probes import INPUT, check, close


def _fd(pos, xi, pois, heat, h=1e-6):
    from sandbox.model.heat import heat_rates

    J_p = np.column_stack(
        [
            (heat_rates(pos + h * d, xi, pois, heat) - heat_rates(pos - h * d, xi, pois, heat)) / (2 * h)
            for d in np.eye(2)
        ]
    )
    J_xi = np.array(
        [
            (heat_rates(pos, xi + h * d, pois, heat) - heat_rates(pos, xi - h * d, pois, heat))[i] / (2 * h)
            for i, d in enumerate(np.eye(len(xi)))
        ]
    )
    return heat_rates(pos, xi, pois, heat), J_p, J_xi


def grade_heat_jacobians(ctx):
    from sandbox.scenario import load_scenario

    world = load_scenario("distributed")
    pois, base = world.poi_gains(), world.params.heat
    out = ctx.call(np.array([3.0, 4.0]), np.full(pois.n, 0.5), pois, base)
    yield check(
        "returns three arrays (f, J_p, J_xi)",
        isinstance(out, (tuple, list)) and len(out) == 3,
        f"returned {type(out).__name__}",
    )
    if not (isinstance(out, (tuple, list)) and len(out) == 3):
        return
    f, J_p, J_xi = (np.asarray(a, dtype=float) for a in out)
    shapes_ok = f.shape == (pois.n,) and J_p.shape == (pois.n, 2) and J_xi.shape == (pois.n,)
    yield check(
        f"shapes ({pois.n},), ({pois.n}, 2), ({pois.n},)",
        shapes_ok,
        f"shapes {f.shape}, {J_p.shape}, {J_xi.shape}" + (" (J_p transposed?)" if J_p.shape == (2, pois.n) else ""),
    )
    if not shapes_ok:
        return
    # that first call's values too (every value collected is judged: a function wrong at this
    # one point would pass otherwise)
    want = _fd(np.array([3.0, 4.0]), np.full(pois.n, 0.5), pois, base)
    where = "the first point, p = (3, 4), xi = 0.5"
    yield close(f"f = xi_dot, {where}", f, want[0], atol=1e-10, rtol=1e-8)
    yield close(f"J_p vs finite differences, {where}", J_p, want[1], atol=1e-7, rtol=1e-5)
    yield close(f"J_xi vs finite differences, {where}", J_xi, want[2], atol=1e-7, rtol=1e-5)
    rng = ctx.rng(21)
    for normalised in (True, False):
        for rate in (base.rate_factor, 0.2):
            heat = dataclasses.replace(base, gaussian_normalised=normalised, rate_factor=rate)
            label = f"{'normalised' if normalised else 'unnormalised'} (7), rate factor {rate:g}"
            for j in range(3):
                pos = rng.uniform(0, 10, 2)
                xi = rng.uniform(0, 1, pois.n)
                if j == 0:
                    xi[:2] = (0.0, 1.0)  # the ends of the heat range
                got = [np.asarray(a, dtype=float) for a in ctx.call(pos, xi, pois, heat)]
                want = _fd(pos, xi, pois, heat)
                where = f"{label}, p = ({pos[0]:.2f}, {pos[1]:.2f})"
                yield close(f"f = xi_dot, {where}", got[0], want[0], atol=1e-10, rtol=1e-8)
                yield close(f"J_p vs finite differences, {where}", got[1], want[1], atol=1e-7, rtol=1e-5)
                yield close(f"J_xi vs finite differences, {where}", got[2], want[2], atol=1e-7, rtol=1e-5)
    on_poi = [np.asarray(a, dtype=float) for a in ctx.call(pois.xy_m[0].copy(), np.full(pois.n, 0.3), pois, base)]
    yield check(
        "on top of a POI: finite, and that POI's J_p is zero (the well's bottom)",
        all(np.all(np.isfinite(a)) for a in on_poi) and np.allclose(on_poi[1][0], 0.0, atol=1e-12),
        f"J_p row of P1 on P1: {on_poi[1][0]}",
    )
    # behaviour: inside the SCP controller
    from sandbox.control.base import Observation
    from sandbox.control.scp_mpc import SCPHeatMPC
    from sandbox.loop import run, start_state

    tour = load_scenario("distributed", {"heat.gaussian_normalised": False})
    obs = Observation(0.0, start_state(tour), np.full(4, 12.0), tour.xi0())

    def one_step(fn):
        mine = SCPHeatMPC(heat_jacobians=fn)
        mine.reset(tour)
        u = mine.act(obs)
        return {"u": u, "fallback": bool(mine.info.fallback), "status": str(mine.info.status)}

    step = ctx.run(one_step)

    def reference_step():
        ref = SCPHeatMPC()
        ref.reset(tour)
        return ref.act(obs)

    u_ref = ctx.shared("lesson05 reference step", reference_step)
    yield check(
        "one SCP step from the start of `distributed` solves",
        not step["fallback"],
        f"the QP failed: status {step['status']}",
    )
    yield close(
        "one SCP step from the start: the first input equals the reference's",
        step["u"],
        u_ref,
        atol=1e-4,
        rtol=1e-4,
        labels=(INPUT,),
    )
    mine_xy = np.asarray(ctx.run(lambda fn: run(tour, SCPHeatMPC(heat_jacobians=fn), 10.0).state[:, :2]), dtype=float)
    ref_xy = ctx.reference(
        lambda: ctx.shared(
            "lesson05 reference run",  # the parent only, once
            lambda: run(tour, SCPHeatMPC(), 10.0).state[:, :2],
        )
    )
    gap = float(np.abs(mine_xy - ref_xy).max()) if mine_xy.shape == ref_xy.shape else float("inf")
    yield check(
        "10 s closed loop on PyBullet: the path follows the reference's within 5 cm",
        gap < 0.05,
        f"the paths part by {gap:.3f} m",
    )


EXERCISES = (
    Exercise(
        "heat_jacobians",
        grade_heat_jacobians,
        points=3,
        hint="differentiate (5)-(7) with the chain rule: sigma depends on xi (dsigma/dxi), l^2 on p "
        "(2 e); multiply f and both Jacobians by the rate factor; check the normalised Gaussian's "
        "1/(2 pi sigma^2) too",
        forbidden=("sandbox.control.scp_mpc.heat_jacobians",),
    ),
)
