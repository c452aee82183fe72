"""The true heat of every POI, integrated from the plant's position.

Between two control instants the drone moves from a to b; the field integrates (5) with one
RK4 step over the period, the position taken on the straight segment a -> b at each stage,
then clips to [0, xi_max] (default 10 of docs/deviations.md). The law is `model.heat`'s,
so the plant and every predictor share it.

`step` evaluates the law's pieces that do not depend on the heat (the distances l_i, -l_i^2 and
the heating term h_inc) once for the three points RK4 visits (start, midpoint twice, end), and the
cooling term at each stage from constants the field computes once (-K_dec, sigma_max - sigma_min,
2 pi), composing them as `model.heat.xi_dot` does: the same IEEE operations on the same numbers,
in the same order, as four `heat_rates` calls (tests/test_loop_golden.py holds them equal bit for
bit over a seeded family of layouts and settings), at about a third of the NumPy calls. Why each
rewrite keeps the bits: x**2 is NumPy's square x*x; -(a + b) is (-a) - b (round to nearest is
symmetric); the transcendental functions (cosh, tanh, exp) stay NumPy's own ufuncs on arrays,
because NumPy's SIMD versions and the C library's `math` ones may differ in the last bit; the
clip is the `np.clip` ufunc without its Python wrapper.
"""

from __future__ import annotations

import numpy as np

from sandbox.model.heat import POIGains, heat_rates
from sandbox.params import HeatParams

#: np.clip's ufunc (np.clip checks its arguments in Python first, at several times the cost).
_clip = (getattr(np, "_core", None) or np.core).umath.clip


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
        # the per-stage constants of (7) and the sigma law, as model.heat computes them; the
        # scalars as arrays of N equal entries (the same products and sums element by element,
        # and an array operand is cheaper for NumPy than a Python float to convert every call)
        n = pois.n
        self._neg_k_dec = -np.asarray(pois.k_dec, dtype=float)
        self._k_sigma = np.asarray(pois.k_sigma, dtype=float)
        self._sigma_min_m = np.full(n, heat.sigma_min_m)
        self._sigma_span_m = np.full(n, heat.sigma_max_m - heat.sigma_min_m)
        self._two_pi = np.full(n, 2.0 * np.pi)
        self._two = np.full(n, 2.0)
        self._rate_factor = np.full(n, heat.rate_factor)
        xy = np.asarray(pois.xy_m, dtype=float)
        self._poi_x, self._poi_y = xy[:, 0].copy(), xy[:, 1].copy()
        self._l_max_m = np.asarray(pois.l_max_m, dtype=float)
        self._two_k_inc = np.asarray(pois.k_inc, dtype=float) * 2.0

    def rates(self, pos_xy_m, xi=None) -> np.ndarray:
        """xi_dot at a planar position (heat units per second, rate factor included)."""
        return heat_rates(np.asarray(pos_xy_m, dtype=float)[:2], self.xi if xi is None else xi, self.pois, self.heat)

    def step(self, xy_from_m, xy_to_m, dt_s: float) -> np.ndarray:
        """Advance by dt_s while the drone flies from xy_from_m to xy_to_m; returns the new heat."""
        ax, ay = float(xy_from_m[0]), float(xy_from_m[1])
        bx, by = float(xy_to_m[0]), float(xy_to_m[1])
        heat = self.heat
        # rows: a, mid = 0.5 (a + b), b; l as model.heat.planar_distance computes it (np.linalg.norm
        # over (x, y): sqrt(dx*dx + dy*dy)), for the three points at once
        dx = self._poi_x - np.array(((ax,), (0.5 * (ax + bx),), (bx,)))
        dy = self._poi_y - np.array(((ay,), (0.5 * (ay + by),), (by,)))
        l_m = np.sqrt(dx * dx + dy * dy)
        r2 = l_m / self._l_max_m
        r2 *= r2  # model.heat.h_inc's s = (l / l_max)**2
        cosh_r2 = np.cosh(r2)
        heating = self._two_k_inc * r2 / (cosh_r2 * cosh_r2)  # K_inc 2 s / cosh(s)**2
        neg_l2 = -(l_m * l_m)  # h_dec_at_sigma's -(l_m**2), once per point
        s_min, span, k_sigma, neg_k_dec = self._sigma_min_m, self._sigma_span_m, self._k_sigma, self._neg_k_dec
        c, normalised, two_pi, two = self._rate_factor, heat.gaussian_normalised, self._two_pi, self._two
        tanh, exp = np.tanh, np.exp

        def rates(row: int, xi: np.ndarray) -> np.ndarray:  # model.heat.xi_dot, h_inc reused
            sig = s_min + tanh(k_sigma * xi) * span  # model.heat.sigma
            sig2 = sig * sig
            well = exp(neg_l2[row] / (two * sig2))  # model.heat.h_dec_at_sigma
            if normalised:
                well = well / (two_pi * sig2)
            return c * (heating[row] + (neg_k_dec - xi) * well)

        xi = self.xi
        k1 = rates(0, xi)
        k2 = rates(1, xi + dt_s / 2 * k1)
        k3 = rates(1, xi + dt_s / 2 * k2)
        k4 = rates(2, xi + dt_s * k3)
        self.xi = _clip(xi + dt_s / 6 * (k1 + two * k2 + two * k3 + k4), 0.0, heat.xi_max)
        return self.xi.copy()
