"""Grader of lesson 4 (obstacles): augment_with_distances.

References: the library's augment_with_distances and distance law (4) (sandbox.model.distance);
behaviour: one zero-order-hold step of the augmented model, and a closed loop on the PyBullet
`wall` world with the student's augmentation inside the linear MPC.
"""

from __future__ import annotations

import numpy as np

from sandbox.grading.grader import Exercise
from sandbox.grading.probes import INPUT, STATE, augmented_state, check, close
from sandbox.model.layout import N_STATE, S, make_state
from sandbox.params import paper

RAYS = (0.0, np.pi / 2, np.pi, 3 * np.pi / 2)


def grade_augment_with_distances(ctx):
    from sandbox.control.linear_mpc import augment_with_distances as reference
    from sandbox.model.distance import distance_rates
    from sandbox.model.quadrotor import QuadrotorModel

    params = paper()
    quad = QuadrotorModel(params.drone)
    A, B = quad.linearize(quad.hover_state(), quad.hover_input())
    out = ctx.call(A, B, RAYS, 0.0)
    yield check(
        "returns a pair (A_z, B_z)", isinstance(out, (tuple, list)) and len(out) == 2, f"returned {type(out).__name__}"
    )
    if not (isinstance(out, (tuple, list)) and len(out) == 2):
        return
    Az, Bz = (np.asarray(m, dtype=float) for m in out)
    yield check(
        "shapes (16, 16) and (16, 4) for four rays",
        Az.shape == (16, 16) and Bz.shape == (16, 4),
        f"shapes {Az.shape} and {Bz.shape}",
    )
    if Az.shape != (16, 16) or Bz.shape != (16, 4):
        return
    names = augmented_state(len(RAYS))
    yield close("the drone block of A_z is A", Az[:N_STATE, :N_STATE], A, atol=1e-12, labels=(STATE, STATE))
    yield close(
        "B_z is B with zero rows for d", Bz, np.vstack([B, np.zeros((4, 4))]), atol=1e-12, labels=(names, INPUT)
    )
    rng = ctx.rng(9)
    for psi in (0.0, 0.7, -2.0):
        for _ in range(2):
            vx, vy = rng.uniform(-1, 1, 2)
            z = np.zeros(N_STATE + 4)
            z[S.VX], z[S.VY] = vx, vy
            Az_psi = np.asarray(ctx.call(A, B, RAYS, psi)[0], dtype=float)
            want = distance_rates(vx, vy, psi, RAYS)
            yield close(
                f"d_dot at v = ({vx:.2f}, {vy:.2f}) m/s, psi = {psi} rad follows equation (4)",
                (Az_psi @ z)[N_STATE:],
                want,
                atol=1e-12,
                labels=(names[N_STATE:],),
            )
    three = (0.3, 2.0, 4.0)
    got3 = ctx.call(A, B, three, 0.4)
    want3 = reference(A, B, three, 0.4)
    yield close(
        "three rays at odd angles, psi = 0.4 rad: A_z equals the reference",
        got3[0],
        want3[0],
        atol=1e-12,
        labels=(augmented_state(3), augmented_state(3)),
    )
    # one ZOH step of the augmented model: moving at 1 m/s towards the front wall
    Azd, _Bzd = QuadrotorModel.discretize(Az, Bz, 0.05, "zoh")
    z = np.concatenate([make_state((2.0, 2.0, 2.0), vel_m_s=(1.0, 0.0, 0.0)), [3.0, 5.0, 4.0, 6.0]])
    z1 = Azd @ z  # inputs at zero deviation
    yield close(
        "discretised: 50 ms at v_x = 1 m/s shortens the front distance by 5 cm",
        z1[N_STATE:],
        [2.95, 5.0, 4.05, 6.0],
        atol=1e-9,
    )
    # closed loop on the plant: the wall
    from sandbox.control.linear_mpc import LinearMPC
    from sandbox.loop import run
    from sandbox.scenario import load_scenario

    wall = load_scenario("wall")

    def closed_loop(fn):
        c = LinearMPC(waypoints_m=[(8.0, 2.0, 1.8)], loop=False, with_distances=True, terminal="q", augment=fn)
        data = run(wall, c, 6.0, initial_state=make_state((2.5, 2.0, 1.8)))
        return {"front": data.distances_m[:, 0], "contact": bool(np.any(data.contact))}

    out = ctx.run(closed_loop)
    front = np.asarray(out["front"], dtype=float)
    yield check(
        "closed loop in the wall world: the front distance never drops below 0.38 m",
        front.min() >= 0.38,
        f"it fell to {front.min():.3f} m" + (" (the drone hit the wall)" if out["contact"] else ""),
    )
    yield check(
        "closed loop in the wall world: stops 0.40 m +- 1 cm from the wall",
        abs(front[-1] - 0.40) < 0.01,
        f"final front distance {front[-1]:.3f} m",
    )


EXERCISES = (
    Exercise(
        "augment_with_distances",
        grade_augment_with_distances,
        points=2,
        hint="A_z = [[A, 0], [D, 0]] with row i of D = -[cos(alpha_i + psi), sin(alpha_i + psi)] in the "
        "v_x and v_y columns; B_z = [B; 0]",
        forbidden=("sandbox.control.linear_mpc.augment_with_distances", "sandbox.control.linear_mpc.distance_matrix"),
    ),
)
