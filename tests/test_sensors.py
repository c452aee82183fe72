"""Ray sensors against distances computed by hand, self-exclusion, noise and dropout.

The analytic distance of a horizontal ray o + s (cos h, sin h) to a box yawed by beta about
its centre c: in the box frame the ray is q + s w with q = R(-beta)(o - c), w = R(-beta)(cos h, sin h);
each pair of faces x = +-hx (and y = +-hy) is hit at s = (+-hx - q_x) / w_x (the slab method);
the ray is inside the rectangle for s in [max(s_near), min(s_far)], and hits at the entry s
if the ray's height lies between the box's bottom and top.
"""

import math

import numpy as np
import pybullet as p
import pytest

from sandbox.model.layout import S, make_state
from sandbox.params import SensorParams, paper
from sandbox.scenario import WORLDS_DIR, Box, Obstacle
from sandbox.sim.plant import DRONE_COLLISION_GROUP, Plant
from sandbox.sim.sensors import RaySensors

PARAMS = paper()
MAX_RANGE_M = PARAMS.sensors.max_range_m
COLLISION_RADIUS_M = PARAMS.drone.arm_m + PARAMS.drone.rotor_radius_m
SIXTEEN_RAYS = SensorParams(angles_rad=tuple(np.linspace(0.0, 2 * math.pi, 16, endpoint=False)))

WALL = Obstacle(
    urdf=WORLDS_DIR / "wall.urdf",
    position_m=(8.0, 5.0, 0.0),
    yaw_rad=0.0,
    boxes=(Box(center_m=(8.0, 5.0, 1.5), size_m=(0.2, 10.0, 3.0)),),
)
BOX = Obstacle(
    urdf=WORLDS_DIR / "box.urdf",
    position_m=(3.0, 5.0, 0.0),
    yaw_rad=0.4,
    boxes=(Box(center_m=(3.0, 5.0, 1.5), size_m=(2.0, 2.0, 3.0), yaw_rad=0.4),),
)
FLOOR = WORLDS_DIR / "floor_10x10.urdf"


def ray_box_distance(origin, heading_rad, box: Box) -> float:
    """Distance along a horizontal ray to `box` (slab method, see the module docstring); inf on a miss."""
    c, s = math.cos(box.yaw_rad), math.sin(box.yaw_rad)
    to_box = np.array([[c, s], [-s, c]])  # R(-beta)
    q = to_box @ (np.asarray(origin[:2]) - np.asarray(box.center_m[:2]))
    w = to_box @ np.array([math.cos(heading_rad), math.sin(heading_rad)])
    s_near, s_far = 0.0, math.inf
    for axis in range(2):
        half = box.size_m[axis] / 2
        if abs(w[axis]) < 1e-12:
            if abs(q[axis]) > half:
                return math.inf
            continue
        s1, s2 = sorted(((-half - q[axis]) / w[axis], (half - q[axis]) / w[axis]))
        s_near, s_far = max(s_near, s1), min(s_far, s2)
    z_lo, z_hi = box.center_m[2] - box.size_m[2] / 2, box.center_m[2] + box.size_m[2] / 2
    if s_near > s_far or not z_lo <= origin[2] <= z_hi:
        return math.inf
    return s_near


def analytic_readings(x, sensors: SensorParams, obstacles, height_offset_m=0.0) -> np.ndarray:
    origin = x[:3] + np.array([0.0, 0.0, height_offset_m])
    out = []
    for alpha in sensors.angles_rad:
        d = min((ray_box_distance(origin, alpha + x[S.PSI], b) for ob in obstacles for b in ob.boxes), default=math.inf)
        out.append(min(d, sensors.max_range_m))
    return np.array(out)


POSES = [make_state(pos_m=(5.5, 4.5, 1.5), euler_rad=(0.0, 0.0, psi)) for psi in (0.0, 0.3, math.pi / 2, -2.0)] + [
    make_state(pos_m=(6.8, 2.0, 1.0), euler_rad=(0.25, -0.2, 0.3)),  # tilted: rays stay horizontal
    make_state(pos_m=(1.2, 7.5, 2.0), euler_rad=(-0.1, 0.3, -2.0)),
    make_state(pos_m=(5.0, 9.0, 2.5), euler_rad=(0.0, 0.0, math.pi / 2)),
]


@pytest.mark.parametrize("x", POSES, ids=[f"pose{i}" for i in range(len(POSES))])
def test_every_ray_matches_the_analytic_distance(x):
    obstacles = (WALL, BOX)
    with Plant(PARAMS, obstacles=obstacles, floor_urdf=FLOOR) as plant:
        plant.reset(x)
        measured = RaySensors(plant, SIXTEEN_RAYS).read()
    expected = analytic_readings(x, SIXTEEN_RAYS, obstacles)
    # Bullet's ray-box test is exact to rounding here (docs/sensors-heat.md); 1e-6 m is far inside
    # the 1 cm a range sensor needs.
    np.testing.assert_allclose(measured, expected, rtol=0, atol=1e-6)
    hits = expected < MAX_RANGE_M
    assert 0 < hits.sum() < len(expected)  # each pose sees something and misses something


def test_default_four_rays_near_the_wall_by_hand():
    """Drone 1.9 m in front of the wall's face (x = 7.9), yawed 0.3: front ray 1.9 / cos 0.3.

    The right ray (heading 0.3 - pi/2) meets the face after 1.9 / sin 0.3 = 6.43 m, at
    y = 8 - 6.43 cos 0.3 = 1.86 m, inside the wall's y range [0, 10]."""
    x = make_state(pos_m=(6.0, 8.0, 1.5), euler_rad=(0.0, 0.0, 0.3))
    with Plant(PARAMS, obstacles=[WALL]) as plant:
        plant.reset(x)
        d = RaySensors(plant, PARAMS.sensors).read()
    front, left, back, right = d
    assert front == pytest.approx(1.9 / math.cos(0.3), abs=0.01)
    assert right == pytest.approx(1.9 / math.sin(0.3), abs=0.01)
    assert left == back == MAX_RANGE_M


def test_nothing_in_range_returns_max_range():
    with Plant(PARAMS, floor_urdf=FLOOR) as plant:
        plant.reset(make_state(pos_m=(5, 5, 1.5), euler_rad=(0.3, -0.3, 1.0)))
        d = RaySensors(plant, SIXTEEN_RAYS).read()
    np.testing.assert_array_equal(d, MAX_RANGE_M)


def test_rays_never_report_the_drone_itself():
    """Free space, random tilted poses and ray heights: every reading is max range.

    With a height offset of 0.1 m and a roll of 0.4 rad the ray toward the raised rim starts
    outside the 0.08 m thick cylinder and crosses it; an unfiltered ray does hit the drone there.
    """
    rng = np.random.default_rng(7)
    with Plant(PARAMS) as plant:
        plant.reset(make_state(pos_m=(0, 0, 2), euler_rad=(0.4, 0.0, 0.0)))
        start, end = [0.0, 0.0, 2.1], [0.0, MAX_RANGE_M, 2.1]
        unfiltered = p.rayTestBatch([start], [end], physicsClientId=plant.client)[0]
        assert unfiltered[0] == plant.drone_id  # so the filter below is what keeps it out
        assert RaySensors(plant, PARAMS.sensors, height_offset_m=0.1).read()[1] == MAX_RANGE_M

        readings = []
        for _ in range(100):
            euler = rng.uniform([-0.5, -0.5, -math.pi], [0.5, 0.5, math.pi])
            plant.reset(make_state(pos_m=rng.uniform(-3, 3, 3), euler_rad=euler))
            sensors = RaySensors(plant, SIXTEEN_RAYS, height_offset_m=rng.uniform(-0.15, 0.15))
            readings.append(sensors.read())
    readings = np.array(readings)
    assert readings.min() > COLLISION_RADIUS_M
    np.testing.assert_array_equal(readings, MAX_RANGE_M)


def _read_many(sensors: SensorParams, seed: int, n: int) -> np.ndarray:
    x = make_state(pos_m=(6.0, 5.0, 1.5))  # front ray 1.9 m from the wall, the others miss
    with Plant(PARAMS, obstacles=[WALL]) as plant:
        plant.reset(x)
        rays = RaySensors(plant, sensors, seed=seed)
        return np.array([rays.read() for _ in range(n)])


def test_noise_is_seeded_and_has_the_requested_std():
    noisy = SensorParams(noise_std_m=0.05)
    a, b, c = _read_many(noisy, 1, 2000), _read_many(noisy, 1, 2000), _read_many(noisy, 2, 2000)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    front = a[:, 0]
    assert front.std() == pytest.approx(0.05, rel=0.10)
    assert front.mean() == pytest.approx(1.9, abs=4 * 0.05 / math.sqrt(2000))
    np.testing.assert_array_equal(a[:, 1:], MAX_RANGE_M)  # misses stay at max range


def test_dropout_rate_and_clipping():
    lossy = SensorParams(noise_std_m=3.0, dropout_prob=0.2)
    front = _read_many(lossy, 5, 4000)[:, 0]
    assert front.min() >= 0.0 and front.max() <= MAX_RANGE_M
    dropped = np.mean(front == MAX_RANGE_M)  # noise of 3 m never reaches 12 m from 1.9 m
    assert dropped == pytest.approx(0.2, abs=4 * math.sqrt(0.2 * 0.8 / 4000))
    assert np.mean(front == 0.0) > 0.2  # N(1.9, 3) is below 0 a quarter of the time: clipped


def test_distances_moved_is_the_integral_of_equation_4():
    """d(p) = d0 - [cos, sin](alpha + psi) . (p - p0) (the NMPC's eliminated rays) against a fine
    integration of d_dot = distance_rates(v) along a curved path, heading frozen."""
    from sandbox.model.distance import distance_rates, distances_moved

    angles, psi = (0.0, np.pi / 2, np.pi, 1.5 * np.pi, 0.7), 0.4
    d0 = np.array([3.0, 2.0, 5.0, 1.0, 4.0])
    t = np.linspace(0.0, 2.0, 20001)
    vx, vy = np.cos(t), 2 * t  # p(t) - p0 = (sin t, t^2)
    rates = distance_rates(vx[None], vy[None], psi, np.asarray(angles)[:, None])
    integrated = d0 + np.sum(0.5 * (rates[:, 1:] + rates[:, :-1]) * np.diff(t), axis=1)
    moved = distances_moved(d0, np.sin(t[-1]), t[-1] ** 2, psi, angles)[:, 0]
    assert np.allclose(moved, integrated, rtol=0, atol=1e-7)
    assert np.allclose(distances_moved(d0, 0.0, 0.0, psi, angles)[:, 0], d0)


@pytest.mark.parametrize("seed", range(3))
def test_reading_from_a_given_state_is_reading_from_the_plant(seed):
    """`read(state)` (what `Simulation.step` passes: the state it has just read) gives exactly
    the readings and noise draws of `read()`, which reads the state from PyBullet itself."""
    rng = np.random.default_rng(seed)
    noisy = SensorParams(angles_rad=SIXTEEN_RAYS.angles_rad, noise_std_m=0.05, dropout_prob=0.1)
    with Plant(PARAMS, obstacles=[WALL, BOX], floor_urdf=FLOOR) as plant:
        given, own = RaySensors(plant, noisy, seed=seed, height_offset_m=0.05), RaySensors(plant, noisy, seed=seed)
        own.height_offset_m = 0.05
        readings = []
        for _ in range(20):
            euler = (*rng.uniform(-0.4, 0.4, 2), rng.uniform(-math.pi, math.pi))
            plant.reset(make_state(pos_m=rng.uniform((1, 1, 0.5), (9, 9, 2.5)), euler_rad=euler))
            a, b = given.read(plant.state()), own.read()
            np.testing.assert_array_equal(a, b)
            readings.append(a)
    assert np.mean(np.array(readings) < MAX_RANGE_M) > 0.2  # the rays do hit the wall and the box


def _reference_true_distances(sensors: RaySensors, x: np.ndarray) -> np.ndarray:
    """`RaySensors.true_distances` as first written, the ray ends broadcast in NumPy."""
    origin = x[:3] + np.array([0.0, 0.0, sensors.height_offset_m])
    heading = sensors.angles_rad + x[S.PSI]
    directions = np.empty((sensors.n_rays, 3))
    directions[:, 0], directions[:, 1], directions[:, 2] = np.cos(heading), np.sin(heading), 0.0
    ends = origin + sensors.max_range_m * directions
    hits = p.rayTestBatch(
        [origin.tolist()] * sensors.n_rays,
        ends.tolist(),
        collisionFilterMask=~DRONE_COLLISION_GROUP,
        physicsClientId=sensors.plant.client,
    )
    return np.array([h[2] if h[0] >= 0 else 1.0 for h in hits]) * sensors.max_range_m


@pytest.mark.parametrize("seed", range(3))
def test_ray_ends_on_python_floats_are_the_numpy_ones_bit_for_bit(seed):
    """The ray ends are built on Python floats (cheaper than NumPy's broadcast for a few rays);
    over a seeded family of poses, ray counts and height offsets the readings equal the NumPy
    form's to the bit, and the rays do hit things."""
    rng = np.random.default_rng(seed)
    with Plant(PARAMS, obstacles=[WALL, BOX], floor_urdf=FLOOR) as plant:
        hits = 0
        for _ in range(40):
            angles = tuple(rng.uniform(0, 2 * math.pi, int(rng.integers(1, 20))))
            sensors = RaySensors(plant, SensorParams(angles_rad=angles), height_offset_m=float(rng.choice([0.0, 0.07])))
            x = make_state(
                pos_m=rng.uniform((0.5, 0.5, 0.2), (9.5, 9.5, 2.8)),
                euler_rad=(*rng.uniform(-0.4, 0.4, 2), rng.uniform(-4, 4)),
            )
            plant.reset(x)
            got = sensors.true_distances(x)
            assert got.tobytes() == _reference_true_distances(sensors, x).tobytes()
            hits += int(np.sum(got < MAX_RANGE_M))
        assert hits > 20
