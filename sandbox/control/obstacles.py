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

#: `MapHalfSpaces.closest` and `rows` in C, one call per solve instead of some sixty numpy
#: operations on (nodes, footprints) arrays (docs/speed.md, "The limit per step"). The same
#: operations in the same order, compiled without -march=native (no fused multiply-adds), so the
#: rows equal numpy's to the last bit; ties between equally distant footprints keep their order.
ROWS_C = b"""
#include <math.h>
static double sgn(double x) { return (double)((x > 0) - (x < 0)); }

void recon_halfspace_rows(int n, const double *xy, int m, const double *c, const double *h,
                          const double *cs, const double *sn, int n_rows, double clearance,
                          double range, double inactive, double *out, double *work, int *order)
{
    for (int i = 0; i < n; i++) {
        double px = xy[2 * i], py = xy[2 * i + 1];
        double *dist = work, *nx = work + m, *ny = work + 2 * m, *qx_w = work + 3 * m, *qy_w = work + 4 * m;
        for (int j = 0; j < m; j++) {
            double co = cs[j], si = sn[j];
            double dx = px - c[2 * j], dy = py - c[2 * j + 1];
            double lx = co * dx + si * dy, ly = -si * dx + co * dy;
            double hx = h[2 * j], hy = h[2 * j + 1];
            double qx = lx < -hx ? -hx : (lx > hx ? hx : lx);
            double qy = ly < -hy ? -hy : (ly > hy ? hy : ly);
            int inside = fabs(lx) < hx && fabs(ly) < hy;
            double to_x = hx - fabs(lx), to_y = hy - fabs(ly);
            int side_x = inside && to_x <= to_y, side_y = inside && !side_x;
            if (side_x) qx = sgn(lx + (double)(lx == 0)) * hx;
            if (side_y) qy = sgn(ly + (double)(ly == 0)) * hy;
            double vx = lx - qx, vy = ly - qy;
            double d = hypot(vx, vy);
            double safe = d > 1e-12 ? d : 1.0;
            double nxl = inside ? -sgn(vx) * (double)side_x : vx / safe;
            double nyl = inside ? -sgn(vy) * (double)side_y : vy / safe;
            int edge = !inside && d <= 1e-12;
            if (edge) nxl = fabs(lx) >= hx ? sgn(lx) : 0.0;
            if (edge && nxl == 0) nyl = sgn(ly);
            double gx = co * nxl - si * nyl, gy = si * nxl + co * nyl;
            double norm = sqrt(gx * gx + gy * gy);
            if (norm < 1e-12) norm = 1e-12;
            nx[j] = gx / norm;
            ny[j] = gy / norm;
            qx_w[j] = c[2 * j] + (co * qx - si * qy);
            qy_w[j] = c[2 * j + 1] + (si * qx + co * qy);
            double mt = to_x < to_y ? to_x : to_y;
            dist[j] = inside ? -mt : d;
        }
        for (int j = 0; j < m; j++) order[j] = j;
        for (int j = 1; j < m; j++) { /* stable insertion sort of the distances */
            int o = order[j], k = j - 1;
            while (k >= 0 && dist[order[k]] > dist[o]) { order[k + 1] = order[k]; k--; }
            order[k + 1] = o;
        }
        double *row = out + (long)i * n_rows * 3;
        for (int r = 0; r < n_rows; r++) {
            if (r < m && dist[order[r]] < range) {
                int j = order[r];
                row[3 * r] = nx[j];
                row[3 * r + 1] = ny[j];
                row[3 * r + 2] = (nx[j] * qx_w[j] + ny[j] * qy_w[j]) + clearance;
            } else {
                row[3 * r] = 0.0;
                row[3 * r + 1] = 0.0;
                row[3 * r + 2] = inactive;
            }
        }
    }
}
"""
_ROWS_LIB: list = []  # [ctypes function or None], filled on first use


def _compiled_rows():
    """The compiled `ROWS_C` (cached on disk with the NMPC's stage functions), or None without a
    C compiler (numpy then)."""
    if not _ROWS_LIB:
        import ctypes

        from sandbox.control.nmpc_solvers import compiled_source, compiler_available

        fn = None
        if compiler_available():
            try:
                path, _ = compiled_source("recon_halfspace_rows", ROWS_C, None, ("-O2",))
                fn = ctypes.CDLL(str(path)).recon_halfspace_rows
                vp, ci, cd = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
                fn.argtypes = [ci, vp, ci, vp, vp, vp, vp, ci, cd, cd, cd, vp, vp, vp]
                fn.restype = None
            except (RuntimeError, OSError):
                fn = None
        _ROWS_LIB.append(fn)
    return _ROWS_LIB[0]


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

    def __init__(
        self,
        footprints: Sequence[Footprint],
        n_rows: int,
        clearance_m: float,
        range_m: float,
        compiled: bool | None = None,
    ):
        self.footprints = list(footprints)
        self.n_rows, self.clearance_m, self.range_m = int(n_rows), float(clearance_m), float(range_m)
        # compiled: `rows` through ROWS_C (None: when a C compiler is found; False: numpy only)
        self._fast = None
        if self.footprints:
            self._c = np.array([f.center_xy for f in self.footprints], float)  # (m, 2)
            self._h = np.array([f.half_xy for f in self.footprints], float)
            yaw = np.array([f.yaw_rad for f in self.footprints], float)
            self._cos, self._sin = np.cos(yaw), np.sin(yaw)
            if compiled is not False:
                self._fast = _compiled_rows()
                if compiled and self._fast is None:
                    raise RuntimeError("MapHalfSpaces(compiled=True) needs a C compiler (CC or gcc on PATH)")
                m = len(self.footprints)
                self._work, self._order = np.zeros(5 * m), np.zeros(m, dtype=np.intc)
                # the fixed arrays' addresses, taken once (ROWS_C's arguments after the points)
                self._addr = [a.ctypes.data for a in (self._c, self._h, self._cos, self._sin, self._work, self._order)]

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
        xy = np.ascontiguousarray(xy, dtype=float).reshape(-1, 2)
        if self._fast is not None:
            out = np.empty((len(xy), self.n_rows, 3))
            c, h, cs, sn, work, order = self._addr
            self._fast(
                len(xy),
                xy.ctypes.data,
                len(self.footprints),
                c,
                h,
                cs,
                sn,
                self.n_rows,
                self.clearance_m,
                self.range_m,
                INACTIVE_B_M,
                out.ctypes.data,
                work,
                order,
            )
            return out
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
