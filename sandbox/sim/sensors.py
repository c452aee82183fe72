"""Horizontal distance rays from the drone's centre (the paper's N_d range sensors).

Ray i leaves o = p + (0, 0, height_offset_m) along the world heading alpha_i + psi,

    d_i = min{ s in [0, r_max] : o + s (cos(alpha_i + psi), sin(alpha_i + psi), 0) hits an obstacle },

and d_i = r_max (sensors.max_range_m) when nothing is hit. Choice: the rays stay horizontal in
the world whatever the roll and pitch (as if the sensors were on a gimbal), so that they never
see the floor and match the distance law (4), which uses only the heading alpha_i + psi.

The drone never sees itself: its collision shape is in its own collision group
(sandbox.sim.plant.DRONE_COLLISION_GROUP) and the rays are cast with a collision filter mask
that leaves that group out. (Bullet also ignores a ray that starts inside a convex shape, but
with a height offset or a tilt the ray may start outside the thin cylinder and cross its rim.)

Optional corruption, seeded (numpy Generator from `seed`): Gaussian noise of std noise_std_m on
readings that hit something (a miss stays r_max), then clipping to [0, r_max], then dropout:
with probability dropout_prob a reading is lost and reported as r_max.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from sandbox.model.layout import S
from sandbox.params import SensorParams
from sandbox.sim.plant import DRONE_COLLISION_GROUP, Plant

#: Every collision group except the drone's.
_RAY_MASK = ~DRONE_COLLISION_GROUP
#: np.clip's ufunc (np.clip checks its arguments in Python first, at several times the cost).
_clip = (getattr(np, "_core", None) or np.core).umath.clip


class RaySensors:
    """N_d horizontal rays at body angles sensors.angles_rad, read with one rayTestBatch.

    Parameters
    ----------
    plant : Plant
        The world the rays are cast in; the drone's own shape is masked out.
    sensors : SensorParams
        Ray angles, range, noise and dropout (validated).
    seed : int
        Seed of the noise and dropout generator.
    height_offset_m : float
        Height of the rays' origin above the drone's centre, in m.
    """

    def __init__(self, plant: Plant, sensors: SensorParams, seed: int = 0, height_offset_m: float = 0.0):
        sensors.validate()
        self.plant = plant
        self.sensors = sensors
        self.angles_rad = np.asarray(sensors.angles_rad, dtype=float)
        self.max_range_m = float(sensors.max_range_m)
        self.height_offset_m = float(height_offset_m)
        self.rng = np.random.default_rng(seed)

    @property
    def n_rays(self) -> int:
        """Number of rays, N_d."""
        return self.angles_rad.size

    def headings_rad(self, psi_rad: float) -> np.ndarray:
        """World heading of each ray for drone yaw psi_rad."""
        return self.angles_rad + psi_rad

    def true_distances(self, state: np.ndarray | None = None) -> np.ndarray:
        """Noise-free distances (N_d,) in m from the drone's pose; r_max on a miss.

        Parameters
        ----------
        state : numpy.ndarray, optional
            The plant's current 12-state (layout S) if the caller has just read it (as
            `Simulation.step` has), so it is not read from PyBullet a second time; default
            `plant.state()`. Only its position and yaw are used.
        """
        x = self.plant.state() if state is None else state
        # o = p + (0, 0, h) and each end o + r_max (cos, sin, 0), on Python floats: the same IEEE
        # operations NumPy's broadcast did (x + 0.0 included), one list per ray for rayTestBatch
        ox, oy, oz = float(x[0]) + 0.0, float(x[1]) + 0.0, float(x[2]) + self.height_offset_m
        heading = self.angles_rad + x[S.PSI]
        r_max = self.max_range_m
        start = [ox, oy, oz]
        oz_end = oz + r_max * 0.0
        ends = [
            [ox + r_max * c, oy + r_max * s, oz_end]
            for c, s in zip(np.cos(heading).tolist(), np.sin(heading).tolist(), strict=True)
        ]
        hits = p.rayTestBatch(
            [start] * self.n_rays, ends, collisionFilterMask=_RAY_MASK, physicsClientId=self.plant.client
        )
        fractions = np.array([h[2] if h[0] >= 0 else 1.0 for h in hits])
        return fractions * r_max

    def read(self, state: np.ndarray | None = None) -> np.ndarray:
        """Readings (N_d,) in m: true distances with the seeded noise and dropout of SensorParams.

        `state`: as in `true_distances` (the plant's current state, if just read).
        """
        d = self.true_distances(state)
        hit = d < self.max_range_m
        noise = self.rng.normal(0.0, 1.0, self.n_rays) * self.sensors.noise_std_m
        lost = self.rng.random(self.n_rays) < self.sensors.dropout_prob
        d = _clip(np.where(hit, d + noise, d), 0.0, self.max_range_m)
        return np.where(lost, self.max_range_m, d)
