"""An optimal control problem described once, as typed data (after acados' template).

    min   sum_{k=0}^{N-1} w ( ||z_k||_Q^2 + ||u_k - u_ref||_R^2 + rho . s_{k+1} ) + ||z_N||_Qf^2
          (the whole times `scale`, a constant that moves no minimiser)
    s.t.  z_0 = measured,   z_{k+1} = F(z_k, u_k, q)
          z_lo <= z_k <= z_hi (hard, nodes 1..N),   u_lo <= u_k <= u_hi (hard)
          lower_j - s_j <= z_k[index_j] <= upper_j + s_j,  s >= 0  (soft, nodes 1..N)
          n_kj . (x_k, y_k) + h_kj >= b_kj,  h >= 0        (soft half-spaces, nodes 1..N, per solve)

The description has three parts, each its own object: `OCPModel` (the stage function F, the
sizes, the stage parameter layout, the rays), `OCPCost` (weights, reference, stage factor and
scale) and `OCPConstraints` (hard boxes and `SoftBounds`). A solver backend is built from an
`OCP` and its own options; the NMPC's problem is built by `sandbox.control.ocp.nmpc_ocp`, the
kinematic planner's by `sandbox.model.kinematic.kinematic_ocp`.

The half-spaces (`HalfSpaceRows`) are the one part that changes from solve to solve and from
node to node: a backend takes their data, an array laid out by `HalfSpaceRows` (N, n_rows, 3) of
[n_x, n_y, b], beside zeta_0 and q. Their number per node is fixed by the problem's shape;
unused rows are inactive (n = 0, b = INACTIVE_B_M).

`DecisionLayout` names the pieces of a transcribed decision vector w = [vec Z, vec U, vec S].
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from sandbox.model.layout import StageParamLayout

#: The paper's sampling step Ts, s: the stage weights are scaled by dt / Ts (docs/paper.md#d9-discretisation)
PAPER_STEP_S = 1e-3
#: Default margin kept above the ray distance bound d_min, m (NMPCSettings.d_backoff_m)
D_BACKOFF_M = 0.02
#: Default exact-penalty weight of the soft iota bounds (NMPCSettings.slack_weight_iota)
SLACK_WEIGHT_IOTA = 1e5


def objective_scale(horizon_s: float, dt_s: float, paper_step_s: float, kind: str) -> float:
    """The factor the objective is multiplied by: 1 / (N w^2) ("per-node") or 1 / (horizon / Ts)
    ("per-ms"), with w = dt / Ts (docs/calibration.md section 2)."""
    per_ms = horizon_s / paper_step_s
    return 1.0 / {"per-node": per_ms * (dt_s / paper_step_s), "per-ms": per_ms}[kind]


@dataclass(frozen=True)
class FrozenRays:
    """Ray distances whose heading is frozen over the horizon: d is an exact function of the
    planar position, `d_i = d_i0 - [cos, sin](alpha_i + psi_ray) . (p - p_0)` (equation (4))."""

    index: np.ndarray  # state indices of d
    angles_rad: np.ndarray  # alpha_i, body frame
    x_index: int  # state indices of the planar position
    y_index: int


@dataclass(frozen=True)
class OCPModel:
    """The stage dynamics z_{k+1} = F(z_k, u_k, q) on N intervals of dt_s seconds."""

    F: ca.Function  # (zeta, u, q) -> zeta_next (RK4)
    nz: int
    nu: int
    N: int
    dt_s: float
    params: StageParamLayout  # the layout of q
    rays: FrozenRays | None = None  # None: d kept as states (ray heading from the state), or no rays
    f: ca.Function | None = None  # (zeta, u, q) -> zeta_dot, for the IPOPT Hessian variants
    xi_dot: ca.Function | None = None  # (xy, xi, q) -> xi_dot, the heat law alone (ditto)
    xi_index: slice | None = None  # where xi sits in zeta
    x_index: int = 0
    y_index: int = 1
    #: (zeta, u, q) -> (zeta_next, dF/dzeta, dF/du) built from F's structure (MX), or None: the
    #: backends differentiate F themselves (sandbox/control/ocp.py, heat_form "mapped")
    linearisation: ca.Function | None = None
    #: (zeta, u, q) -> (xi_next (n,), dxi_next/dxi (n,), dxi_next/diota (12, n), dxi_next/du (nu, n)):
    #: each heat's row of the linearised dynamics alone (heat_form "mapped"; None otherwise)
    heat_rows: ca.Function | None = None


@dataclass(frozen=True)
class OCPCost:
    """Diagonal quadratic weights in the paper's units; `scale` multiplies the whole objective."""

    q: np.ndarray  # diag Q (nz,)
    qf: np.ndarray  # diag Q_f (nz,)
    r: np.ndarray  # diag R (nu,)
    u_ref: np.ndarray  # (nu,)
    stage_factor: float  # w = dt / Ts
    scale: float

    def plan_cost(self, Z: np.ndarray, U: np.ndarray, S: np.ndarray, rho: np.ndarray) -> float:
        """The unscaled cost of a plan Z (nz, N+1), U (nu, N), slacks S (n_soft, N)."""
        dU = U - self.u_ref[:, None]
        stage = float(np.sum(self.q[:, None] * Z[:, :-1] ** 2) + np.sum(self.r[:, None] * dU**2))
        slack = float(np.sum(rho[:, None] * S))
        return self.stage_factor * (stage + slack) + float(np.sum(self.qf * Z[:, -1] ** 2))


@dataclass(frozen=True)
class SoftBounds:
    """Soft state bounds lower_j <= z[index_j] <= upper_j (+-inf: none), penalty weight_j . s_j.

    `group` names the group each bound belongs to (position, velocity, rays, heats, ...): a
    backend may give a group one shared slack (the same OCP while no soft bound is broken)."""

    index: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    weight: np.ndarray
    group: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.index)

    def group_ids(self, shared: bool) -> np.ndarray:
        """The slack of each bound: one per group in order of appearance (shared), else one each."""
        if not shared:
            return np.arange(len(self.index))
        order = list(dict.fromkeys(self.group))
        return np.array([order.index(g) for g in self.group], dtype=int)

    def violations(self, Z: np.ndarray) -> np.ndarray:
        """The smallest slacks (n_soft, N) of a plan Z (nz, N+1): its violations at nodes 1..N."""
        Zs = Z[self.index, 1:]
        return np.maximum(0.0, np.maximum(self.lower[:, None] - Zs, Zs - self.upper[:, None]))


#: the offset of an inactive half-space row, m: 0 . p >= -1 holds everywhere (slack 0)
INACTIVE_B_M = -1.0


@dataclass(frozen=True)
class HalfSpaceRows:
    """Soft planar half-spaces on the predicted position, set per solve and per node:

        n_x[k, j] x_k + n_y[k, j] y_k + h_kj >= b[k, j],   h >= 0,   penalty weight . h

    at nodes k = 1..N, j = 0..n_rows-1. The data of one solve is an array (N, n_rows, 3) of
    [n_x, n_y (unit normal or 0), b (m)], row k-1 for node k (`empty` gives all-inactive rows).
    """

    n_rows: int
    weight: float  # exact-penalty weight per metre of violation
    x_index: int = 0
    y_index: int = 1

    def __post_init__(self):
        if not (isinstance(self.n_rows, int) and self.n_rows >= 1):
            raise ValueError(f"HalfSpaceRows.n_rows must be an integer >= 1, got {self.n_rows!r}")
        if not (np.isfinite(self.weight) and self.weight >= 0):
            raise ValueError(f"HalfSpaceRows.weight must be a finite number >= 0, got {self.weight!r}")

    def empty(self, N: int) -> np.ndarray:
        """All rows inactive: (N, n_rows, 3) with n = 0, b = INACTIVE_B_M."""
        rows = np.zeros((N, self.n_rows, 3))
        rows[:, :, 2] = INACTIVE_B_M
        return rows

    def check(self, rows, N: int) -> np.ndarray:
        """`rows` as a finite float array (N, n_rows, 3); None: all inactive. ValueError otherwise."""
        if rows is None:
            return self.empty(N)
        a = np.asarray(rows, dtype=float)
        if a.shape != (N, self.n_rows, 3):
            raise ValueError(f"half-space rows must have shape (N, n_rows, 3) = {(N, self.n_rows, 3)}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("half-space rows must be finite (inactive rows: n = 0, b = INACTIVE_B_M)")
        return a

    def violations(self, Z: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """The smallest slacks (n_rows, N) of a plan Z (nz, N+1) under `rows`."""
        x, y = Z[self.x_index, 1:], Z[self.y_index, 1:]
        lhs = rows[:, :, 0] * x[:, None] + rows[:, :, 1] * y[:, None]
        return np.maximum(0.0, rows[:, :, 2] - lhs).T


@dataclass(frozen=True)
class OCPConstraints:
    """Hard boxes (states at nodes 1..N, inputs at 0..N-1), the soft state bounds and the
    per-solve half-spaces (None: none). The slacks S of a plan are those of `soft`, then those
    of the half-spaces (n_slack rows)."""

    z_lo: np.ndarray  # (nz,), -inf where none (and at the soft bounds' entries)
    z_hi: np.ndarray
    u_lo: np.ndarray  # (nu,)
    u_hi: np.ndarray
    soft: SoftBounds
    halfspaces: HalfSpaceRows | None = None

    @property
    def n_halfspaces(self) -> int:
        """Obstacle half-space rows per node (0 without obstacle rows)."""
        return 0 if self.halfspaces is None else self.halfspaces.n_rows

    @property
    def n_slack(self) -> int:
        """Rows of a plan's slacks S: the soft bounds', then the half-spaces'."""
        return len(self.soft) + self.n_halfspaces

    def slack_weights(self) -> np.ndarray:
        """The penalty weight of each slack row (n_slack,)."""
        return np.concatenate(
            [self.soft.weight, np.full(self.n_halfspaces, 0.0 if self.halfspaces is None else self.halfspaces.weight)]
        )

    def violations(self, Z: np.ndarray, rows: np.ndarray | None) -> np.ndarray:
        """The smallest slacks (n_slack, N) of a plan: soft bounds, then half-spaces."""
        v = self.soft.violations(Z)
        if self.halfspaces is None:
            return v
        return np.vstack([v, self.halfspaces.violations(Z, self.halfspaces.check(rows, Z.shape[1] - 1))])


@dataclass(frozen=True)
class OCP:
    """model / cost / constraints: everything a backend needs to solve the problem."""

    model: OCPModel
    cost: OCPCost
    constraints: OCPConstraints

    def __post_init__(self) -> None:
        """Refuse a description whose parts do not fit together, saying which part to fix."""
        m, c, k = self.model, self.cost, self.constraints
        sizes = {
            "cost.q": (c.q, m.nz),
            "cost.qf": (c.qf, m.nz),
            "cost.r": (c.r, m.nu),
            "cost.u_ref": (c.u_ref, m.nu),
            "constraints.z_lo": (k.z_lo, m.nz),
            "constraints.z_hi": (k.z_hi, m.nz),
            "constraints.u_lo": (k.u_lo, m.nu),
            "constraints.u_hi": (k.u_hi, m.nu),
        }
        n_soft = len(k.soft.index)
        for name in ("lower", "upper", "weight", "group"):
            sizes[f"constraints.soft.{name}"] = (getattr(k.soft, name), n_soft)
        for name, (arr, n) in sizes.items():
            if len(arr) != n:
                raise ValueError(f"OCP: {name} has {len(arr)} entries, the model needs {n}")
        if n_soft and (k.soft.index.min() < 0 or k.soft.index.max() >= m.nz):
            raise ValueError(f"OCP: constraints.soft.index must lie in 0..{m.nz - 1}, got {k.soft.index.tolist()}")
        for name, lo, hi in (("z", k.z_lo, k.z_hi), ("u", k.u_lo, k.u_hi), ("soft", k.soft.lower, k.soft.upper)):
            bad = np.flatnonzero(np.asarray(lo) > np.asarray(hi))
            if bad.size:
                raise ValueError(f"OCP: constraints {name} lower bound above the upper one at entries {bad.tolist()}")
        if k.halfspaces is not None and not {k.halfspaces.x_index, k.halfspaces.y_index} <= set(range(m.nz)):
            raise ValueError(f"OCP: constraints.halfspaces x_index, y_index must lie in 0..{m.nz - 1}")
        if np.any(k.soft.weight < 0) or np.any(c.q < 0) or np.any(c.qf < 0) or np.any(c.r < 0):
            raise ValueError("OCP: the weights (cost.q, cost.qf, cost.r, constraints.soft.weight) must be >= 0")
        if not (c.scale > 0 and c.stage_factor > 0 and m.dt_s > 0 and m.N >= 1):
            raise ValueError(
                f"OCP: scale, stage_factor and dt_s must be > 0 and N >= 1, got {c.scale}, "
                f"{c.stage_factor}, {m.dt_s}, {m.N}"
            )

    @property
    def nz(self) -> int:
        """Length of the optimisation state zeta."""
        return self.model.nz

    @property
    def nu(self) -> int:
        """Length of the input u."""
        return self.model.nu

    @property
    def N(self) -> int:
        """Number of shooting intervals of the horizon."""
        return self.model.N

    def plan_cost(self, Z: np.ndarray, U: np.ndarray, S: np.ndarray) -> float:
        """The unscaled cost of a plan (paper's units); S (n_slack, N) or the soft bounds' alone."""
        w = self.constraints.slack_weights()
        return self.cost.plan_cost(Z, U, S, w[: len(S)])


@dataclass(frozen=True)
class DecisionLayout:
    """w = [vec Z (nz, N+1), vec U (nu, N), vec S (n_soft, N)], each block column-major."""

    nz: int
    nu: int
    n_soft: int
    N: int

    @property
    def size(self) -> int:
        """Length of the decision vector w."""
        return self.nz * (self.N + 1) + (self.nu + self.n_soft) * self.N

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Z, U, S) of w."""
        a = self.nz * (self.N + 1)
        b = a + self.nu * self.N
        return (
            w[:a].reshape((self.nz, self.N + 1), order="F"),
            w[a:b].reshape((self.nu, self.N), order="F"),
            w[b:].reshape((self.n_soft, self.N), order="F"),
        )

    def pack(self, Z, U, S) -> np.ndarray:
        """w of (Z, U, S)."""
        return np.concatenate([Z.ravel("F"), U.ravel("F"), S.ravel("F")])

    def symbols(self) -> tuple[ca.MX, ca.MX, ca.MX, ca.MX]:
        """(w, Z, U, S) as casadi symbols, w stacked in this layout."""
        Z = ca.MX.sym("zeta", self.nz, self.N + 1)
        U = ca.MX.sym("u", self.nu, self.N)
        S = ca.MX.sym("s", self.n_soft, self.N)
        return ca.vertcat(ca.vec(Z), ca.vec(U), ca.vec(S)), Z, U, S


__all__ = [
    "OCP",
    "OCPModel",
    "OCPCost",
    "OCPConstraints",
    "SoftBounds",
    "HalfSpaceRows",
    "INACTIVE_B_M",
    "FrozenRays",
    "DecisionLayout",
    "objective_scale",
    "PAPER_STEP_S",
    "D_BACKOFF_M",
    "SLACK_WEIGHT_IOTA",
]
