"""The PyBullet plant against equation (1), its state read-back, contacts and saturation.

Model-vs-plant, 1 s open loop, same zero-order-hold input, physics at 240 Hz, model RK4 at the
same step. Measured (PyBullet 3.2.x, this repo's URDF), largest error over the trajectory:

    case                         position     angles
    (a) hover + small input      0.51 mm      0.31 mrad
    (b) tilted, moving, rotating 5.59 mm      0.35 mrad

The residual is Bullet's semi-implicit Euler step (first order): it halves when dt halves
(test_residual_is_first_order_integration_error), so the bounds below are set from these
figures with a 1.5-2x margin, not from the brief's 2 cm / 0.01 rad ceiling.
"""

import math
import xml.etree.ElementTree as ET

import numpy as np
import pybullet as p
import pytest

from sandbox.model.layout import EULER, EULER_RATE, POS, VEL, S, U, make_input, make_state
from sandbox.model.quadrotor import QuadrotorModel
from sandbox.params import DroneParams, override, paper
from sandbox.scenario import WORLDS_DIR, Obstacle
from sandbox.sim.plant import DRONE_URDF, Plant, StepReport

PARAMS = paper()
DRONE = PARAMS.drone
MG = DRONE.hover_thrust_n
SMALL_TAU = (0.002, -0.002, 0.002)  # N m

CASE_A = (make_state(pos_m=(5, 5, 2)), make_input(MG + 0.3, SMALL_TAU))
CASE_B = (
    make_state(
        pos_m=(5, 5, 2), euler_rad=(0.2, -0.15, 0.7), vel_m_s=(0.5, -0.3, 0.2), euler_rate_rad_s=(0.3, -0.2, 0.4)
    ),
    make_input(MG / (math.cos(0.2) * math.cos(0.15)), SMALL_TAU),
)


def open_loop_errors(params, x0, u, duration_s=1.0):
    """Largest |model - plant| over the trajectory: (position m, angles rad)."""
    hz = params.sim.physics_hz
    xs_model = QuadrotorModel(params.drone).simulate(x0, u, duration_s, dt_s=1 / hz)
    with Plant(params) as plant:
        plant.reset(x0)
        xs_plant = [plant.state()]
        for _ in range(len(xs_model) - 1):
            plant.step(u)
            xs_plant.append(plant.state())
    err = np.abs(xs_model - np.array(xs_plant))
    return err[:, POS].max(), err[:, EULER].max()


# -- the URDF and what Bullet loads ---------------------------------------------------------------
def test_urdf_matches_drone_params():
    link = ET.parse(DRONE_URDF).getroot().find("link")
    inertial = link.find("inertial")
    assert float(inertial.find("mass").get("value")) == DroneParams().mass_kg
    inertia = inertial.find("inertia")
    assert tuple(float(inertia.get(k)) for k in ("ixx", "iyy", "izz")) == DroneParams().inertia_kg_m2
    assert all(float(inertia.get(k)) == 0.0 for k in ("ixy", "ixz", "iyz"))
    assert inertial.find("origin").get("xyz").split() == ["0", "0", "0"]  # inertia about the COM
    collisions = link.findall("collision")
    assert len(collisions) == 1
    cylinder = collisions[0].find("geometry/cylinder")
    assert float(cylinder.get("radius")) == pytest.approx(DroneParams().arm_m + DroneParams().rotor_radius_m)
    assert float(cylinder.get("length")) == 0.08


def test_loaded_inertia_is_the_urdfs_not_the_collision_shapes():
    with Plant(PARAMS) as plant:
        mass, _, inertia = p.getDynamicsInfo(plant.drone_id, -1, physicsClientId=plant.client)[:3]
    assert mass == DRONE.mass_kg
    np.testing.assert_allclose(inertia, DRONE.inertia_kg_m2, rtol=1e-12)
    # Without URDF_USE_INERTIA_FROM_FILE Bullet would use the solid cylinder's, ~4x too large.
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(DRONE_URDF), physicsClientId=cid)
        default = p.getDynamicsInfo(body, -1, physicsClientId=cid)[2]
    finally:
        p.disconnect(cid)
    assert default[0] > 3 * DRONE.inertia_kg_m2[0]


def test_overridden_mass_reaches_bullet():
    params = override(PARAMS, {"drone.mass_kg": 1.5})
    with Plant(params) as plant:
        assert p.getDynamicsInfo(plant.drone_id, -1, physicsClientId=plant.client)[0] == 1.5
        plant.reset(make_state(pos_m=(0, 0, 2)))
        plant.step(make_input(params.drone.hover_thrust_n), n_steps=240)
        assert abs(plant.state()[S.Z] - 2.0) < 1e-9


# -- state read-back ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "x",
    [
        CASE_A[0],
        CASE_B[0],
        make_state((1, -2, 3), (-0.5, 0.4, -2.9), (1, 2, -3), (-1.0, 0.7, 1.5)),
        make_state((0, 0, 1), (0.0, 0.0, math.pi / 2), (0, 0, 0), (0.0, 0.0, -2.0)),
    ],
)
def test_reset_then_state_round_trip(x):
    with Plant(PARAMS) as plant:
        plant.reset(x)
        np.testing.assert_allclose(plant.state(), x, rtol=0, atol=1e-9)
        assert plant.time_s == 0.0


# -- model against plant --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "case, pos_bound_m, angle_bound_rad",
    [
        # bounds above the measured errors of docs/model.md's "Model against plant" table
        (CASE_A, 1.0e-3, 5e-4),
        (CASE_B, 8.0e-3, 5e-4),
    ],
    ids=["hover_small_input", "tilted_moving_rotating"],
)
def test_model_matches_plant_open_loop(case, pos_bound_m, angle_bound_rad):
    x0, u = case
    assert PARAMS.sim.physics_hz == 240.0
    pos_err, angle_err = open_loop_errors(PARAMS, x0, u)
    assert pos_err < pos_bound_m
    assert angle_err < angle_bound_rad


def test_residual_is_first_order_integration_error():
    """Doubling physics_hz halves the gap (docs/model.md): Bullet's first-order step, not a modelling gap."""
    x0, u = CASE_B
    e240 = open_loop_errors(PARAMS, x0, u)
    e480 = open_loop_errors(override(PARAMS, {"sim.physics_hz": 480.0}), x0, u)
    np.testing.assert_allclose(np.divide(e240, e480), [2.0, 2.0], rtol=0.05)


def test_bullet_includes_the_gyroscopic_term():
    """Torque-free fast spin, omega_b = (2, 0, 4) rad/s, 0.5 s: the wobble comes from omega x I omega.

    Measured 4.6 mrad (halving with dt); without the gyroscopic term theta would be off by 0.59 rad.
    """
    x0 = make_state(pos_m=(0, 0, 2), euler_rate_rad_s=(2.0, 0.0, 4.0))
    _, angle_err = open_loop_errors(PARAMS, x0, make_input(MG), duration_s=0.5)
    assert angle_err < 7e-3


def test_body_torque_acts_about_body_axes_when_yawed():
    """At psi = pi/2 the body x axis is world y: tau_phi must spin the drone about world y."""
    with Plant(PARAMS) as plant:
        plant.reset(make_state(pos_m=(0, 0, 2), euler_rad=(0, 0, math.pi / 2)))
        plant.step(make_input(MG, (0.01, 0.0, 0.0)))
        _, omega_w = p.getBaseVelocity(plant.drone_id, physicsClientId=plant.client)
    dt = PARAMS.sim.physics_dt_s
    np.testing.assert_allclose(omega_w, [0.0, 0.01 / DRONE.inertia_kg_m2[0] * dt, 0.0], atol=1e-12)


def test_no_damping_when_coasting():
    """Hover thrust, no torque: velocity and yaw rate are kept exactly (default damping would bleed them)."""
    x0 = make_state(pos_m=(0, 0, 2), vel_m_s=(1.0, -0.5, 0.0), euler_rate_rad_s=(0, 0, 1.0))
    with Plant(PARAMS) as plant:
        plant.reset(x0)
        plant.step(make_input(MG), n_steps=240)
        x = plant.state()
    np.testing.assert_allclose(x[VEL], x0[VEL], atol=1e-9)
    np.testing.assert_allclose(x[EULER_RATE], x0[EULER_RATE], atol=1e-9)
    np.testing.assert_allclose(x[POS], [1.0, -0.5, 2.0], atol=1e-9)
    assert x[S.PSI] == pytest.approx(1.0, abs=1e-9)


# -- contacts, obstacles and saturation -----------------------------------------------------------
def test_drop_onto_floor_reports_floor_contacts():
    with Plant(PARAMS, floor_urdf=WORLDS_DIR / "floor_10x10.urdf") as plant:
        plant.reset(make_state(pos_m=(5, 5, 0.5)))
        report = plant.step(make_input(0.0), n_steps=240)
        assert report.contacts and report.collided
        assert {c.body_id for c in report.contacts} == {plant.floor_id}
        assert {c.body_name for c in report.contacts} == {"floor_10x10"}
        assert all(abs(c.position_m[2]) < 5e-3 for c in report.contacts)  # on the floor's top, z = 0
        resting = plant.contacts()
        z = plant.state()[S.Z]
    assert z == pytest.approx(0.04, abs=5e-3)  # half the 0.08 m cylinder
    assert sum(c.normal_force_n for c in resting) == pytest.approx(MG, rel=0.02)


def test_free_flight_reports_no_contacts():
    with Plant(PARAMS, floor_urdf=WORLDS_DIR / "floor_10x10.urdf") as plant:
        plant.reset(make_state(pos_m=(5, 5, 2)))
        report = plant.step(make_input(MG + 0.3, SMALL_TAU), n_steps=240)
        assert report.contacts == [] and plant.contacts() == []
        assert not report.saturated


def test_obstacles_are_placed_and_collide():
    wall = Obstacle(urdf=WORLDS_DIR / "wall.urdf", position_m=(5.0, 5.0, 0.0), yaw_rad=0.3)
    with Plant(PARAMS, obstacles=[wall]) as plant:
        (wall_id,) = plant.obstacle_ids
        pos, quat = p.getBasePositionAndOrientation(wall_id, physicsClientId=plant.client)
        np.testing.assert_allclose(pos, (5, 5, 0), atol=1e-12)
        assert p.getEulerFromQuaternion(quat)[2] == pytest.approx(0.3)
        heading = np.array([math.cos(0.3), math.sin(0.3), 0.0])  # the wall's normal
        plant.reset(make_state(pos_m=np.array([5, 5, 2]) - 1.0 * heading, vel_m_s=2.0 * heading))
        report = plant.step(make_input(MG), n_steps=120)
        assert {c.body_id for c in report.contacts} == {wall_id}
        assert report.contacts[0].body_name == "wall"


def _contacts_per_step(plant, x0, commands, wind=None):
    """Every physics step's contacts (body, point, force) flying `commands`, one per step."""
    plant.reset(x0)
    out = []
    for u in commands:
        report = plant.step(u, n_steps=1, wind_m_s=wind)
        out.append([(c.body_id, c.position_m, c.normal_force_n) for c in report.contacts])
    return out


@pytest.mark.parametrize("seed", range(6))
def test_contact_gate_finds_every_contact_of_the_ungated_query(seed):
    """`Plant.step` queries contacts only near a static body (CONTACT_GATE_M). Over a seeded
    family of flights into the box, the wall and the floor (random starts, velocities, inputs,
    with and without the disturbed path), it reports exactly what a query after every physics
    step reports, and the flights do touch something."""
    rng = np.random.default_rng(seed)
    box = Obstacle(urdf=WORLDS_DIR / "box.urdf", position_m=(5.0, 5.0, 0.0), yaw_rad=float(rng.uniform(0, 1)))
    wall = Obstacle(urdf=WORLDS_DIR / "wall.urdf", position_m=(2.0, 7.0, 0.0), yaw_rad=float(rng.uniform(0, 3)))
    start = rng.uniform((2.5, 3.0, 0.3), (7.5, 7.5, 2.0))
    aim = np.array([5.0, 5.0, rng.uniform(0.0, 2.0)]) - start  # towards the box, up or down
    x0 = make_state(pos_m=start, vel_m_s=rng.uniform(1.0, 4.0) * aim / np.linalg.norm(aim))
    commands = [make_input(MG * rng.uniform(0.0, 1.3), rng.normal(0.0, 0.02, 3)) for _ in range(480)]
    wind = (1.0, -0.5, 0.0) if seed % 2 else None
    kwargs = dict(obstacles=[box, wall], floor_urdf=WORLDS_DIR / "floor_10x10.urdf")
    with Plant(PARAMS, **kwargs) as gated, Plant(PARAMS, **kwargs) as ungated:
        ungated._contact_boxes = [(-math.inf,) * 3 + (math.inf,) * 3]  # every step queried
        got = _contacts_per_step(gated, x0, commands, wind)
        want = _contacts_per_step(ungated, x0, commands, wind)
        far = make_state(pos_m=(8.5, 2.0, 2.0))
        assert not gated._near_static(far[POS])  # the gate does skip the query in open space
    assert got == want
    assert sum(map(len, got)) > 0


def test_saturation_applies_twice_the_weight():
    with Plant(PARAMS) as plant:
        plant.reset(make_state(pos_m=(0, 0, 2)))
        report = plant.step(make_input(40.0), n_steps=24)
        assert isinstance(report, StepReport) and report.saturated
        assert report.u_applied[U.FZ] == pytest.approx(2 * MG, abs=1e-12)
        assert report.t_s == pytest.approx(0.1)
        # 2 m g up, m g down: a = g, and semi-implicit Euler is exact for velocity.
        assert plant.state()[S.VZ] == pytest.approx(DRONE.gravity_m_s2 * 0.1, abs=1e-9)


def test_plants_are_independent():
    with Plant(PARAMS) as a, Plant(PARAMS) as b:
        assert a.client != b.client
        a.reset(make_state(pos_m=(0, 0, 2)))
        b.reset(make_state(pos_m=(0, 0, 2)))
        a.step(make_input(0.0), n_steps=24)
        assert b.state()[S.Z] == 2.0 and a.state()[S.Z] < 2.0


# -- errors ---------------------------------------------------------------------------------------
def test_errors_say_what_to_fix(tmp_path):
    with Plant(PARAMS) as plant:
        with pytest.raises(ValueError, match="needs 12 entries"):
            plant.reset(np.zeros(11))
        with pytest.raises(ValueError, match="needs 4 entries"):
            plant.step([1.0, 2.0])
        with pytest.raises(ValueError, match="n_steps"):
            plant.step(make_input(MG), n_steps=0)
    with pytest.raises(RuntimeError, match="closed"):
        plant.state()
    with pytest.raises(FileNotFoundError, match=r"no_such\.urdf"):
        Plant(PARAMS, floor_urdf=tmp_path / "no_such.urdf")
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot><link></robot>")
    with pytest.raises(ValueError, match=r"could not load .*broken\.urdf"):
        Plant(PARAMS, obstacles=[Obstacle(urdf=broken)])


# -- the written-out physics step against its straightforward form (issue 16) ---------------------
def _reference_step(plant, u, n_steps):
    """`Plant.step`'s undisturbed path as first written: the shared rotation, NumPy's products,
    keyword arguments, the gate through `_near_static`. The fast path must give the same bits."""
    from sandbox.model.rotations import rotation_rows_from_quaternion

    cid, body = plant.client, plant.drone_id
    u_applied, saturated = plant.mixer.apply_limits(np.asarray(u, dtype=float))
    fz, tau = float(u_applied[U.FZ]), u_applied[1:]
    contacts = []
    for _ in range(n_steps):
        pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        rows = rotation_rows_from_quaternion(quat)
        force_w = [fz * rows[0][2], fz * rows[1][2], fz * rows[2][2]]
        torque_w = (np.array(rows) @ tau).tolist()
        p.applyExternalForce(body, -1, force_w, pos, p.WORLD_FRAME, physicsClientId=cid)
        p.applyExternalTorque(body, -1, torque_w, p.WORLD_FRAME, physicsClientId=cid)
        p.stepSimulation(physicsClientId=cid)
        plant.time_s += plant.dt_s
        if plant._near_static(pos):
            contacts += plant.contacts()
    return u_applied, saturated, contacts


def _reference_state(plant):
    """`Plant.state` as first written, through the shared model's conversions."""
    from sandbox.model.rotations import euler_from_rotation, euler_rates_from_body_rates, rotation_rows_from_quaternion

    pos, quat = p.getBasePositionAndOrientation(plant.drone_id, physicsClientId=plant.client)
    vel, omega_w = p.getBaseVelocity(plant.drone_id, physicsClientId=plant.client)
    rows = rotation_rows_from_quaternion(quat)
    eta = euler_from_rotation(rows)
    x = np.empty(12)
    x[POS], x[EULER], x[VEL] = pos, eta, vel
    x[EULER_RATE] = euler_rates_from_body_rates(eta, np.array(rows).T @ np.asarray(omega_w))
    return x


def _raw_pose(plant):
    cid = plant.client
    return (
        p.getBasePositionAndOrientation(plant.drone_id, physicsClientId=cid),
        p.getBaseVelocity(plant.drone_id, physicsClientId=cid),
    )


@pytest.mark.parametrize("seed", range(4))
def test_fast_step_and_state_are_the_straightforward_ones_bit_for_bit(seed):
    """`Plant.step` (written out for speed: preallocated buffers, positional PyBullet arguments,
    the rotation inline) and `Plant.state` (the LAPACK solve without NumPy's wrapper) against
    their straightforward forms in a second, identical world: over a seeded family of starts
    (tumbling ones too), inputs that saturate and not, and flights into the box and the floor,
    Bullet's raw pose and velocity, the state, the report and the contacts are equal to the bit."""
    rng = np.random.default_rng(100 + seed)
    box = Obstacle(urdf=WORLDS_DIR / "box.urdf", position_m=(5.0, 5.0, 0.0), yaw_rad=float(rng.uniform(0, 1)))
    kwargs = dict(obstacles=[box], floor_urdf=WORLDS_DIR / "floor_10x10.urdf")
    touched = 0
    with Plant(PARAMS, **kwargs) as fast, Plant(PARAMS, **kwargs) as ref:
        for _ in range(6):
            x0 = make_state(
                pos_m=rng.uniform((2.5, 2.5, 0.4), (7.5, 7.5, 2.5)),
                euler_rad=(*rng.uniform(-1.2, 1.2, 2), rng.uniform(-math.pi, math.pi)),
                vel_m_s=rng.normal(0.0, 1.5, 3),
                euler_rate_rad_s=rng.normal(0.0, 2.0, 3),
            )
            fast.reset(x0)
            ref.reset(x0)
            for _ in range(25):
                u = make_input(MG * rng.uniform(0.0, 2.5), rng.normal(0.0, 0.05, 3))
                n = int(rng.integers(1, 13))
                report = fast.step(u, n)
                u_ref, sat_ref, contacts_ref = _reference_step(ref, u, n)
                assert _raw_pose(fast) == _raw_pose(ref)
                assert fast.state().tobytes() == _reference_state(ref).tobytes()
                assert report.u_applied.tobytes() == u_ref.tobytes() and report.saturated == sat_ref
                assert report.contacts == contacts_ref and fast.time_s == ref.time_s
                touched += bool(contacts_ref)
    assert touched > 0  # the family does reach the contact path


def _reference_disturbed_step(plant, u, n_steps, wind, noise):
    """`Plant._step_disturbed` as first written (the rotor lag, the drag, a mismatched mixer)."""
    from sandbox.model.rotations import rotation_rows_from_quaternion
    from sandbox.sim.mixer import _SATURATION_TOL_N

    cid, body = plant.client, plant.drone_id
    f_cmd = plant.command_mixer.allocation_inv @ np.asarray(u, dtype=float)
    if noise is not None:
        f_cmd = f_cmd + np.asarray(noise, dtype=float)
    f_max = plant.mixer.f_max_n
    saturated = bool(np.any(f_cmd < -_SATURATION_TOL_N) or np.any(f_cmd > f_max + _SATURATION_TOL_N))
    f_target = np.clip(f_cmd, 0.0, f_max)
    alpha = 1.0 - math.exp(-plant.dt_s / plant.rotor_lag_s) if plant.rotor_lag_s > 0 else 1.0
    wind = None if wind is None else np.asarray(wind, dtype=float)
    drag_c = plant.params.drone.drag_coefficient_n_s_m
    wrench_sum, drag_sum, contacts = np.zeros(4), np.zeros(3), []
    for _ in range(n_steps):
        plant.rotor_thrusts_n = plant.rotor_thrusts_n + alpha * (f_target - plant.rotor_thrusts_n)
        wrench = plant.mixer.allocation @ plant.rotor_thrusts_n
        pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        rows = rotation_rows_from_quaternion(quat)
        fz = float(wrench[U.FZ])
        force_w = [fz * rows[0][2], fz * rows[1][2], fz * rows[2][2]]
        if wind is not None:
            vel = np.asarray(p.getBaseVelocity(body, physicsClientId=cid)[0])
            drag = drag_c * (wind - vel)
            force_w = (np.asarray(force_w) + drag).tolist()
            drag_sum += drag
        torque_w = (np.array(rows) @ wrench[1:]).tolist()
        p.applyExternalForce(body, -1, force_w, pos, p.WORLD_FRAME, physicsClientId=cid)
        p.applyExternalTorque(body, -1, torque_w, p.WORLD_FRAME, physicsClientId=cid)
        p.stepSimulation(physicsClientId=cid)
        plant.time_s += plant.dt_s
        if plant._near_static(pos):
            contacts += plant.contacts()
        wrench_sum += wrench
    return wrench_sum / n_steps, saturated, contacts, drag_sum / n_steps


@pytest.mark.parametrize("seed", range(3))
def test_fast_disturbed_step_is_the_straightforward_one_bit_for_bit(seed):
    """The disturbed path (rotor lag, wind drag, rotor noise, a mismatched mixer), written out like
    `step`, against its first form in a second, identical world over a seeded family of flights
    that also crash: raw pose, state, report, drag and contacts equal to the bit."""
    from dataclasses import replace

    rng = np.random.default_rng(200 + seed)
    box = Obstacle(urdf=WORLDS_DIR / "box.urdf", position_m=(5.0, 5.0, 0.0), yaw_rad=float(rng.uniform(0, 1)))
    kwargs = dict(
        obstacles=[box],
        floor_urdf=WORLDS_DIR / "floor_10x10.urdf",
        command_drone=replace(DRONE, arm_m=DRONE.arm_m * float(rng.uniform(0.9, 1.1))) if seed != 1 else None,
        rotor_lag_s=float(rng.uniform(0.0, 0.05)),
    )
    touched = 0
    with Plant(PARAMS, **kwargs) as fast, Plant(PARAMS, **kwargs) as ref:
        for _ in range(4):
            x0 = make_state(
                pos_m=rng.uniform((2.5, 2.5, 0.4), (7.5, 7.5, 2.5)),
                euler_rad=(*rng.uniform(-1.0, 1.0, 2), rng.uniform(-math.pi, math.pi)),
                vel_m_s=rng.normal(0.0, 1.5, 3),
            )
            fast.reset(x0)
            ref.reset(x0)
            for _ in range(25):
                u = make_input(MG * rng.uniform(0.0, 2.5), rng.normal(0.0, 0.05, 3))
                n = int(rng.integers(1, 13))
                wind = tuple(rng.normal(0.0, 2.0, 3)) if rng.random() < 0.7 else None
                noise = tuple(rng.normal(0.0, 0.1, 4)) if rng.random() < 0.7 else None
                report = fast.step(u, n, wind_m_s=wind, thrust_noise_n=noise)
                u_ref, sat_ref, contacts_ref, drag_ref = _reference_disturbed_step(ref, u, n, wind, noise)
                assert _raw_pose(fast) == _raw_pose(ref)
                assert fast.state().tobytes() == _reference_state(ref).tobytes()
                assert report.u_applied.tobytes() == u_ref.tobytes() and report.saturated == sat_ref
                assert report.wind_force_n.tobytes() == drag_ref.tobytes() and report.contacts == contacts_ref
                assert fast.rotor_thrusts_n.tobytes() == ref.rotor_thrusts_n.tobytes()
                touched += bool(contacts_ref)
    assert touched > 0
