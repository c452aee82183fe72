"""The true heat of every POI, integrated from the plant's position.

Between two control instants the drone moves from a to b; the field integrates (5) with one
RK4 step over the period, the position taken on the straight segment a -> b at each stage,
then clips to [0, xi_max] (default 10 of docs/deviations.md). The law is `model.heat`'s,
so the plant and every predictor share it.

`step` evaluates the law's pieces that do not depend on the heat (the distances l_i and the
heating term h_inc) once for the three points RK4 visits (start, midpoint twice, end) and the
cooling term at each stage, composing them as `model.heat.xi_dot` does: the same operations on
the same numbers as four `heat_rates` calls (tests/test_loop_golden.py holds them equal bit for
bit), at about half the NumPy calls.
"""

from __future__ import annotations

import numpy as np

from sandbox.model.heat import POIGains, h_dec, h_inc, heat_rates
from sandbox.params import HeatParams


class HeatField:
    """The true heat xi of every POI, advanced along the flown path (the plant side of (5)).

    Parameters
    ----------
    pois : POIGains
        Positions and gains of the N_xi POIs.
    heat : HeatParams
        The shared heat-law settings (sigma range, xi_max, rate factor, normalisation).
    xi0 : array_like
        Initial heat, one entry per POI; clipped to [0, xi_max].

    Raises
    ------
    ValueError
        If `xi0` does not have one entry per POI.
    """

    def __init__(self, pois: POIGains, heat: HeatParams, xi0):
        xi0 = np.asarray(xi0, dtype=float).ravel()
        if xi0.size != pois.n:
            raise ValueError(f"HeatField: xi0 has {xi0.size} entries but there are {pois.n} POIs")
        self.pois, self.heat = pois, heat
        self.xi = np.clip(xi0, 0.0, heat.xi_max)

    def rates(self, pos_xy_m, xi=None) -> np.ndarray:
        """xi_dot at a planar position (heat units per second, rate factor included)."""
        return heat_rates(np.asarray(pos_xy_m, dtype=float)[:2], self.xi if xi is None else xi, self.pois, self.heat)

    def step(self, xy_from_m, xy_to_m, dt_s: float) -> np.ndarray:
        """Advance by dt_s while the drone flies from xy_from_m to xy_to_m; returns the new heat."""
        a = np.asarray(xy_from_m, dtype=float)[:2]
        b = np.asarray(xy_to_m, dtype=float)[:2]
        mid = 0.5 * (a + b)
        pois, heat = self.pois, self.heat
        # rows: a, mid, b. l as model.heat.planar_distance computes it, for three points at once
        l_m = np.linalg.norm(pois.xy_m - np.stack([a, mid, b])[:, None, :], axis=-1)
        heating = h_inc(l_m, pois.k_inc, pois.l_max_m)

        def rates(row: int, xi: np.ndarray) -> np.ndarray:  # model.heat.xi_dot, h_inc reused
            return heat.rate_factor * (heating[row] + h_dec(l_m[row], xi, pois.k_dec, pois.k_sigma, heat))

        xi = self.xi
        k1 = rates(0, xi)
        k2 = rates(1, xi + dt_s / 2 * k1)
        k3 = rates(1, xi + dt_s / 2 * k2)
        k4 = rates(2, xi + dt_s * k3)
        self.xi = np.clip(xi + dt_s / 6 * (k1 + 2 * k2 + 2 * k3 + k4), 0.0, heat.xi_max)
        return self.xi.copy()
