"""Equations (5)-(7): the heat xi_i of each point of interest (POI).

    xi_i_dot = c ( h_inc(l_i) + h_dec(l_i, xi_i) )                                    (5)
    h_inc    = K_inc 2 r^2 l^2 sech^2(r^2 l^2),      r = 1 / l_max                    (6)
    h_dec    = -(K_dec + xi) / (2 pi sigma^2) exp(-l^2 / (2 sigma^2))                 (7)
    sigma    = sigma_min + tanh(K_sigma xi) (sigma_max - sigma_min)

l_i is the planar distance from the drone to POI i, in metres; c is the rate factor
`heat.rate_factor` (docs/paper.md#d5-heat-rate-factor, its value calibrated in docs/calibration.md;
c = 1 is the paper as printed). By default (7) is flown without its 1 / (2 pi sigma^2) factor
(`heat.gaussian_normalised = False`, docs/paper.md#the-printed-formulation-stalls). h_inc peaks at r^2 l^2 = 0.7717
(l = 8.78 m for l_max = 10 m) with value 0.8955 K_inc.

One definition serves both worlds: every function takes a backend `xp`, numpy (default) or the
casadi module, so the plant's true heat and every controller's predictor are the same lines.
Arguments broadcast: pass arrays of per-POI gains with an array of distances.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sandbox.params import HeatParams


def h_inc(l_m, k_inc, l_max_m, xp=np):
    """Heating term (6), in heat units per second (before the rate factor).

    Parameters
    ----------
    l_m : array_like or casadi expression
        Planar distance from the drone to the POI, m.
    k_inc : array_like
        K_inc, the heating gain, 1/s.
    l_max_m : array_like
        l_max, m: r = 1 / l_max; the term peaks at l = 0.8785 l_max.
    xp : module
        numpy (default) or casadi.

    Returns
    -------
    array or casadi expression
        h_inc = K_inc 2 r^2 l^2 sech^2(r^2 l^2), >= 0.
    """
    s = (l_m / l_max_m) ** 2
    return k_inc * 2.0 * s / xp.cosh(s) ** 2


def sigma(xi, k_sigma, sigma_min_m, sigma_max_m, xp=np):
    """Width of the cooling well, metres: sigma_min + tanh(K_sigma xi)(sigma_max - sigma_min).

    Parameters
    ----------
    xi : array_like or casadi expression
        The POI's heat.
    k_sigma : array_like
        K_sigma, dimensionless.
    sigma_min_m, sigma_max_m : float
        The width at xi = 0 and its limit for a hot POI, m (docs/paper.md#d6-sigma-range).
    xp : module
        numpy (default) or casadi.

    Returns
    -------
    array or casadi expression
        sigma, m, in [sigma_min_m, sigma_max_m).
    """
    return sigma_min_m + xp.tanh(k_sigma * xi) * (sigma_max_m - sigma_min_m)


def h_dec(l_m, xi, k_dec, k_sigma, heat: HeatParams, xp=np):
    """Cooling term (7) (negative), with sigma from the sigma law at this xi.

    Parameters
    ----------
    l_m : array_like or casadi expression
        Planar distance from the drone to the POI, m.
    xi : array_like or casadi expression
        The POI's heat.
    k_dec, k_sigma : array_like
        K_dec (1/s) and K_sigma of the POI.
    heat : HeatParams
        The sigma range and whether (7) is normalised by 1 / (2 pi sigma^2).
    xp : module
        numpy (default) or casadi.

    Returns
    -------
    array or casadi expression
        h_dec, heat units per second (before the rate factor); negative even at xi = 0.
    """
    sig = sigma(xi, k_sigma, heat.sigma_min_m, heat.sigma_max_m, xp)
    return h_dec_at_sigma(l_m, xi, k_dec, sig, heat.gaussian_normalised, xp)


def h_dec_at_sigma(l_m, xi, k_dec, sigma_m, normalised: bool = True, xp=np):
    """Cooling term (7) at a given sigma (the form of the paper's Fig. 4).

    Parameters
    ----------
    l_m : array_like or casadi expression
        Planar distance from the drone to the POI, m.
    xi : array_like or casadi expression
        The POI's heat.
    k_dec : array_like
        K_dec, 1/s.
    sigma_m : array_like or casadi expression
        The well's width, m.
    normalised : bool
        True: the printed law, divided by 2 pi sigma^2; False: the well without that factor.
    xp : module
        numpy (default) or casadi.

    Returns
    -------
    array or casadi expression
        -(K_dec + xi) exp(-l^2 / (2 sigma^2)), divided by 2 pi sigma^2 when `normalised`.
    """
    well = xp.exp(-(l_m**2) / (2.0 * sigma_m**2))
    if normalised:
        well = well / (2.0 * np.pi * sigma_m**2)
    return -(k_dec + xi) * well


def xi_dot(l_m, xi, k_inc, k_dec, k_sigma, l_max_m, heat: HeatParams, xp=np):
    """Heat rate (5) times the rate factor, per POI.

    Parameters
    ----------
    l_m : array_like or casadi expression
        Planar distance to each POI, in m.
    xi : array_like or casadi expression
        Heat of each POI.
    k_inc, k_dec, k_sigma, l_max_m : array_like
        Per-POI gains of (6), (7) and the sigma law; l_max_m in m.
    heat : HeatParams
        sigma range, rate factor c and whether (7) is normalised.
    xp : module
        numpy (default) or casadi.

    Returns
    -------
    array or casadi expression
        xi_dot per POI, in heat units per second.
    """
    return heat.rate_factor * (h_inc(l_m, k_inc, l_max_m, xp) + h_dec(l_m, xi, k_dec, k_sigma, heat, xp))


@dataclass(frozen=True)
class POIGains:
    """Per-POI coordinates and gains as arrays (length N_xi), the form the heat law broadcasts over."""

    xy_m: np.ndarray  # (N, 2)
    k_inc: np.ndarray
    k_dec: np.ndarray
    k_sigma: np.ndarray
    l_max_m: np.ndarray

    @property
    def n(self) -> int:
        """Number of POIs, N_xi."""
        return len(self.k_inc)


def planar_distance(pos_xy_m, poi_xy_m, xp=np):
    """l_i: planar distance from the drone at (x, y) to each POI (casadi: pass x, y symbols)."""
    if xp is np:
        return np.linalg.norm(np.asarray(poi_xy_m) - np.asarray(pos_xy_m)[:2], axis=-1)
    dx = pos_xy_m[0] - poi_xy_m[:, 0]
    dy = pos_xy_m[1] - poi_xy_m[:, 1]
    return xp.sqrt(dx**2 + dy**2 + 1e-12)  # the offset keeps the gradient finite at l = 0


def heat_rates(pos_xy_m, xi, pois: POIGains, heat: HeatParams, xp=np):
    """xi_dot for every POI from the drone's planar position.

    Parameters
    ----------
    pos_xy_m : array_like or casadi expression
        The drone's (x, y) in m (NumPy: extra entries, such as z, are ignored).
    xi : array_like or casadi expression
        Heat of each POI.
    pois : POIGains
        POI positions and gains.
    heat : HeatParams
        The shared heat-law settings.
    xp : module
        numpy (default) or casadi.

    Returns
    -------
    numpy.ndarray or casadi expression
        xi_dot, shape (N_xi,), rate factor included.
    """
    if xp is np:
        l_m = planar_distance(pos_xy_m, pois.xy_m)
    else:
        import casadi as ca

        l_m = planar_distance(pos_xy_m, ca.DM(pois.xy_m), xp)
        return xi_dot(l_m, xi, ca.DM(pois.k_inc), ca.DM(pois.k_dec), ca.DM(pois.k_sigma), ca.DM(pois.l_max_m), heat, xp)
    return xi_dot(l_m, xi, pois.k_inc, pois.k_dec, pois.k_sigma, pois.l_max_m, heat)
