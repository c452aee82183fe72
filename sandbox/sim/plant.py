"""The PyBullet plant: one rigid quadrotor in a static world, driven by a body wrench.

Each physics step of dt = 1 / sim.physics_hz the held input u = [f_z, tau_phi, tau_theta,
tau_psi] (N, N m, body frame) goes through the mixer (rotor thrusts clipped to
[0, DroneParams.rotor_max_n()]) and the delivered wrench u_a is applied at the COM in the
world frame:

    F_w   = f_z,a R(eta) e3          tau_w = R(eta) tau_a

R is read at the start of each physics step. Bullet integrates Newton-Euler (gyroscopic
term omega x I omega included) with semi-implicit Euler; linear and angular damping are
set to 0, and mass and inertia are params.drone's (loaded with URDF_USE_INERTIA_FROM_FILE,
set again with changeDynamics and read back), so the plant is equation (1) up to Bullet's
first-order integration error (tests/test_plant.py measures it: it halves when dt halves).

State conversions (layout S of sandbox.model.layout):

    write:  omega_b = T(eta) eta_dot,   omega_w = R omega_b     (resetBaseVelocity)
    read:   eta from the quaternion (ZYX, psi in (-pi, pi]),
            omega_b = R^T omega_w,      eta_dot = T(eta)^-1 omega_b

Disturbances (sandbox/sim/disturbances.py; all off unless asked for, and then this path is not
taken): `step` can add a linear drag F = c (w - v) for a wind velocity w, noise on each rotor's
command, and a first-order rotor lag (`rotor_lag_s`); `command_drone` is the drone the flight
computer's mixer assumes (the rotor thrusts are A_cmd^-1 u, clipped to this plant's rotor limit,
and act through this plant's arm: a model mismatch of the arm length).

Every PyBullet call names this plant's own physicsClientId, so plants can coexist.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as p

from sandbox.model.layout import EULER, EULER_RATE, N_INPUT, N_STATE, POS, TAU, VEL, U, make_state
from sandbox.model.rotations import (
    body_rates_from_euler_rates,
    euler_from_rotation,
    quaternion_from_euler,
    rotation_rows_from_quaternion,
    rotation_zyx,
)
from sandbox.params import DroneParams, Params
from sandbox.scenario import WORLDS_DIR, Obstacle
from sandbox.sim.mixer import _SATURATION_TOL_N, Mixer

DRONE_URDF = WORLDS_DIR / "quadrotor.urdf"
#: Collision group bit of the drone; the ray sensors mask it out (sandbox.sim.sensors).
DRONE_COLLISION_GROUP = 1 << 5
#: Where the drone waits until the first reset: level, at rest, 1 m above the origin.
_PARKED_STATE = make_state(pos_m=(0.0, 0.0, 1.0))
#: Contacts are only queried after a physics step that began with the drone's bounding sphere
#: within this distance (m) of a static body's bounding box. Bullet keeps a contact point only
#: within its contact breaking threshold (0.02 m) plus the shapes' collision margins (0.04 m
#: each), and the drone covers 0.04 m in one 1/240 s step at 10 m/s, so farther away there is
#: nothing to find: the query's answer is the empty list either way (tests/test_plant.py checks
#: it against querying after every step).
CONTACT_GATE_M = 0.5

_solve1: Any
try:  # the gufunc np.linalg.solve calls (the same LAPACK dgesv), without its Python checks
    from numpy.linalg import _umath_linalg

    _solve1 = _umath_linalg.solve1
except (ImportError, AttributeError):  # pragma: no cover - a NumPy without it: the public call
    _solve1 = None


@dataclass(frozen=True)
class Contact:
    """One contact point between the drone and another body (world frame)."""

    body_id: int
    body_name: str
    position_m: tuple[float, float, float]  # on the other body
    normal_force_n: float


@dataclass
class StepReport:
    """What happened during one `Plant.step`."""

    u_applied: np.ndarray  # the wrench the rotors delivered, after saturation (N, N m)
    saturated: bool  # a rotor hit 0 or its limit (the input is held, so every step or none)
    contacts: list[Contact] = field(default_factory=list)  # after every physics step (CONTACT_GATE_M)
    t_s: float = 0.0  # plant time at the end of the step
    # mean wind drag force over the step, world frame, N (zero when no wind is applied)
    wind_force_n: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def collided(self) -> bool:
        """True when the drone touched anything during the step."""
        return bool(self.contacts)


def _rotation_into(quat, q4: np.ndarray, rot9: np.ndarray) -> tuple[float, float, float]:
    """R of a PyBullet quaternion (x, y, z, w) written into rot9 (R's nine entries, row-major; the
    Plant's preallocated buffer), and R's last column returned: the expressions of
    `rotation_rows_from_quaternion` on Python floats, each product once, the norm the same BLAS
    dot on the quaternion (q4, a buffer), so that the bits are those of the straightforward form
    (tests/test_plant.py)."""
    q4[:] = quat
    n = math.sqrt(q4.dot(q4))
    x, y, z, w = quat[0] / n, quat[1] / n, quat[2] / n, quat[3] / n
    xx, yy, zz, xy, xz, yz, xw, yw, zw = x * x, y * y, z * z, x * y, x * z, y * z, x * w, y * w, z * w
    r02, r12, r22 = 2 * (xz + yw), 2 * (yz - xw), 1 - 2 * (xx + yy)
    rot9[:] = (
        1 - 2 * (yy + zz),
        2 * (xy - zw),
        r02,
        2 * (xy + zw),
        1 - 2 * (xx + zz),
        r12,
        2 * (xz - yw),
        2 * (yz + xw),
        r22,
    )
    return r02, r12, r22


class Plant:
    """A PyBullet world with the quadrotor, an optional floor and static obstacles.

    Use it as a context manager or call `close()`. The drone starts parked at (0, 0, 1) m,
    level and at rest: call `reset(state)`.

    Parameters
    ----------
    params : Params
        Drone, bounds and clock (validated); `params.sim.physics_hz` sets the physics step.
    obstacles : sequence of Obstacle
        Static URDF bodies placed at their position and yaw.
    floor_urdf : path, optional
        A floor body; a relative path is looked up in `WORLDS_DIR` too. None: no floor.
    gui : bool
        Open the PyBullet window (one per process; needs a display).
    command_drone : DroneParams, optional
        The drone the flight computer's mixer assumes (default `params.drone`): the rotor
        thrusts are A_cmd^-1 u, applied through this plant's arm.
    rotor_lag_s : float
        First-order time constant of each rotor's thrust, s (0: the rotors respond at once).

    Raises
    ------
    FileNotFoundError
        If a URDF does not exist.
    ValueError
        If PyBullet cannot load a URDF.
    RuntimeError
        If PyBullet cannot connect, or reports another mass or inertia than `params.drone`.
    """

    def __init__(
        self,
        params: Params,
        obstacles: Sequence[Obstacle] = (),
        floor_urdf: Path | None = None,
        gui: bool = False,
        command_drone: DroneParams | None = None,
        rotor_lag_s: float = 0.0,
    ):
        params.validate(flyable=False)  # the physics of any drone, one too heavy to fly too: it falls
        self.params = params
        self.mixer = Mixer(params.drone)
        self.command_mixer = self.mixer if command_drone is None else Mixer(command_drone)
        if not (math.isfinite(rotor_lag_s) and rotor_lag_s >= 0):
            raise ValueError(f"Plant: rotor_lag_s must be a finite number >= 0 (s), got {rotor_lag_s}")
        self.rotor_lag_s = float(rotor_lag_s)
        #: Each rotor's thrust, N: the lag's state (hover thrust after every reset).
        self.rotor_thrusts_n = np.full(4, params.drone.hover_thrust_n / 4.0)
        self.dt_s = params.sim.physics_dt_s
        self.time_s = 0.0
        # step's buffers: the quaternion, R (and its flat view), R tau
        self._q4, self._rot, self._torque_w = np.empty(4), np.empty((3, 3)), np.empty(3)
        self._rot9 = self._rot.reshape(9)
        self.client = -1
        drone_urdf = _resolve(DRONE_URDF, "the quadrotor")
        floor_path = None if floor_urdf is None else _resolve(Path(floor_urdf), "floor_urdf")
        obstacle_paths = [_resolve(Path(ob.urdf), f"obstacle {i}") for i, ob in enumerate(obstacles)]

        self.client = p.connect(p.GUI if gui else p.DIRECT)
        if self.client < 0:
            raise RuntimeError(
                "Plant: could not connect to PyBullet (only one GUI per process; use gui=False for the others)"
            )
        try:
            self._build(drone_urdf, floor_path, obstacle_paths, obstacles)
        except BaseException:
            self.close()
            raise

    def _build(
        self, drone_urdf: Path, floor_path: Path | None, obstacle_paths: list[Path], obstacles: Sequence[Obstacle]
    ) -> None:
        cid = self.client
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0.0, 0.0, -self.params.drone.gravity_m_s2, physicsClientId=cid)
        p.setTimeStep(self.dt_s, physicsClientId=cid)
        p.setPhysicsEngineParameter(numSubSteps=0, physicsClientId=cid)

        self.drone_id = self._load(drone_urdf, flags=p.URDF_USE_INERTIA_FROM_FILE | p.URDF_USE_IMPLICIT_CYLINDER)
        self._set_drone_dynamics()
        p.setCollisionFilterGroupMask(self.drone_id, -1, DRONE_COLLISION_GROUP, -1, physicsClientId=cid)

        self.floor_id: int | None = None if floor_path is None else self._load(floor_path, fixed=True)
        self.obstacle_ids: list[int] = [
            self._load(path, position=ob.position_m, yaw_rad=ob.yaw_rad, fixed=True)
            for path, ob in zip(obstacle_paths, obstacles, strict=True)
        ]
        self._names = {
            i: p.getBodyInfo(i, physicsClientId=cid)[1].decode() for i in range(p.getNumBodies(physicsClientId=cid))
        }
        self.reset(_PARKED_STATE)
        self._contact_boxes = self._static_boxes(CONTACT_GATE_M)

    def _static_boxes(self, margin_m: float) -> list[tuple[float, float, float, float, float, float]]:
        """Each static link's bounding box grown by the drone's bounding radius + margin_m:
        (x_min, y_min, z_min, x_max, y_max, z_max) in m, world frame. The bodies are fixed, so
        their boxes are too. The radius bounds the drone's shape about its base position in any
        attitude (half the diagonal of its box, measured at the parked pose, plus the offset)."""
        cid = self.client
        lo, hi = (np.asarray(v) for v in p.getAABB(self.drone_id, -1, physicsClientId=cid))
        centre = np.asarray(p.getBasePositionAndOrientation(self.drone_id, physicsClientId=cid)[0])
        grow = float(np.linalg.norm(hi - lo) / 2 + np.linalg.norm((hi + lo) / 2 - centre)) + margin_m
        boxes = []
        for body in [b for b in (self.floor_id, *self.obstacle_ids) if b is not None]:
            for link in range(-1, p.getNumJoints(body, physicsClientId=cid)):
                b_lo, b_hi = p.getAABB(body, link, physicsClientId=cid)
                boxes.append((*(v - grow for v in b_lo), *(v + grow for v in b_hi)))
        return boxes

    def _near_static(self, pos) -> bool:
        """True when the drone at base position `pos` may touch a static body (see CONTACT_GATE_M)."""
        x, y, z = pos
        return any(x0 <= x <= x1 and y0 <= y <= y1 and z0 <= z <= z1 for x0, y0, z0, x1, y1, z1 in self._contact_boxes)

    # -- lifecycle ---------------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect from PyBullet; further calls but `close` raise RuntimeError."""
        if self.client >= 0:
            p.disconnect(physicsClientId=self.client)
            self.client = -1

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- state -------------------------------------------------------------------------------
    def reset(self, state, time_s: float = 0.0) -> None:
        """Put the drone at the 12-state `state` (layout S) and set the clock to time_s."""
        x = _as_vector(state, N_STATE, "Plant.reset: state", "layout S of sandbox.model.layout")
        eta = x[EULER]
        omega_w = rotation_zyx(*eta) @ body_rates_from_euler_rates(eta, x[EULER_RATE])
        cid = self._cid()
        p.resetBasePositionAndOrientation(
            self.drone_id, x[POS].tolist(), quaternion_from_euler(*eta).tolist(), physicsClientId=cid
        )
        p.resetBaseVelocity(self.drone_id, x[VEL].tolist(), omega_w.tolist(), physicsClientId=cid)
        self.time_s = float(time_s)
        self.rotor_thrusts_n = np.full(4, self.params.drone.hover_thrust_n / 4.0)

    def state(self) -> np.ndarray:
        """The drone's 12-state (layout S): position, ZYX Euler, world velocity, Euler rates."""
        cid = self._cid()
        pos, quat = p.getBasePositionAndOrientation(self.drone_id, cid)
        vel, omega_w = p.getBaseVelocity(self.drone_id, cid)
        rows = rotation_rows_from_quaternion(quat)
        phi, theta, psi = euler_from_rotation(rows).tolist()
        # eta_dot = T(eta)^-1 R^T omega_w, as model.rotations.euler_rates_from_body_rates computes
        # it: T from NumPy's cos and sin (euler_rate_matrix), the same BLAS product and LAPACK solve
        cf, sf, ct, st = float(np.cos(phi)), float(np.sin(phi)), float(np.cos(theta)), float(np.sin(theta))
        rate_matrix = np.array(((1.0, 0.0, -st), (0.0, cf, sf * ct), (0.0, -sf, cf * ct)))
        omega_b = np.array(rows).T @ np.array(omega_w)
        if _solve1 is None:
            eta_dot = np.linalg.solve(rate_matrix, omega_b)
        else:
            eta_dot = _solve1(rate_matrix, omega_b, signature="dd->d")
            if not math.isfinite(eta_dot.sum()):  # |theta| = pi/2: let the public call raise
                eta_dot = np.linalg.solve(rate_matrix, omega_b)
        x = np.array((*pos, phi, theta, psi, *vel, 0.0, 0.0, 0.0))
        x[EULER_RATE] = eta_dot
        return x

    # -- stepping ----------------------------------------------------------------------------
    def step(self, u, n_steps: int = 1, wind_m_s=None, thrust_noise_n=None) -> StepReport:
        """Hold an input for n_steps physics steps, through the rotor limits.

        Parameters
        ----------
        u : array_like
            [f_z, tau_phi, tau_theta, tau_psi] in N and N m, body frame.
        n_steps : int
            Physics steps of 1 / physics_hz s each.
        wind_m_s : array_like, optional
            World-frame wind velocity (3,) in m/s held over the steps: adds the drag
            drone.drag_coefficient_n_s_m (w - v) at every physics step. None: no drag.
        thrust_noise_n : array_like, optional
            Noise (4,) in N added to each rotor's command before the clip, held over the steps.

        Returns
        -------
        StepReport
            The wrench delivered after saturation, whether a rotor saturated, and every
            contact gathered after each physics step (queried only near a static body, where one
            can be: CONTACT_GATE_M).

        Raises
        ------
        ValueError
            If `u` is not four finite numbers or `n_steps` is not a positive integer.
        RuntimeError
            If the plant is closed.
        """
        u = _as_vector(u, N_INPUT, "Plant.step: u", "[f_z, tau_phi, tau_theta, tau_psi]")
        if int(n_steps) != n_steps or n_steps < 1:
            raise ValueError(f"Plant.step: n_steps must be a positive integer, got {n_steps}")
        cid = self._cid()
        if (
            wind_m_s is not None
            or thrust_noise_n is not None
            or self.rotor_lag_s > 0
            or self.command_mixer is not self.mixer
        ):
            return self._step_disturbed(u, int(n_steps), wind_m_s, thrust_noise_n)
        u_applied, saturated = self.mixer.apply_limits(u)
        contacts: list[Contact] = []
        fz, tau = float(u_applied[U.FZ]), u_applied[TAU]
        body, dt, boxes = self.drone_id, self.dt_s, self._contact_boxes
        get_pose, force, torque, step = (
            p.getBasePositionAndOrientation,
            p.applyExternalForce,
            p.applyExternalTorque,
            p.stepSimulation,
        )
        world, q4, rot, rot9, torque_w = p.WORLD_FRAME, self._q4, self._rot, self._rot9, self._torque_w
        matmul = np.matmul
        # The body of this loop runs 12 times a control period, so it is written out: the rotation
        # is _rotation_into (rotation_rows_from_quaternion's expressions on Python floats, its
        # norm the same BLAS dot on the quaternion); F_w = f_z R e3 is f_z times R's last column;
        # R tau stays NumPy's BLAS product (a Python sum would not reproduce its rounding), into a
        # preallocated R and result; PyBullet's arguments are passed by position (cheaper to parse);
        # the contact gate is _near_static's test inline. tests/test_plant.py holds it to the
        # straightforward form bit for bit.
        for _ in range(int(n_steps)):
            pos, quat = get_pose(body, cid)
            r02, r12, r22 = _rotation_into(quat, q4, rot9)
            matmul(rot, tau, out=torque_w)
            force(body, -1, [fz * r02, fz * r12, fz * r22], pos, world, cid)
            torque(body, -1, torque_w.tolist(), world, cid)
            step(cid)
            self.time_s += dt
            px, py, pz = pos
            for x0, y0, z0, x1, y1, z1 in boxes:
                if x0 <= px <= x1 and y0 <= py <= y1 and z0 <= pz <= z1:
                    contacts += self.contacts()
                    break
        return StepReport(u_applied=u_applied, saturated=saturated, contacts=contacts, t_s=self.time_s)

    def _step_disturbed(self, u: np.ndarray, n_steps: int, wind_m_s, thrust_noise_n) -> StepReport:
        """`step` with wind drag, rotor noise, rotor lag or a mismatched mixer (see the module
        docstring); the wrench and the drag are averaged over the steps in the report."""
        cid = self._cid()
        f_cmd = self.command_mixer.allocation_inv @ u
        if thrust_noise_n is not None:
            f_cmd = f_cmd + _as_vector(thrust_noise_n, 4, "Plant.step: thrust_noise_n", "one value per rotor, N")
        f_max = self.mixer.f_max_n
        saturated = bool(np.any(f_cmd < -_SATURATION_TOL_N) or np.any(f_cmd > f_max + _SATURATION_TOL_N))
        f_target = np.clip(f_cmd, 0.0, f_max)
        alpha = 1.0 - math.exp(-self.dt_s / self.rotor_lag_s) if self.rotor_lag_s > 0 else 1.0
        wind = None if wind_m_s is None else _as_vector(wind_m_s, 3, "Plant.step: wind_m_s", "world (x, y, z), m/s")
        drag_c = self.params.drone.drag_coefficient_n_s_m
        wrench_sum, drag_sum = np.zeros(N_INPUT), np.zeros(3)
        contacts: list[Contact] = []
        allocation, body, boxes = self.mixer.allocation, self.drone_id, self._contact_boxes
        q4, rot, rot9, torque_w = self._q4, self._rot, self._rot9, self._torque_w
        world, matmul = p.WORLD_FRAME, np.matmul
        # as in `step` (the same rotation, buffers and positional calls), with the lag, the drag
        # and the averages; tests/test_plant.py holds it to its straightforward form bit for bit
        for _ in range(n_steps):
            self.rotor_thrusts_n = self.rotor_thrusts_n + alpha * (f_target - self.rotor_thrusts_n)
            wrench = allocation @ self.rotor_thrusts_n  # Mixer.wrench without its checks
            pos, quat = p.getBasePositionAndOrientation(body, cid)
            r02, r12, r22 = _rotation_into(quat, q4, rot9)
            fz = float(wrench[U.FZ])
            force_w = [fz * r02, fz * r12, fz * r22]
            if wind is not None:
                vel = np.asarray(p.getBaseVelocity(body, cid)[0])
                drag = drag_c * (wind - vel)
                force_w = (np.asarray(force_w) + drag).tolist()
                drag_sum += drag
            matmul(rot, wrench[TAU], out=torque_w)
            p.applyExternalForce(body, -1, force_w, pos, world, cid)
            p.applyExternalTorque(body, -1, torque_w.tolist(), world, cid)
            p.stepSimulation(cid)
            self.time_s += self.dt_s
            px, py, pz = pos
            for x0, y0, z0, x1, y1, z1 in boxes:
                if x0 <= px <= x1 and y0 <= py <= y1 and z0 <= pz <= z1:
                    contacts += self.contacts()
                    break
            wrench_sum += wrench
        return StepReport(
            u_applied=wrench_sum / n_steps,
            saturated=saturated,
            contacts=contacts,
            t_s=self.time_s,
            wind_force_n=drag_sum / n_steps,
        )

    def contacts(self) -> list[Contact]:
        """Contact points of the drone after the last physics step (touching or pushing only).

        Bullet also lists points a few mm apart inside its contact margin; those with a
        positive distance and no normal force are left out.
        """
        cid = self._cid()
        found = []
        for c in p.getContactPoints(bodyA=self.drone_id, physicsClientId=cid):
            other, position_on_b, distance_m, normal_force_n = c[2], c[6], c[8], c[9]
            if distance_m <= 0.0 or normal_force_n > 0.0:
                found.append(
                    Contact(
                        body_id=other,
                        body_name=self._names.get(other, "?"),
                        position_m=tuple(position_on_b),
                        normal_force_n=float(normal_force_n),
                    )
                )
        return found

    # -- helpers -----------------------------------------------------------------------------
    def _cid(self) -> int:
        if self.client < 0:
            raise RuntimeError("Plant is closed; create a new Plant")
        return self.client

    def _load(
        self, path: Path, position=(0.0, 0.0, 0.0), yaw_rad: float = 0.0, fixed: bool = False, flags: int = 0
    ) -> int:
        try:
            return p.loadURDF(
                str(path),
                list(position),
                quaternion_from_euler(0.0, 0.0, yaw_rad).tolist(),
                useFixedBase=fixed,
                flags=flags,
                physicsClientId=self.client,
            )
        except p.error as err:
            raise ValueError(f"Plant: PyBullet could not load {path} ({err}); check that it is valid URDF") from err

    def _set_drone_dynamics(self) -> None:
        """Zero damping, and DroneParams' mass and inertia (the URDF holds the defaults).

        Setting them here lets a scenario override drone.mass_kg or drone.inertia_kg_m2; the
        read-back catches an inertia Bullet would otherwise compute from the collision shape.
        """
        drone, cid = self.params.drone, self.client
        p.changeDynamics(
            self.drone_id,
            -1,
            mass=drone.mass_kg,
            localInertiaDiagonal=list(drone.inertia_kg_m2),
            linearDamping=0.0,
            angularDamping=0.0,
            physicsClientId=cid,
        )
        info = p.getDynamicsInfo(self.drone_id, -1, physicsClientId=cid)
        mass, inertia = info[0], np.asarray(info[2])
        if not (np.isclose(mass, drone.mass_kg) and np.allclose(inertia, drone.inertia_kg_m2)):
            raise RuntimeError(
                f"Plant: PyBullet reports mass {mass} kg and inertia {tuple(inertia)} kg m^2 "
                f"for {DRONE_URDF}, not params.drone's {drone.mass_kg} and {drone.inertia_kg_m2}"
            )


def _resolve(path: Path, what: str) -> Path:
    """An absolute path to an existing URDF; a relative one is looked up in WORLDS_DIR too."""
    for candidate in (path, WORLDS_DIR / path):
        if candidate.is_file():
            return candidate.resolve()
    raise FileNotFoundError(
        f"Plant: URDF for {what} not found: {path} (looked in the working directory and in {WORLDS_DIR})"
    )


def _as_vector(value, n: int, what: str, layout: str) -> np.ndarray:
    x = np.asarray(value, dtype=float).ravel()
    if x.size != n:
        raise ValueError(f"{what} needs {n} entries ({layout}), got {x.size}")
    if not np.isfinite(x).all():
        raise ValueError(f"{what} has non-finite entries: {x}")
    return x
