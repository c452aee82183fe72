"""Half-spaces that keep the NMPC's predicted positions off the known map's obstacles.

For each node k of the horizon and each obstacle footprint (a rotated rectangle, sandbox/geometry.py)
near the previous plan's position p_k, the separating half-space at the footprint's closest point
c_k (the linearised signed distance):

    n_k . p >= n_k . c_k + clearance,    n_k = (p_k - c_k) / |p_k - c_k|

(p_k inside the footprint: n_k is the outward normal of its nearest side). The footprint lies
entirely on the other side (it is convex), so the half-space is a conservative, convex inner
approximation of the free space near p_k; it sees corners, thin walls and pillars that the
paper's four rays miss. The `n_rows` nearest footprints within `range_m` of p_k give node k's
rows; the others are inactive (HalfSpaceRows.empty). docs/safety.md has the measured figures.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sandbox.geometry import Footprint
from sandbox.model.ocp import INACTIVE_B_M


class MapHalfSpaces:
    """Rows (N, n_rows, 3) of [n_x, n_y, b] for given node positions (see the module docstring).

    Parameters
    ----------
    footprints : sequence of Footprint
        The obstacles at the flight altitude (Scenario.footprints()).
    n_rows : int
        Rows per node: the nearest footprints.
    clearance_m : float
        Distance kept from each footprint, m (collision radius or d_min, plus a margin).
    range_m : float
        Footprints farther than this from a node's position give no row at that node, m.
    """

    def __init__(self, footprints: Sequence[Footprint], n_rows: int, clearance_m: float, range_m: float):
        self.footprints = list(footprints)
        self.n_rows, self.clearance_m, self.range_m = int(n_rows), float(clearance_m), float(range_m)
        if self.footprints:
            self._c = np.array([f.center_xy for f in self.footprints], float)  # (m, 2)
            self._h = np.array([f.half_xy for f in self.footprints], float)
            yaw = np.array([f.yaw_rad for f in self.footprints], float)
            self._cos, self._sin = np.cos(yaw), np.sin(yaw)

    def closest(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(signed distance (n, m), unit normal (n, m, 2), closest boundary point (n, m, 2)) of
        points xy (n, 2) to every footprint."""
        d = np.asarray(xy, float)[:, None, :] - self._c[None]  # (n, m, 2)
        c, s = self._cos[None], self._sin[None]
        lx, ly = c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]
        hx, hy = self._h[None, :, 0], self._h[None, :, 1]
        qx, qy = np.clip(lx, -hx, hx), np.clip(ly, -hy, hy)
        inside = (np.abs(lx) < hx) & (np.abs(ly) < hy)
        # inside: the closest point is on the nearest side
        to_x, to_y = hx - np.abs(lx), hy - np.abs(ly)
        side_x = inside & (to_x <= to_y)
        side_y = inside & ~side_x
        qx = np.where(side_x, np.sign(lx + (lx == 0)) * hx, qx)
        qy = np.where(side_y, np.sign(ly + (ly == 0)) * hy, qy)
        vx, vy = lx - qx, ly - qy
        dist = np.hypot(vx, vy)
        safe = np.where(dist > 1e-12, dist, 1.0)
        nx_l = np.where(inside, -np.sign(vx) * side_x, vx / safe)
        ny_l = np.where(inside, -np.sign(vy) * side_y, vy / safe)
        # a point exactly on the boundary (dist 0, not inside): the outward normal of that side
        edge = ~inside & (dist <= 1e-12)
        nx_l = np.where(edge, np.where(np.abs(lx) >= hx, np.sign(lx), 0.0), nx_l)
        ny_l = np.where(edge & (nx_l == 0), np.sign(ly), ny_l)
        n = np.stack([c * nx_l - s * ny_l, s * nx_l + c * ny_l], axis=-1)
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        point = self._c[None] + np.stack([c * qx - s * qy, s * qx + c * qy], axis=-1)
        return np.where(inside, -np.minimum(to_x, to_y), dist), n, point

    def rows(self, xy: np.ndarray) -> np.ndarray:
        """The half-space rows (n, n_rows, 3) at the node positions xy (n, 2), nearest first."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        out = np.zeros((len(xy), self.n_rows, 3))
        out[:, :, 2] = INACTIVE_B_M
        if not self.footprints:
            return out
        dist, n, point = self.closest(xy)
        order = np.argsort(dist, axis=1)[:, : self.n_rows]
        k = np.arange(len(xy))[:, None]
        d_sel, n_sel, p_sel = dist[k, order], n[k, order], point[k, order]
        active = d_sel < self.range_m
        b = np.einsum("nri,nri->nr", n_sel, p_sel) + self.clearance_m
        m = order.shape[1]
        out[:, :m, :2] = np.where(active[..., None], n_sel, 0.0)
        out[:, :m, 2] = np.where(active, b, INACTIVE_B_M)
        return out


__all__ = ["MapHalfSpaces"]
