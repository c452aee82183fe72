"""Grader of lesson 6 (the NMPC in CasADi): rk4_step, zeta_dot.

References: the library's RK4 (sandbox.model.quadrotor.rk4) on numbers, NumPy arrays and the
quadrotor's CasADi dynamics; the library's model functions (quadrotor f of (1), distance_rates
of (4), heat_rates of (5)-(7)) at seeded states, for both Gaussian forms, two rate factors and
nonzero yaw; behaviour: one multiple-shooting interval (RK4 of the student's f_zeta) against
RK4 of the library's model stack.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sandbox.grading.grader import Exercise
from sandbox.grading.probes import STATE, augmented_state, check, close
from sandbox.model.layout import N_STATE, S


def _seeded_state(rng, n_d, n_xi):
    iota = np.zeros(N_STATE)
    iota[[S.X, S.Y, S.Z]] = rng.uniform([0.5, 0.5, 1.5], [9.5, 9.5, 2.5])
    iota[[S.PHI, S.THETA]] = rng.uniform(-0.3, 0.3, 2)
    iota[S.PSI] = rng.uniform(-1.0, 1.0)
    iota[[S.VX, S.VY, S.VZ]] = rng.uniform(-1.0, 1.0, 3)
    iota[[S.PHI_DOT, S.THETA_DOT, S.PSI_DOT]] = rng.uniform(-1.0, 1.0, 3)
    return np.concatenate([iota, rng.uniform(0.4, 5.0, n_d), rng.uniform(0.0, 1.0, n_xi)])


def grade_rk4_step(ctx):
    import casadi as ca

    from sandbox.model.quadrotor import QuadrotorModel, rk4
    from sandbox.params import paper

    def scalar(x, u):
        return -2.0 * x + u * x**2

    for x0, u0, dt in ((1.0, 0.5, 0.1), (0.3, -1.0, 0.25)):
        yield close(
            f"scalar ODE x' = -2x + u x^2, x = {x0}, u = {u0}, dt = {dt}",
            ctx.call(scalar, x0, u0, dt),
            rk4(scalar, x0, u0, dt),
            atol=1e-12,
            rtol=1e-10,
        )
    A = np.array([[0.0, 1.0], [-4.0, -0.5]])
    B = np.array([0.0, 1.0])

    def linear(x, u):
        return A @ x + B * u

    rng = ctx.rng(6)
    x = rng.normal(size=2)
    yield close(
        "linear ODE on NumPy arrays, dt = 0.3",
        ctx.call(linear, x, 0.7, 0.3),
        rk4(linear, x, 0.7, 0.3),
        atol=1e-12,
        rtol=1e-10,
    )
    # order: one step of a linear ODE against the exact solution; halving dt divides the error by ~32
    import scipy.linalg

    errs = []
    for dt in (0.2, 0.1):
        exact = scipy.linalg.expm(A * dt) @ x
        errs.append(float(np.abs(np.asarray(ctx.call(lambda z, u: A @ z, x, 0.0, dt), float) - exact).max()))
    ratio = errs[0] / max(errs[1], 1e-300)
    yield check(
        "fourth order: halving dt divides the local error by about 32",
        20.0 < ratio < 45.0,
        f"local errors {errs[0]:.2e} (dt 0.2), {errs[1]:.2e} (dt 0.1): ratio {ratio:.1f}",
    )
    # CasADi symbols: the quadrotor's dynamics (1)
    model = QuadrotorModel(paper().drone)
    points = []
    for _ in range(3):
        xj = _seeded_state(rng, 0, 0)
        uj = model.hover_input() + rng.uniform(-2.0, 2.0, 4) * np.array([1.0, 0.1, 0.1, 0.02])
        points.append((xj, uj))

    def on_symbols(fn):
        xs, us = ca.SX.sym("x", N_STATE), ca.SX.sym("u", 4)
        expr = fn(model.f_sym, xs, us, 0.05)
        if not isinstance(expr, (ca.SX, ca.MX, ca.DM)):
            return {"ok": False, "type": type(expr).__name__}
        F = ca.Function("F", [xs, us], [expr])  # type: ignore[list-item]  # an SX, MX or DM, checked above
        return {"ok": True, "type": type(expr).__name__, "values": [np.asarray(F(x, u)).ravel() for x, u in points]}

    out = ctx.run(on_symbols)
    yield check("works on CasADi symbols (returns an expression of x and u)", out["ok"], f"returned {out['type']}")
    if not out["ok"]:
        return
    ref = model.rk4_sym(0.05)
    for j, ((xj, uj), got) in enumerate(zip(points, out["values"], strict=True)):
        yield close(
            f"quadrotor (1) in CasADi, dt = 50 ms, seeded state {j}",
            got,
            np.asarray(ref(xj, uj)).ravel(),
            atol=1e-10,
            rtol=1e-9,
            labels=(STATE,),
        )


def _reference_zeta_dot(z, u, model, angles, pois, heat):
    from sandbox.model.distance import distance_rates
    from sandbox.model.heat import heat_rates

    iota, xi = z[:N_STATE], z[N_STATE + len(angles) :]
    return np.concatenate(
        [
            model.f(iota, u),
            distance_rates(iota[S.VX], iota[S.VY], iota[S.PSI], angles),
            heat_rates(iota[[S.X, S.Y]], xi, pois, heat),
        ]
    )


def grade_zeta_dot(ctx):
    import casadi as ca

    from sandbox.model.quadrotor import QuadrotorModel, rk4
    from sandbox.scenario import load_scenario

    rng = ctx.rng(66)
    for world_name in ("distributed", "wall"):
        world = load_scenario(world_name)
        model = QuadrotorModel(world.params.drone)
        pois, angles = world.poi_gains(), tuple(world.params.sensors.angles_rad)
        nz = N_STATE + len(angles) + pois.n
        base = world.params.heat
        for normalised, rate in ((False, base.rate_factor), (True, 0.2)):
            heat = dataclasses.replace(base, gaussian_normalised=normalised, rate_factor=rate)
            points = []
            for _ in range(3):
                z = _seeded_state(rng, len(angles), pois.n)
                u = model.hover_input() + rng.uniform(-1.0, 1.0, 4) * np.array([1.0, 0.1, 0.1, 0.02])
                points.append((z, u))

            def evaluate(fn, nz=nz, model=model, angles=angles, pois=pois, heat=heat, points=points):
                zs, us = ca.SX.sym("z", nz), ca.SX.sym("u", 4)
                f = ca.Function("f", [zs, us], [fn(zs, us, model.f_sym, angles, pois, heat)])
                shape = f.size_out(0)
                if shape != (nz, 1):
                    return {"shape": tuple(shape)}
                return {"shape": tuple(shape), "values": [np.asarray(f(z, u)).ravel() for z, u in points]}

            out = ctx.run(evaluate)
            shape = tuple(out["shape"])
            yield check(
                f"`{world_name}`: a column of {nz} = 12 + {len(angles)} + {pois.n}", shape == (nz, 1), f"shape {shape}"
            )
            if shape != (nz, 1):
                return
            label = f"`{world_name}`, {'normalised' if normalised else 'unnormalised'} (7), rate factor {rate:g}"
            for j, ((z, u), got) in enumerate(zip(points, out["values"], strict=True)):
                got = np.asarray(got, dtype=float)
                want = _reference_zeta_dot(z, u, model, angles, pois, heat)
                where = f"{label}, seeded state {j} (psi = {z[S.PSI]:.2f})"
                yield close(
                    f"iota_dot = f(iota, u), {where}",
                    got[:N_STATE],
                    want[:N_STATE],
                    atol=1e-10,
                    rtol=1e-9,
                    labels=(STATE,),
                )
                names = augmented_state(len(angles), pois.n)
                yield close(
                    f"d_dot of (4), {where}",
                    got[N_STATE : N_STATE + len(angles)],
                    want[N_STATE : N_STATE + len(angles)],
                    atol=1e-10,
                    rtol=1e-9,
                    labels=(names[N_STATE : N_STATE + len(angles)],),
                    hint="d_dot = -(v_x cos(alpha_i + psi) + v_y sin(alpha_i + psi)), rows after the 12 drone states",
                )
                yield close(
                    f"xi_dot of (5)-(7), {where}",
                    got[N_STATE + len(angles) :],
                    want[N_STATE + len(angles) :],
                    atol=1e-10,
                    rtol=1e-8,
                    labels=(names[N_STATE + len(angles) :],),
                    hint="xi_dot is the heat law at the position (x, y) with xi = z[12 + n_d:], stacked last",
                )
    # behaviour: one multiple-shooting interval, RK4 of the student's f_zeta against RK4 of the
    # library's model stack (the transcription of sandbox/control/nmpc.py, one RK4 step per interval)
    world = load_scenario("distributed")
    model = QuadrotorModel(world.params.drone)
    pois, angles, heat = world.poi_gains(), tuple(world.params.sensors.angles_rad), world.params.heat
    nz = N_STATE + len(angles) + pois.n
    step = world.params.mpc.dt_s
    points = [(_seeded_state(rng, len(angles), pois.n), model.hover_input()) for _ in range(2)]

    def interval(fn):
        zs, us = ca.SX.sym("z", nz), ca.SX.sym("u", 4)
        F_mine = ca.Function(
            "F_mine", [zs, us], [rk4(lambda z, u: fn(z, u, model.f_sym, angles, pois, heat), zs, us, step)]
        )
        return [np.asarray(F_mine(z, u)).ravel() for z, u in points]

    values = ctx.run(interval)
    names = augmented_state(len(angles), pois.n)
    for j, ((z, u), got) in enumerate(zip(points, values, strict=True)):
        want = rk4(lambda zz, uu: _reference_zeta_dot(zz, uu, model, angles, pois, heat), z, u, step)
        yield close(
            f"one shooting interval of {1e3 * step:.0f} ms with your f_zeta (seeded state {j})",
            got,
            want,
            atol=1e-9,
            rtol=1e-8,
            labels=(names,),
        )


EXERCISES = (
    Exercise(
        "rk4_step",
        grade_rk4_step,
        points=1,
        hint="k1 = f(x, u), k2 = f(x + dt/2 k1, u), k3 = f(x + dt/2 k2, u), k4 = f(x + dt k3, u); "
        "x + dt/6 (k1 + 2 k2 + 2 k3 + k4); only arithmetic, so it works on numbers and CasADi symbols",
        forbidden=("sandbox.model.quadrotor.rk4",),
        preload=("casadi",),
    ),
    Exercise(
        "zeta_dot",
        grade_zeta_dot,
        points=2,
        hint="stack [f(iota, u); d_dot; xi_dot] in that order: d_dot from v_x, v_y and the yaw psi (4), "
        "xi_dot from the position (x, y), not the velocity, with xi = z[12 + n_d:]",
        preload=("casadi",),
    ),
)
