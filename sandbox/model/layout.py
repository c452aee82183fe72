"""Named layouts of the drone state iota, the input u and the optimisation state zeta.

    iota = [x y z | phi theta psi | vx vy vz | phi_dot theta_dot psi_dot]    (12)
    u    = [f_z | tau_phi tau_theta tau_psi]                                  (4)
    zeta = [iota (12) | d (N_d) | xi (N_xi)]                                  (12 + N_d + N_xi)

Units: metres, radians, seconds; world frame ENU with z up; (phi, theta, psi) are ZYX
(yaw-pitch-roll) Euler angles, R = Rz(psi) Ry(theta) Rx(phi); (vx, vy, vz) are world-frame
velocities; the last three are Euler-angle rates (not body rates).

Write `x[S.VX]`, `x[POS]`, `u[U.FZ]`; never `x[6]`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np


class S(IntEnum):
    """Index of each entry of the 12-dimensional drone state iota."""

    X = 0  # m
    Y = 1  # m
    Z = 2  # m
    PHI = 3  # roll, rad
    THETA = 4  # pitch, rad
    PSI = 5  # yaw, rad
    VX = 6  # m/s, world frame
    VY = 7  # m/s
    VZ = 8  # m/s
    PHI_DOT = 9  # rad/s, Euler-angle rate
    THETA_DOT = 10  # rad/s
    PSI_DOT = 11  # rad/s


class U(IntEnum):
    """Index of each entry of the input u."""

    FZ = 0  # collective thrust along body z, N
    TAU_PHI = 1  # body torque about x_b, N m
    TAU_THETA = 2  # body torque about y_b, N m
    TAU_PSI = 3  # body torque about z_b, N m


N_STATE = len(S)
N_INPUT = len(U)

POS = slice(S.X, S.Z + 1)
EULER = slice(S.PHI, S.PSI + 1)
VEL = slice(S.VX, S.VZ + 1)
EULER_RATE = slice(S.PHI_DOT, S.PSI_DOT + 1)
TAU = slice(U.TAU_PHI, U.TAU_PSI + 1)

#: Column names with units, in layout order (used by logs and tables).
STATE_NAMES = (
    "x_m",
    "y_m",
    "z_m",
    "phi_rad",
    "theta_rad",
    "psi_rad",
    "vx_m_s",
    "vy_m_s",
    "vz_m_s",
    "phi_dot_rad_s",
    "theta_dot_rad_s",
    "psi_dot_rad_s",
)
INPUT_NAMES = ("fz_n", "tau_phi_n_m", "tau_theta_n_m", "tau_psi_n_m")


def make_state(
    pos_m=(0.0, 0.0, 0.0),
    euler_rad=(0.0, 0.0, 0.0),
    vel_m_s=(0.0, 0.0, 0.0),
    euler_rate_rad_s=(0.0, 0.0, 0.0),
) -> np.ndarray:
    """Build a 12-vector iota from its four named parts.

    Parameters
    ----------
    pos_m : sequence of 3 floats
        Position (x, y, z), m, world frame (ENU).
    euler_rad : sequence of 3 floats
        ZYX Euler angles (phi, theta, psi), rad.
    vel_m_s : sequence of 3 floats
        World-frame velocity (vx, vy, vz), m/s.
    euler_rate_rad_s : sequence of 3 floats
        Euler-angle rates, rad/s.

    Returns
    -------
    numpy.ndarray, shape (12,)
        iota in the layout S.
    """
    x = np.zeros(N_STATE)
    x[POS] = pos_m
    x[EULER] = euler_rad
    x[VEL] = vel_m_s
    x[EULER_RATE] = euler_rate_rad_s
    return x


def make_input(fz_n: float = 0.0, tau_n_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Build a 4-vector u = [f_z, tau_phi, tau_theta, tau_psi].

    Parameters
    ----------
    fz_n : float
        Collective thrust along the body z axis, N.
    tau_n_m : sequence of 3 floats
        Body torques (tau_phi, tau_theta, tau_psi), N m.

    Returns
    -------
    numpy.ndarray, shape (4,)
        u in the layout U.
    """
    u = np.zeros(N_INPUT)
    u[U.FZ] = fz_n
    u[TAU] = tau_n_m
    return u


@dataclass(frozen=True)
class ZetaLayout:
    """Where iota, d and xi sit inside the optimisation state zeta = [iota, d, xi]."""

    n_d: int
    n_xi: int

    def __post_init__(self):
        if self.n_d < 0 or self.n_xi < 0:
            raise ValueError(f"ZetaLayout needs n_d >= 0 and n_xi >= 0, got {self.n_d}, {self.n_xi}")

    @property
    def iota(self) -> slice:
        """The 12 entries of the drone's state iota (layout S), first in zeta."""
        return slice(0, N_STATE)

    @property
    def d(self) -> slice:
        """The n_d ray distances d, in m, after iota."""
        return slice(N_STATE, N_STATE + self.n_d)

    @property
    def xi(self) -> slice:
        """The n_xi heats xi, last in zeta."""
        return slice(N_STATE + self.n_d, N_STATE + self.n_d + self.n_xi)

    @property
    def size(self) -> int:
        """Length of zeta: 12 + n_d + n_xi."""
        return N_STATE + self.n_d + self.n_xi

    def pack(self, iota, d, xi) -> np.ndarray:
        """Stack (iota, d, xi) into one zeta vector, checking each part's length."""
        iota, d, xi = (np.asarray(a, dtype=float).ravel() for a in (iota, d, xi))
        for name, arr, n in (("iota", iota, N_STATE), ("d", d, self.n_d), ("xi", xi, self.n_xi)):
            if arr.size != n:
                raise ValueError(f"ZetaLayout.pack: {name} has {arr.size} entries, the layout expects {n}")
        return np.concatenate([iota, d, xi])


@dataclass(frozen=True)
class StageParamLayout:
    """The stage parameter vector q of the OCP's stage function F(zeta, u, q), per POI and ray.

        q = [x (n) | y (n) | K_inc (n) | K_dec (n) | K_sigma (n) | l_max (n) | psi_ray]

    (x, y) in m are the POIs' planar positions, the gains those of the heat law (5)-(7)
    (`sandbox.model.heat.POIGains`), psi_ray in rad the rays' heading over the horizon (the
    measured yaw when the rays are frozen, equation (4)). One builder, `pack`, for every user.
    """

    n_poi: int

    FIELDS = ("x", "y", "k_inc", "k_dec", "k_sigma", "l_max")

    def __post_init__(self):
        if self.n_poi < 0:
            raise ValueError(f"StageParamLayout needs n_poi >= 0, got {self.n_poi}")

    def block(self, name: str) -> slice:
        """The entries of one per-POI field (one of FIELDS)."""
        j = self.FIELDS.index(name)
        return slice(j * self.n_poi, (j + 1) * self.n_poi)

    @property
    def xy(self) -> slice:
        """x then y of every POI: reshaped column-major to (n, 2) it is POIGains.xy_m."""
        return slice(0, 2 * self.n_poi)

    @property
    def poi(self) -> slice:
        """The POI data (all FIELDS), without psi_ray."""
        return slice(0, len(self.FIELDS) * self.n_poi)

    @property
    def psi_ray(self) -> int:
        """Index of psi_ray, the rays' heading over the horizon in rad (the last entry)."""
        return len(self.FIELDS) * self.n_poi

    @property
    def size(self) -> int:
        """Length of q: the six per-POI fields and psi_ray."""
        return len(self.FIELDS) * self.n_poi + 1

    def pack_poi(self, gains) -> np.ndarray:
        """The POI data of `gains` (a POIGains): q without psi_ray."""
        if len(gains.k_inc) != self.n_poi:
            raise ValueError(f"StageParamLayout.pack_poi: {len(gains.k_inc)} POIs, the layout expects {self.n_poi}")
        return np.concatenate(
            [
                np.asarray(gains.xy_m, float).reshape(-1, 2).ravel("F"),
                gains.k_inc,
                gains.k_dec,
                gains.k_sigma,
                gains.l_max_m,
            ]
        ).astype(float)

    def pack(self, gains, psi_ray_rad: float) -> np.ndarray:
        """The whole q: the POI data of `gains` and the rays' heading psi_ray_rad."""
        return np.concatenate([self.pack_poi(gains), [float(psi_ray_rad)]])

    def unpack(self, q):
        """(poi_xy (n, 2), k_inc, k_dec, k_sigma, l_max, psi_ray) of q (NumPy or casadi)."""
        n = self.n_poi
        if isinstance(q, np.ndarray):
            xy = q[self.xy].reshape((n, 2), order="F")
        else:
            import casadi as ca

            xy = ca.reshape(q[self.xy], n, 2)
        return (xy, *(q[self.block(f)] for f in self.FIELDS[2:]), q[self.psi_ray])


def poi_vector(scenario) -> np.ndarray:
    """The POI data of a scenario's stage parameters (q without psi_ray); see StageParamLayout.

    Parameters
    ----------
    scenario : Scenario
        Anything with `poi_gains()` returning a POIGains.

    Returns
    -------
    ndarray (6 n_poi,)
        [x, y, K_inc, K_dec, K_sigma, l_max], each block over the POIs in file order.
    """
    gains = scenario.poi_gains()
    return StageParamLayout(gains.n).pack_poi(gains)
