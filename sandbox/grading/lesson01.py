"""Graders of lesson 1 (the plant): allocation_matrix, ray_hit_distance.

References: the library's mixer (sandbox.sim.mixer.Mixer) and ray sensors (sandbox.sim.sensors)
in the `wall` world, plus the plane-intersection formula for seeded random poses.
"""

from __future__ import annotations

import numpy as np

from sandbox.grading.grader import Exercise
from sandbox.grading.probes import INPUT, Probe, check, close
from sandbox.params import DroneParams


def grade_allocation_matrix(ctx):
    drone = DroneParams()
    A = np.asarray(ctx.call(drone.arm_m, drone.yaw_moment_per_thrust_m), dtype=float)
    yield check("shape (4, 4)", A.shape == (4, 4), f"returned shape {A.shape}")
    if A.shape != (4, 4):
        return
    f_hover = np.full(4, drone.hover_thrust_n / 4)
    yield close(
        "four equal thrusts m g / 4 give u = [m g, 0, 0, 0]",
        A @ f_hover,
        [drone.hover_thrust_n, 0, 0, 0],
        atol=1e-9,
        labels=(INPUT,),
        hint="the first row sums the four thrusts; the torque rows cancel for equal thrusts",
    )
    f = f_hover + np.array([0.5, 0.5, 0.0, 0.0])  # left pair (rotors 0, 1) up
    yield check(
        "raising the left rotors rolls right-side down: tau_phi > 0",
        (A @ f)[1] > 0,
        f"tau_phi = {(A @ f)[1]:.4g} N m, expected positive (y_i > 0 for the left rotors)",
    )
    f = f_hover + np.array([0.5, 0.0, 0.0, 0.5])  # front pair (rotors 0, 3) up
    yield check(
        "raising the front rotors pitches the nose up: tau_theta < 0",
        (A @ f)[2] < 0,
        f"tau_theta = {(A @ f)[2]:.4g} N m, expected negative (the row is -x_i)",
    )
    f = f_hover + np.array([0.0, 0.5, 0.0, 0.5])  # CW rotors (1, 3) up
    yield check(
        "speeding the CW rotors 1 and 3 yaws the body CCW: tau_psi > 0",
        (A @ f)[3] > 0,
        f"tau_psi = {(A @ f)[3]:.4g} N m, expected positive (s_1 = s_3 = +1)",
    )
    from sandbox.sim.mixer import Mixer

    rng = ctx.rng(1)
    for _i in range(4):
        arm, cq = rng.uniform(0.1, 0.5), rng.uniform(0.005, 0.05)
        ref = Mixer(DroneParams(arm_m=arm, yaw_moment_per_thrust_m=cq)).allocation
        yield close(
            f"equals the library mixer at arm {arm:.3f} m, c_q {cq:.4f} m",
            ctx.call(arm, cq),
            ref,
            atol=1e-12,
            rtol=1e-9,
            labels=(INPUT, "rotor"),
        )


def _ray_reference(x, y, psi, alpha, wall_x):
    c = np.cos(alpha + psi)
    gap = wall_x - x
    if abs(c) < 1e-12 or gap / c <= 0.0:
        return np.inf
    return gap / c


def _same_distance(got, want) -> tuple[bool, str]:
    try:
        got = float(got)
    except (TypeError, ValueError):
        return False, f"returned {got!r}, not a number"
    if np.isinf(want):
        return bool(np.isinf(got) and got > 0), f"got {got:.6g}, expected inf (the ray never reaches the plane)"
    ok = np.isfinite(got) and abs(got - want) <= 1e-9 + 1e-9 * abs(want)
    return bool(ok), f"got {got:.6g}, expected {want:.6g} (off by {abs(got - want):.3g} m)"


def grade_ray_hit_distance(ctx):
    ok, why = _same_distance(ctx.call(3.0, 4.0, 0.0, 0.0, 4.9), 1.9)
    yield Probe("front ray, level yaw, wall 1.9 m ahead", ok, why)
    ok, why = _same_distance(ctx.call(3.0, 4.0, 0.0, np.pi, 4.9), np.inf)
    yield Probe("back ray points away from the wall: inf", ok, why)
    ok, why = _same_distance(ctx.call(3.0, 4.0, 0.5, 0.0, 4.9), 1.9 / np.cos(0.5))
    yield Probe("front ray with yaw 0.5 rad: 1.9 / cos(0.5)", ok, why)
    ok, why = _same_distance(ctx.call(3.0, 4.0, 0.5, 3 * np.pi / 2, 4.9), 1.9 / np.cos(3 * np.pi / 2 + 0.5))
    yield Probe("right ray with yaw 0.5 rad uses alpha + psi", ok, why)
    ok, why = _same_distance(ctx.call(6.0, 4.0, 0.0, np.pi, 4.9), 1.1)
    yield Probe("drone on the far side (x = 6), back ray: 1.1 m", ok, why)
    rng = ctx.rng(7)
    worst = None
    for _ in range(200):
        x, y, psi = rng.uniform(0.2, 4.7), rng.uniform(0.5, 9.5), rng.uniform(-np.pi, np.pi)
        alpha = rng.choice([0.0, np.pi / 2, np.pi, 3 * np.pi / 2])
        ok, why = _same_distance(ctx.call(x, y, psi, alpha, 4.9), _ray_reference(x, y, psi, alpha, 4.9))
        if not ok:
            worst = f"at x={x:.3f}, y={y:.3f}, psi={psi:.3f}, alpha={alpha:.3f}: {why}"
            break
    yield Probe("200 seeded random poses match the plane formula", worst is None, worst or "all match")
    # against the plant's ray sensors in the wall world (face at x = 4.9 m for y in [0, 10])
    from sandbox.model.layout import make_state
    from sandbox.scenario import load_scenario
    from sandbox.sim.plant import Plant
    from sandbox.sim.sensors import RaySensors

    world = load_scenario("wall")
    r_max = world.params.sensors.max_range_m
    bad = None
    with Plant(world.params, world.obstacles, world.floor_urdf) as plant:
        sensors = RaySensors(plant, world.params.sensors)
        for x, y, psi in [(2.5, 5.0, 0.2), (4.0, 3.0, -1.0), (3.3, 7.0, 2.0)]:
            plant.reset(make_state(pos_m=(x, y, 1.8), euler_rad=(0.0, 0.0, psi)))
            measured = sensors.read()
            for a, d in zip(sensors.angles_rad, measured, strict=True):
                s = _ray_reference(x, y, psi, a, 4.9)
                if np.isfinite(s) and 0.0 <= y + s * np.sin(a + psi) <= 10.0 and s < r_max:
                    got = float(ctx.call(x, y, psi, a, 4.9))
                    if not abs(got - d) < 1e-4:
                        bad = f"pose ({x}, {y}, psi {psi}), ray {a:.3f} rad: sensor {d:.4f} m, yours {got:.4f} m"
    yield Probe("matches the PyBullet ray sensors in the wall world", bad is None, bad or "all rays match")


EXERCISES = (
    Exercise(
        "allocation_matrix",
        grade_allocation_matrix,
        points=1,
        hint="rows are [f_z, tau_phi, tau_theta, tau_psi], columns the rotors 0..3 (front-left, rear-left, "
        "rear-right, front-right); tau_phi = sum y_i f_i, tau_theta = -sum x_i f_i, tau_psi = c_q sum s_i f_i",
        forbidden=("sandbox.sim.mixer.Mixer",),
    ),
    Exercise(
        "ray_hit_distance",
        grade_ray_hit_distance,
        points=1,
        hint="the ray's world heading is alpha + psi; the distance is (wall_x - x) / cos(alpha + psi) and inf "
        "when that is not positive (the ray points away)",
        forbidden=("sandbox.sim.sensors.RaySensors",),
    ),
)
