"""The NMPC of Marcellini et al. (ICUAS 2023): the optimal control problem (2)-(7) in CasADi.

The problem, as the paper states it, on a coarse grid (docs/calibration.md, docs/paper.md#d9-discretisation):

    min   sum_{k=0}^{N-1} w ( ||zeta_k - zeta_ref||_Q^2 + ||u_k - u_ref||_R^2 ) + ||zeta_N - zeta_ref||_Qf^2
          + sum_{k=1}^{N} w rho . s_k                                        (exact penalty, L1)
    s.t.  zeta_0 = measured [iota, d, xi]                                    (2)
          zeta_{k+1} = RK4(f_zeta, zeta_k, u_k, dt)                          (1), (4), (5)-(7)
          zeta_min - s_k <= zeta_k <= zeta_max + s_k,  s_k >= 0               soft: xi, d (and iota)
          u_min <= u_k <= u_max                                               hard

    zeta = [iota (12), d (N_d), xi (N_xi)],  zeta_ref = 0,  u_ref = [m g, 0, 0, 0]
    w = dt / Ts  (Ts = 1 ms): the stage weights are scaled by the step length, so the coarse sum
    approximates the paper's sum over 1500 steps of 1 ms and the stage/terminal balance is kept.

The whole objective is divided by N w^2 (= horizon / Ts times dt / Ts = 1500 x 50) before it
reaches the solver (`objective_scale = "per-node"`): a constant factor that moves no minimiser
but sets what the solver's tolerances mean (docs/calibration.md section 2, docs/speed.md). The
older division by horizon / Ts alone is `objective_scale = "per-ms"`. Every reported cost
(`info.extra["J"]`, `"objective"`) is in the paper's own units (unscaled Q, R).

Solvers (`NMPCSettings.solver`, docs/speed.md): "rti-hpipm-direct" (default) is a real-time
iteration: one SQP step per control period on the stage-structured QP, linearised at the shifted
previous plan and solved by HPIPM called directly (sandbox/control/hpipm_solver.py; "rti-hpipm"
is the same through CasADi's conic layer, sandbox/control/nmpc_solvers.py); "ipopt" solves the
full NLP to convergence every step and is the reference.

The problem is described once (`sandbox.control.ocp.nmpc_ocp`: an `OCP` of sandbox/model/ocp.py)
and solved by a backend built from that description (docs/nmpc.md), once per problem shape;
each step only changes zeta_0 and the stage parameters q = [POI data, psi_ray]. Warm start: the
previous solution, primal and dual, shifted by one step. Every solve returns a `SolveResult`
whose status becomes `info.status`; on failure the controller falls back to the shifted previous
plan, then to the hover input, and counts the failure. An unexpected exception (a bug) is
recorded with its traceback, or re-raised with `NMPCSettings.debug`.

Module layout (plain banners): settings and presets; the controller, whose `_build` reads
description -> backend, and whose `act` reads solve -> post-process.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
import types
from dataclasses import dataclass, field
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import casadi as ca
import numpy as np

from sandbox.control.base import ControllerInfo, Observation
from sandbox.control.ipopt_backend import IpoptBackend, IpoptOptions
from sandbox.control.nmpc_solvers import PlanCheck, RTIBase, RTISolver, compiler_available
from sandbox.control.obstacles import MapHalfSpaces
from sandbox.control.ocp import NMPCParamLayout, nmpc_ocp, travel_gains, weights
from sandbox.control.solve import Backend, Guess, SolveResult, SolveStatus
from sandbox.model.layout import S, ZetaLayout, poi_vector
from sandbox.model.ocp import D_BACKOFF_M, OCP, PAPER_STEP_S, SLACK_WEIGHT_IOTA
from sandbox.model.quadrotor import QuadrotorModel
from sandbox.options import check_choice, did_you_mean, settings_class
from sandbox.params import Params
from sandbox.planning import GeodesicGuide
from sandbox.scenario import Scenario, collision_radius_m

#: NMPCSettings.solver: name -> what it is (docs/speed.md has the measured comparison).
SOLVERS: dict[str, str] = {
    "ipopt": "IPOPT on the full NLP every step (interior point, MUMPS), warm-started; the reference",
    "rti-hpipm": "real-time iteration: one SQP step per period, stage QP by HPIPM (Riccati interior point)",
    "rti-hpipm-direct": "the same real-time iteration with HPIPM called directly (ctypes): its own soft "
    "constraints, memory created once",
    "rti-osqp": "real-time iteration with OSQP (sparse ADMM) on the same stage QP",
    "rti-qrqp": "real-time iteration with qrqp (CasADi's sparse active set) on the same stage QP",
}


# ================================================================================================
# Settings and presets
# ================================================================================================
#: Names a string setting takes (checked when NMPCSettings is built, sandbox/options.py).
PresetName = Literal["default", "paper-literal"]
SolverName = Literal["rti-hpipm-direct", "rti-hpipm", "rti-osqp", "rti-qrqp", "ipopt"]
HessianName = Literal["euler", "exact", "gauss-newton", "heat-curvature"]
ObjectiveScale = Literal["per-node", "per-ms"]
RayYaw = Literal["frozen", "state"]
RTISlacks = Literal["grouped", "per-bound"]
ObstacleModel = Literal["map", "paper-rays", "map+rays"]
HeatDistance = Literal["geodesic", "euclidean"]
HeatFar = Literal["capped", "paper"]
HeatCold = Literal["fading", "paper"]
CostToGo = Literal["none", "geodesic"]
QPX0 = Literal["embedded", "box"]
#: an entry of the drone state iota, by its name in `sandbox.model.layout.S`
IotaName = Literal["X", "Y", "Z", "PHI", "THETA", "PSI", "VX", "VY", "VZ", "PHI_DOT", "THETA_DOT", "PSI_DOT"]


@settings_class
@dataclass(frozen=True)
class NMPCSettings:
    """Formulation choices that belong to the NMPC alone, checked when the object is built.

    The drone, the heat law (rate factor, cooling normalisation), the bounds, the weights Q, Q_f,
    R and the horizon come from `scenario.params` (one model shared with the plant); these are
    the choices a controller makes on top of them. Every field is documented where it is
    declared; a string field takes one of the values of its ``Literal`` and a bad value raises
    ValueError listing them (docs/nmpc.md has the table).

    Raises
    ------
    ValueError
        A string or boolean field outside its allowed values, a number out of its range.
    """

    preset: PresetName = "default"
    # -- cost --------------------------------------------------------------------------------
    xy_pull: bool = False  # keep Q's x, y weights (with zeta_ref = 0 they pull to the corner (0, 0))
    stage_scaling: bool = True  # stage weights times dt / paper_step_s (docs/paper.md#d9-discretisation)
    paper_step_s: float = PAPER_STEP_S  # the paper's Ts, s
    # the constant the NLP objective is divided by (no minimiser moves; it sets what `tol` means):
    #  "per-node": N w^2 = (horizon / Ts) (dt / Ts) (default, docs/calibration.md section 2);
    #  "per-ms": horizon / Ts
    objective_scale: ObjectiveScale = "per-node"
    u_ref_hover: bool = True  # u_ref = [m g, 0, 0, 0] (docs/paper.md#d8-input-reference); False: u_ref = 0
    # -- obstacles (docs/safety.md, NMPC section) ---------------------------------------------
    # how the OCP keeps off obstacles:
    #  "map" (default): per node, soft half-spaces separating the previous plan's position from
    #      each of the `obstacle_rows` nearest boxes of the known map (Scenario.footprints()),
    #      at obstacle_clearance_m from them (sandbox/control/obstacles.py);
    #  "paper-rays": the paper's ray distances d >= d_min + d_backoff_m (equation (4)), which
    #      miss a corner, a thin wall or a pillar between two rays;
    #  "map+rays": both.
    obstacles: ObstacleModel = "map"
    obstacle_rows: int = 4  # half-spaces per node (the nearest boxes; unused rows inactive)
    # None: max(collision radius (arm + rotor), bounds.d_min_m) + obstacle_margin_m
    obstacle_clearance_m: float | None = None
    obstacle_margin_m: float = 0.1  # kept beyond the collision radius / d_min for the plant's lag, m
    obstacle_range_m: float = 3.0  # boxes farther than this from a node's position give no row, m
    # the distance l from the drone to each POI in the *predictor's* heat law (the plant's stays
    # Euclidean): "geodesic" (default) puts each POI the obstacles hide at its virtual position
    # p0 + D t (sandbox.planning.GeodesicGuide: the geodesic distance D around the obstacles and
    # the path's first direction t), so the heat law pulls along the path, not into the box;
    # "euclidean": the paper's straight-line distance
    heat_distance: HeatDistance = "geodesic"
    # the predictor's heating term (6) beyond its peak (l > 0.8785 l_max), where the printed law
    # heats a POI *slower* the farther the drone is: "capped" (default) holds l at the peak
    # there (a smooth cap), so no plan is rewarded for fleeing to a far map corner (where the
    # drone parked while the heats rose, docs/safety.md); "paper": the law as printed. The
    # plant's heat is always the printed law.
    heat_far: HeatFar = "capped"
    # the predictor's cooling term (7) of a cold POI: "fading" (default) multiplies it by
    # xi / (xi + HEAT_COLD_SCALE), so that a predicted heat never falls below 0 (the plant clips
    # it at 0; the printed law keeps cooling a POI at 0, and the heats' soft lower bound, an
    # exact penalty, then charged every plan passing a cold POI and flipped the RTI's plan
    # between two sides of its kink every period: parks, docs/safety.md); "paper": as printed
    heat_cold: HeatCold = "fading"
    # a cost-to-go beyond the horizon (docs/nmpc.md "Cost-to-go"), where the heat law's pull
    # (cooling wells of sigma <= 2 m) does not reach: "geodesic" (default) prices each metre of
    # geodesic path to the POI with the largest heat per metre at 1/v s of the current heat
    # cost, taken by the OCP as a travel term a t . v on that POI's predicted heat (t the path's
    # direction at the measured position; sandbox.control.ocp.travel_gains), given per solve as
    # stage parameters; without it the drone parked while the heats rose (docs/safety.md, "The
    # parks round"); "none": the paper's cost alone
    cost_to_go: CostToGo = "geodesic"
    cost_to_go_gain: float = 1.0  # multiplies the travel gains (1: the travel heat as derived)
    # the model adds a constant world-frame acceleration (m/s^2), NMPC.known_acceleration_m_s2,
    # given per solve in the stage parameters: the hook of a disturbance observer (the wind's
    # drag / m, sandbox/control/compensation.py); False: the paper's model
    known_acceleration: bool = False
    # -- soft constraints (exact penalty rho * s, s >= 0, per unit of violation) ---------------
    slack_weight_xi: float | None = None  # None: params.mpc.slack_weight
    slack_weight_d: float | None = None  # None: params.mpc.slack_weight
    # iota bounds made soft as well (names of S): those active in normal flight (the altitude
    # floor, the speed bound, the map edges), where a measured state a little outside its bound
    # would otherwise make the problem infeasible. The other iota bounds are hard (nodes 1..N).
    soft_iota: tuple[IotaName, ...] = ("X", "Y", "Z", "VX", "VY", "VZ")
    slack_weight_iota: float = SLACK_WEIGHT_IOTA
    # the predictor keeps d >= d_min + d_backoff_m: a margin for the plant's lag behind the model
    # (without it the plant overshot the 0.40 m bound at the wall)
    d_backoff_m: float = D_BACKOFF_M
    # heading of the rays in the distance model (4) over the horizon: "frozen" at the measured
    # yaw psi_0, or "state" (alpha_i + psi_k). With "state" the NMPC learns to yaw a ray away
    # from an obstacle, which (4) rewards (d stops falling) though the real ray would then just
    # see the obstacle from another angle; it flew into the box's corner in `obstacle` that way.
    ray_yaw: RayYaw = "frozen"
    # -- transcription -----------------------------------------------------------------------
    rk4_substeps: int = 1  # RK4 steps per shooting interval (lesson 6 tries 2)
    # IPOPT's Hessian of the Lagrangian (it changes how fast IPOPT converges, not the solution):
    #  "euler" (default): the exact Hessian of the Lagrangian of the forward-Euler transcription
    #      (lam_{k+1} . dt f_zeta(zeta_k, u_k)) plus the cost's, standing in for RK4's;
    #  "exact": the full Hessian through the four RK4 stages (slow);
    #  "gauss-newton": the constant Hessian of the quadratic cost (3) alone; cheapest, but it
    #      cycles (max_iter) where the rigid body or the heat make the problem nonconvex;
    #  "heat-curvature": Gauss-Newton plus an Euler model of the heat law's curvature only.
    #  (measured comparison: docs/speed.md)
    hessian: HessianName = "euler"
    # -- solver ------------------------------------------------------------------------------
    # how the OCP is solved (SOLVERS; docs/speed.md): "ipopt" the full NLP to convergence every
    # step; "rti-hpipm-direct" (default; "rti-hpipm" on an untested CasADi), "rti-hpipm",
    # "rti-osqp", "rti-qrqp": real-time iteration, `sqp_iterations` SQP steps on the stage QP
    # linearised at the shifted previous plan (sandbox/control/nmpc_solvers.py, hpipm_solver.py)
    solver: SolverName = "rti-hpipm-direct"
    sqp_iterations: int = 1  # SQP steps per control period (RTI: 1; bench config sqp2-hpipm: 2)
    cold_start_iterations: int = 30  # SQP steps of a solve without a previous plan (the first)
    qp_tol: float = 1e-6  # the QP solver's residual tolerances (on the scaled objective)
    # rti-hpipm-direct's exit test: HPIPM's speed_abs mode stops when the complementarity mu falls
    # below it (its other residuals are not tested in that mode); None: qp_tol. The default is the
    # largest that kept the first inputs' agreement with IPOPT (docs/speed.md, "The limit per step")
    qp_tol_comp: float | None = 3e-6
    # how rti-hpipm-direct's QP (and qp_heats' reduced one) holds the measured x_0: "embedded"
    # (default) stage 0 has no state and x_0 enters its dynamics' constant, b_0 = c_0 + A_0 x_0
    # (HPIPM's x0-embedded form: the same QP with 2 nx fewer inequalities, none of them pinned at
    # zero width); "box": x_0 a state pinned by lbx_0 = ubx_0 = x_0 (the form before 2026-12-15).
    # docs/speed.md, "x_0 embedded".
    qp_x0: QPX0 = "embedded"
    # the QP's slacks: "grouped" one per group of soft bounds and node (position, velocity, rays,
    # heats; the same OCP while no soft bound is broken, smaller Riccati blocks) or "per-bound"
    # (one per soft bound, as the NLP). rti-hpipm-direct always uses HPIPM's own soft
    # constraints (one slack per side of each bound) and ignores this field.
    rti_slacks: RTISlacks = "grouped"
    # with frozen rays, d leaves the QP's state (exact: d is rebuilt from the position)
    rti_eliminate_d: bool = True
    # heats kept as states of rti-hpipm-direct's QP: "auto" (default) every heat while the POIs
    # fit in heat_condensing.AUTO_QP_HEATS (10) slots, that many slots beyond; K >= 1: K slots;
    # 0: every heat. The slots hold the POIs near their heat bound, then the nearest; every other
    # heat is an affine cost on the drone (its exact gradient, no curvature): an approximation that
    # cuts HPIPM's nx^3 at many POIs (sandbox/control/heat_condensing.py, docs/speed.md "Many POIs")
    qp_heats: int | Literal["auto"] = "auto"
    # compile the stage linearisation with the system C compiler (cached in cache_dir, default
    # $RECON_CACHE_DIR or ~/.cache/recon): "auto" when a compiler is found, True, False
    compile_stage: bool | Literal["auto"] = "auto"
    cache_dir: str | None = None
    # -- IPOPT (solver = "ipopt"); max_iter also caps each QP's iterations of the RTI solvers --
    max_iter: int = 100
    tol: float = 1e-4  # IPOPT's tolerance on the scaled problem (see objective_scale)
    acceptable_tol: float = 1e-2  # IPOPT's "acceptable" tolerance (5 acceptable iterations stop it)
    warm_start: bool = True  # shifted previous solution, primal and dual
    # IPOPT stops at max_iter only by default: a CPU-time cap makes closed-loop runs depend on the
    # machine's load (not reproducible). Set a number of seconds to cap it anyway.
    max_cpu_time_s: float | None = None
    ipopt_options: dict[str, Any] = field(default_factory=dict)  # extra "ipopt.*" options
    # -- logging and debugging -----------------------------------------------------------------
    log_plan: bool = True  # put the predicted trajectory in info.extra every step
    # re-raise an unexpected exception of the solver instead of recording it and falling back
    debug: bool = False

    def __post_init__(self) -> None:
        hints = get_type_hints(type(self))
        for f in dataclasses.fields(self):
            what = f"NMPCSettings.{f.name}"
            value = getattr(self, f.name)
            allowed = choices_of(hints[f.name])
            if allowed is not None:
                check_choice(value, allowed, what)
            elif f.name == "soft_iota":
                if isinstance(value, str) or not isinstance(value, (tuple, list)):
                    raise ValueError(f"{what} must be a tuple of names of S, got {value!r}")
                for name in value:
                    check_choice(name, IotaName, what)
                object.__setattr__(self, "soft_iota", tuple(value))
        k = self.qp_heats
        if not (k == "auto" and isinstance(k, str)) and (isinstance(k, bool) or not isinstance(k, int) or k < 0):
            hint = did_you_mean(k, ["auto"]) if isinstance(k, str) else ""
            raise ValueError(
                f"NMPCSettings.qp_heats must be 'auto' or an integer >= 0 (0: every heat), got {k!r}{hint}"
            )
        for name, low, strict in _NUMBER_RANGES:
            value = getattr(self, name)
            if value is None and name in _OPTIONAL_NUMBERS:
                continue
            _check_number(value, low, strict, name in _INTEGERS, f"NMPCSettings.{name}")
        if not isinstance(self.ipopt_options, dict):
            raise ValueError(f"NMPCSettings.ipopt_options must be a dict of IPOPT options, got {self.ipopt_options!r}")
        if self.cache_dir is not None and not isinstance(self.cache_dir, (str, os.PathLike)):
            raise ValueError(f"NMPCSettings.cache_dir must be a folder path or None, got {self.cache_dir!r}")

    @classmethod
    def from_preset(cls, name: str, **changes: Any) -> NMPCSettings:
        """A named preset, with optional field changes: NMPCSettings.from_preset("paper-literal")."""
        check_choice(name, PresetName, "NMPC preset")
        fields = dict(PRESETS[name]["settings"])
        fields.update(changes)
        return cls(preset=name, **fields)  # type: ignore[arg-type]  # check_choice refused any other name


#: Named formulations. "settings" are NMPCSettings fields; "params" are the `Params` overrides the
#: formulation needs in the *shared* model (they must reach the plant's true heat too, so they
#: belong in the scenario's [params], not in the controller). See docs/calibration.md.
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    # The printed formulation: cooling well normalised by 1 / (2 pi sigma^2), x-y pull kept.
    "paper-literal": {
        "settings": {
            "xy_pull": True,
            "obstacles": "paper-rays",
            "heat_distance": "euclidean",
            "heat_far": "paper",
            "heat_cold": "paper",
            "cost_to_go": "none",
        },
        "params": {"heat.gaussian_normalised": True},
    },
    # The calibrated default (docs/calibration.md): cooling without the 1 / (2 pi sigma^2)
    # factor, no x-y pull towards the map's corner (the x, y weights of Q and Q_f set to 0).
    # The rate factor is HeatParams' default (sandbox/params.py): one place for the calibration.
    "default": {"settings": {"xy_pull": False}, "params": {"heat.gaussian_normalised": False}},
}


#: (field, lower bound, strict): every number of NMPCSettings is finite and at least its bound
_NUMBER_RANGES = (
    ("obstacle_rows", 1, False),
    ("obstacle_clearance_m", 0.0, False),
    ("obstacle_margin_m", 0.0, False),
    ("obstacle_range_m", 0.0, True),
    ("cost_to_go_gain", 0.0, False),
    ("paper_step_s", 0.0, True),
    ("slack_weight_xi", 0.0, False),
    ("slack_weight_d", 0.0, False),
    ("slack_weight_iota", 0.0, False),
    ("d_backoff_m", 0.0, False),
    ("rk4_substeps", 1, False),
    ("sqp_iterations", 1, False),
    ("cold_start_iterations", 1, False),
    ("qp_tol", 0.0, True),
    ("qp_tol_comp", 0.0, True),
    ("max_iter", 0, False),
    ("tol", 0.0, True),
    ("acceptable_tol", 0.0, True),
    ("max_cpu_time_s", 0.0, True),
)
_OPTIONAL_NUMBERS = ("obstacle_clearance_m", "slack_weight_xi", "slack_weight_d", "max_cpu_time_s", "qp_tol_comp")
_INTEGERS = ("obstacle_rows", "rk4_substeps", "sqp_iterations", "cold_start_iterations", "max_iter")


def choices_of(annotation: Any) -> tuple[Any, ...] | None:
    """The values a field annotated `annotation` may take: a Literal's, plus True and False for
    `bool` and `bool | Literal[...]`; None for any other annotation (numbers, tuples, ...)."""
    if annotation is bool:
        return (True, False)
    if get_origin(annotation) is Literal:
        return get_args(annotation)
    if get_origin(annotation) in (Union, types.UnionType):
        parts = get_args(annotation)
        literals = [a for a in parts if get_origin(a) is Literal]
        if literals and all(a is bool or get_origin(a) is Literal for a in parts):
            return (True, False) * (bool in parts) + tuple(v for a in literals for v in get_args(a))
    return None


def _check_number(value: Any, low: float, strict: bool, integer: bool, what: str) -> None:
    kind = "an integer" if integer else "a number"
    ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok_type or not math.isfinite(value) or value < low or (strict and value == low):
        raise ValueError(f"{what} must be {kind} {'>' if strict else '>='} {low:g}, got {value!r}")


def preset_params(name: str) -> dict[str, Any]:
    """The `Params` overrides a preset's formulation expects (apply them to plant and controller)."""
    return dict(PRESETS[check_choice(name, PresetName, "NMPC preset")]["params"])


# ================================================================================================
# The controller
# ================================================================================================
class NMPC:
    """Nonlinear MPC of equations (2)-(7); implements the Controller protocol.

    NMPC(settings=None, **changes): `changes` are NMPCSettings fields, e.g. NMPC(max_iter=50).

    Attributes
    ----------
    ocp : OCP
        The problem description (sandbox/model/ocp.py) the backend was built from.
    backend : Backend
        The solver (IpoptBackend, RTISolver or DirectRTISolver), built once per problem shape.
    info : ControllerInfo
        After `act`: `status` (a SolveStatus value: "solved", "max_iter", ...), `fallback`, and in
        `extra` the plan (`plan_t_s`, `plan_zeta`, `plan_u`), the cost of the current state (`J`
        and its parts), the solver's iterations, message and timings, the failure count, and the
        traceback of an unexpected exception.
    """

    name = "nmpc"

    def __init__(self, settings: NMPCSettings | None = None, **changes: Any):
        if settings is None:  # NMPC(preset="paper-literal", max_iter=50) starts from that preset
            preset = changes.pop("preset", "default")
            settings = NMPCSettings.from_preset(preset)
        self.settings = dataclasses.replace(settings, **changes) if changes else settings
        self.info = ControllerInfo()
        self.n_builds = 0  # how many times an NLP was built (tests: once per problem shape)
        self.n_solves = 0
        self.n_failures = 0
        self._shape_key: tuple | None = None
        self._ocp: OCP | None = None
        self.backend: Backend | None = None
        self.solver_used: str | None = None  # settings.solver, or what stood in for it (_rti_backend)
        self.scenario: Scenario | None = None
        self.obstacle_rows: MapHalfSpaces | None = None
        self.last_rows: np.ndarray | None = None  # the half-spaces of the last solve (N, n_rows, 3)
        self.guide: GeodesicGuide | None = None
        #: with settings.known_acceleration: the acceleration (x, y, z, m/s^2, world) the model adds
        self.known_acceleration_m_s2 = np.zeros(3)

    @property
    def ocp(self) -> OCP:
        """The optimal control problem this controller solves, built by `reset(scenario)`."""
        if self._ocp is None:
            raise RuntimeError(
                "the NMPC has no OCP yet: call reset(scenario) first (the OCP is built from the scenario)"
            )
        return self._ocp

    @property
    def rti(self) -> RTIBase | None:
        """The backend when it is a real-time iteration (sandbox/bench.py reads its compile flags)."""
        return self.backend if isinstance(self.backend, RTIBase) else None

    @property
    def F(self) -> ca.Function:
        """The stage function F(zeta, u, q) -> zeta_next of the OCP."""
        return self.ocp.model.F

    # -------------------------------------------------------------------------------------------
    def reset(self, scenario: Scenario) -> None:
        """Bind to a scenario: build the NLP if its shape changed, drop the warm start."""
        self.scenario = scenario
        params = scenario.params
        self.params = params
        self.layout = ZetaLayout(n_d=len(params.sensors.angles_rad), n_xi=len(scenario.pois))
        key = (
            self.layout,
            params.drone,
            params.bounds,
            params.heat,
            params.sensors.angles_rad,
            params.mpc,
            self.settings,
        )
        if key != self._shape_key:
            self._build(params)
            self._shape_key = key
        self._p_poi = self.poi_vector(scenario)
        self._step_constants(params)
        # the travel gains' constants (travel_gains): the POIs' positions and their heats' weights
        cost, xi = self.ocp.cost, self.layout.xi
        self._travel_consts = (
            scenario.poi_gains().xy_m,
            cost.stage_factor * cost.q[xi],
            cost.qf[xi],
        )
        self.obstacle_rows = self._obstacle_rows(scenario)
        self.guide = self._guide(scenario)
        self.drop_warm_start()
        self.n_solves = 0
        self.n_failures = 0
        self.info = ControllerInfo()

    def _step_constants(self, params: Params) -> None:
        """What every step reads and no step changes, computed once per reset (docs/speed.md, "The
        limit per step"): the cost's weights, the input bounds, the plan's time offsets and the
        slacks' penalty weights."""
        self._w_q, _, self._w_r = weights(params, self.layout, self.settings.xy_pull)
        self._u_lo, self._u_hi = params.u_lower(), params.u_upper()
        self._plan_dt = self.dt * np.arange(self.N + 1)
        self._parts = (self.layout.iota, self.layout.d, self.layout.xi)
        self._rho = self.ocp.constraints.slack_weights()
        # the plan's cost and slacks (_plan_cost, _violations): the same numpy operations as
        # OCPCost.plan_cost and OCPConstraints.violations, on columns and buffers made once
        cost, con, N = self.ocp.cost, self.ocp.constraints, self.N
        soft = con.soft
        self._c_q, self._c_r, self._c_rho = cost.q[:, None], cost.r[:, None], self._rho[:, None]
        self._c_uref = cost.u_ref[:, None]
        self._soft_lo, self._soft_hi = soft.lower[:, None], soft.upper[:, None]
        self._soft_index = np.asarray(soft.index, dtype=int)
        self._n_soft = len(soft)
        self._viol_work = np.empty((len(soft), N))
        # both in one compiled call where there is a compiler (the same bits)
        self._plan_check = PlanCheck.build(self.ocp) if self.settings.compile_stage is not False else None

    def drop_warm_start(self) -> None:
        """Forget the previous plan: the next solve is a cold start from a hover guess.

        For a supervisor (sandbox/control/safety.py) that flew the drone itself for a while: the
        shifted old plan no longer describes the state. The problem and the counters are kept.
        """
        self._warm: SolveResult | None = None  # last successful solve (unshifted)
        self._plan_age = 0  # control periods since that solution
        self._travel: np.ndarray | None = None  # the filtered travel gains (_update_travel)

    def _obstacle_rows(self, scenario: Scenario) -> MapHalfSpaces | None:
        """The map's half-space generator (settings.obstacles "map" or "map+rays"), else None."""
        hs = self.ocp.constraints.halfspaces
        if hs is None:
            return None
        st = self.settings
        clearance = st.obstacle_clearance_m
        if clearance is None:
            clearance = max(collision_radius_m(scenario.params), scenario.params.bounds.d_min_m) + st.obstacle_margin_m
        return MapHalfSpaces(scenario.footprints(), hs.n_rows, clearance, st.obstacle_range_m)

    def _guide(self, scenario: Scenario) -> GeodesicGuide | None:
        """The POIs' geodesic guide (heat_distance or cost_to_go "geodesic" in a world with
        obstacles), else None.

        Its grid keeps the drone's collision radius, below the clearance the plan keeps (the
        half-spaces', or d_min's): a drone the plan holds at its clearance stays on free cells."""
        fps = scenario.footprints()
        st = self.settings
        if not fps or not scenario.pois or (st.heat_distance != "geodesic" and st.cost_to_go != "geodesic"):
            return None
        b = scenario.params.bounds
        return GeodesicGuide(fps, b.x_m, b.y_m, scenario.poi_gains().xy_m, collision_radius_m(scenario.params))

    def halfspace_rows(self, guess: Guess) -> np.ndarray | None:
        """The half-space rows (N, n_rows, 3) of a solve from `guess`: at the guess's positions of
        nodes 1..N (the shifted previous plan, or the hover guess at the measured position)."""
        if self.obstacle_rows is None:
            return None
        return self.obstacle_rows.rows(guess.Z[[S.X, S.Y], 1:].T)

    @staticmethod
    def poi_vector(scenario: Scenario) -> np.ndarray:
        """The POI data of the stage parameters (sandbox.model.layout.poi_vector)."""
        return poi_vector(scenario)

    # -------------------------------------------------------------------------------------------
    def _build(self, params: Params) -> None:
        """The OCP description, then its backend (settings.solver)."""
        self._ocp = nmpc_ocp(params, self.layout, self.settings)
        self.N, self.dt = self.ocp.N, self.ocp.model.dt_s
        self.model = QuadrotorModel(params.drone)
        self.u_hover = self.model.hover_input()
        self._soft = self.ocp.constraints.soft
        self.backend = self._ipopt_backend() if self.settings.solver == "ipopt" else self._rti_backend()
        self.n_builds += 1

    def _ipopt_backend(self) -> IpoptBackend:
        st = self.settings
        self.solver_used = "ipopt"
        return IpoptBackend(
            self.ocp,
            IpoptOptions(
                hessian=st.hessian,
                max_iter=st.max_iter,
                tol=st.tol,
                acceptable_tol=st.acceptable_tol,
                warm_start=st.warm_start,
                max_cpu_time_s=st.max_cpu_time_s,
                ipopt_options=dict(st.ipopt_options),
            ),
        )

    def _rti_backend(self) -> RTIBase:
        """The RTI backend; compile_stage "auto" falls back to CasADi's virtual machine without gcc,
        rti-hpipm-direct to rti-hpipm on a CasADi the direct binding was not tested on."""
        st = self.settings
        from sandbox.control import hpipm_solver

        qp = st.solver.split("-", 1)[1]
        if qp == "hpipm-direct" and not hpipm_solver.available():
            import warnings

            warnings.warn(hpipm_solver.fallback_message(), RuntimeWarning, stacklevel=4)
            qp = "hpipm"  # an untested CasADi: the same RTI through CasADi's conic layer
        self.solver_used = f"rti-{qp}"
        common: dict[str, Any] = {
            "eliminate_d": st.rti_eliminate_d,
            "sqp_iterations": st.sqp_iterations,
            "cold_start_iterations": st.cold_start_iterations,
        }

        from sandbox.control.heat_condensing import HeatReducedRTI, auto_qp_heats

        k_heats = auto_qp_heats(self.layout.n_xi) if st.qp_heats == "auto" else int(st.qp_heats)

        def make(compiled: bool) -> RTIBase:
            if qp == "hpipm-direct" and 1 <= k_heats < self.layout.n_xi:
                lay = ZetaLayout(n_d=self.layout.n_d, n_xi=k_heats)
                reduced = nmpc_ocp(self.params, lay, st)
                return HeatReducedRTI(  # type: ignore[return-value]
                    self.ocp,
                    reduced,
                    compiled,
                    st.cache_dir,
                    st.qp_tol,
                    st.max_iter,
                    tol_comp=st.qp_tol_comp,
                    heat=self.params.heat,
                    what=f"qp_heats = {st.qp_heats!r}",
                    embed_x0=st.qp_x0 == "embedded",
                    **common,
                )
            if qp == "hpipm-direct":
                return hpipm_solver.DirectRTISolver(
                    self.ocp,
                    compiled,
                    st.cache_dir,
                    st.qp_tol,
                    st.max_iter,
                    tol_comp=st.qp_tol_comp,
                    embed_x0=st.qp_x0 == "embedded",
                    **common,
                )
            return RTISolver(
                self.ocp,
                qp,
                compiled,
                st.cache_dir,
                st.qp_tol,
                st.max_iter,
                shared_slacks=st.rti_slacks == "grouped",
                **common,
            )

        if st.compile_stage != "auto":
            return make(st.compile_stage)
        if compiler_available():
            try:
                return make(True)
            except (RuntimeError, OSError):
                pass  # no usable compiler or cache folder: the virtual machine below
        return make(False)

    # -------------------------------------------------------------------------------------------
    def weights(self, params: Params | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """diag(Q), diag(Q_f), diag(R) in the paper's units, with this formulation's x-y choice."""
        return weights(params or self.params, self.layout, self.settings.xy_pull)

    def u_ref(self) -> np.ndarray:
        """The input reference u_ref of (3): hover (u_ref_hover) or zero."""
        return self.ocp.cost.u_ref.copy()

    def plan_cost(self, Z: np.ndarray, Uk: np.ndarray, Sl: np.ndarray) -> float:
        """The OCP's cost (3) of a plan (Z (nz, N+1), U (4, N), S (n_soft, N)), paper's units."""
        return self.ocp.plan_cost(Z, Uk, Sl)

    def stage_params(self, zeta0: np.ndarray) -> np.ndarray:
        """The stage parameters q of F for a solve from zeta0 (NMPCParamLayout): [POI data, travel
        gains (cost_to_go "geodesic"), psi_ray = psi_0]; with heat_distance "geodesic", the POIs'
        positions are their virtual positions seen from zeta0."""
        lay = self.ocp.model.params
        q = np.zeros(lay.size)
        q[: len(self._p_poi)] = self._p_poi
        q[lay.psi_ray] = zeta0[S.PSI]
        xy = zeta0[[S.X, S.Y]]
        if self.guide is not None and self.settings.heat_distance == "geodesic":
            q[lay.xy] = self.guide.virtual_goals(xy).ravel("F")
        if isinstance(lay, NMPCParamLayout) and lay.cost_to_go:
            q[lay.travel] = self.travel_gains(zeta0) if self._travel is None else self._travel
            q[lay.travel_from] = xy  # the travel term's directions are taken here (nmpc_dynamics)
        if isinstance(lay, NMPCParamLayout) and lay.known_acceleration:
            q[lay.accel] = self.known_acceleration_m_s2
        return q

    def _update_travel(self, zeta0: np.ndarray) -> None:
        """The travel gains of this solve: the new ones (`travel_gains`) approached at the rate
        control period / horizon, a first-order filter. The RTI takes one SQP step from the shifted
        plan and assumes q changes little between solves; a switch of target is a step in q (a
        new direction and size), and one step on it swung the attitude past its rate bounds
        (mix-002 of the generated family, docs/safety.md). Over a horizon the old target's pull
        fades and the new one's grows. When the plan is forgotten (reset, or a supervisor's
        `drop_warm_start` after it flew the drone) the gains start again from 0: the first
        solves are the paper's cost, and the travel term grows over a horizon. At full gain from
        the first solve the drone launched at the rate bounds towards the target while a
        compensation's bias observer was still converging, and a heavier plant dove past the
        vz bound (docs/safety.md, "The remedy as the default")."""
        lay = self._ocp.model.params if self._ocp is not None else None
        if not (isinstance(lay, NMPCParamLayout) and lay.cost_to_go):
            return
        target = self.travel_gains(zeta0)
        if self._travel is None:
            self._travel = np.zeros_like(target)
        alpha = min(1.0, self.params.sim.control_period_s / self.params.mpc.horizon_s)
        self._travel = self._travel + alpha * (target - self._travel)

    def travel_gains(self, zeta0: np.ndarray) -> np.ndarray:
        """The cost-to-go's travel gains a (n_poi,), heat per metre, of a solve from zeta0
        (sandbox.control.ocp.travel_gains): the path lengths are the guide's geodesic distances
        (straight ones in a world without obstacles), the speed the planar speed bound."""
        assert self.ocp is not None and self.scenario is not None, "NMPC.travel_gains before reset(scenario)"
        poi_xy, q_stage, q_final = self._travel_consts  # reset's
        if self.guide is not None:
            path = self.guide.distances(zeta0[[S.X, S.Y]])
        else:  # the straight distances: np.linalg.norm(poi_xy - xy, axis=1)'s operations
            dx, dy = poi_xy[:, 0] - zeta0[S.X], poi_xy[:, 1] - zeta0[S.Y]
            path = np.sqrt(dx * dx + dy * dy)
        return travel_gains(
            zeta0[self.layout.xi],
            path,
            self.params.bounds.vxy_m_s,
            self.dt,
            self.N,
            q_stage,
            q_final,
            self.params.heat.sigma_max_m,
            self.settings.cost_to_go_gain,
        )

    # -------------------------------------------------------------------------------------------
    def stage_cost(self, zeta: np.ndarray, u: np.ndarray | None = None) -> dict[str, float]:
        """The cost J of the paper's figures: the stage cost of (3) at one zeta, paper's units.

        J = ||zeta - 0||_Q^2 = J_iota + J_xi (J_d = 0 since Q's d block is 0); J_u =
        ||u - u_ref||_R^2 is reported beside it, not inside J (it depends on the command).
        """
        q, r = self._w_q, self._w_r  # weights(), cached by reset
        terms = q * zeta * zeta
        add = np.add.reduce  # what ndarray.sum calls, without its wrappers
        iota, d, xi = self._parts  # the layout's slices, cached by reset
        j_iota, j_d, j_xi = float(add(terms[iota])), float(add(terms[d])), float(add(terms[xi]))
        out = {"J_iota": j_iota, "J_d": j_d, "J_xi": j_xi, "J": j_iota + j_d + j_xi}
        if u is not None:
            du = np.asarray(u) - self.ocp.cost.u_ref
            out["J_u"] = float(np.dot(r * du, du))
        return out

    # ================================================================================================
    # Solve
    # ================================================================================================
    def act(self, obs: Observation) -> np.ndarray:
        """The input for this observation: the plan's first input, or a fallback (see `solve`)."""
        if self.backend is None:
            raise RuntimeError("NMPC.act called before reset(scenario)")
        zeta0 = np.concatenate(
            [
                np.asarray(obs.state, float).ravel(),
                np.asarray(obs.distances_m, float).ravel(),
                np.asarray(obs.heat, float).ravel(),
            ]
        )
        t0 = time.perf_counter()
        res = self.solve(zeta0)
        solve_time = time.perf_counter() - t0
        self.n_solves += 1
        return self._post_process(obs, zeta0, res, solve_time)

    def solve(self, zeta0: np.ndarray) -> SolveResult:
        """One solve from zeta0. A failed solve is a status; an unexpected exception (a bug) is
        recorded with its traceback (status EXCEPTION), or re-raised with settings.debug."""
        if not np.isfinite(zeta0).all():
            return SolveResult(SolveStatus.INVALID_INPUT, message="the measured zeta has non-finite entries")
        if self.backend is None:
            raise RuntimeError("NMPC.solve called before reset(scenario)")
        try:
            guess = self._initial_guess(zeta0)
            self._update_travel(zeta0)
            rows = self.halfspace_rows(guess)
            self.last_rows = rows
            res = self.backend.solve(zeta0, self.stage_params(zeta0), guess, rows)
        except Exception as exc:
            if self.settings.debug:
                raise
            return SolveResult.from_exception(exc)
        if res.S is None and res.ok:  # the RTI plan's per-bound slacks: its soft-bound violations
            assert res.Z is not None and res.U is not None  # an ok result carries its plan
            if self._plan_check is not None:
                res.S, plan_cost = self._plan_check(res.Z, res.U, rows)
            else:
                res.S = self._violations(res.Z, rows)
                plan_cost = self._plan_cost(res.Z, res.U, res.S)
            res.objective = self.ocp.cost.scale * plan_cost
        return res

    def _plan_cost(self, Z: np.ndarray, Uk: np.ndarray, Sl: np.ndarray) -> float:
        """OCPCost.plan_cost(Z, U, S, rho) of a plan: the same operations on the same arrays (the
        same bits), with the weights' columns made once and no reduction wrappers."""
        cost, add = self.ocp.cost, np.add.reduce
        Zs = Z[:, :-1]
        t = Zs * Zs
        t *= self._c_q
        dU = Uk - self._c_uref
        dU *= dU
        dU *= self._c_r
        stage = float(add(t, axis=None) + add(dU, axis=None))
        w = self._c_rho * Sl
        slack = float(add(w, axis=None))
        zf = Z[:, -1]
        return cost.stage_factor * (stage + slack) + float(add(cost.qf * (zf * zf), axis=None))

    def _violations(self, Z: np.ndarray, rows: np.ndarray | None) -> np.ndarray:
        """OCPConstraints.violations(Z, rows) of a plan, written into one array (the rows of a
        solve are already checked)."""
        con = self.ocp.constraints
        hs, n_soft = con.halfspaces, self._n_soft
        out = np.empty((con.n_slack, self.N))
        Zs = Z[self._soft_index, 1:]
        lo, hi = out[:n_soft], self._viol_work
        np.subtract(self._soft_lo, Zs, out=lo)
        np.subtract(Zs, self._soft_hi, out=hi)
        np.maximum(lo, hi, out=lo)
        np.maximum(0.0, lo, out=lo)
        if hs is not None:
            r = hs.empty(self.N) if rows is None else rows
            x, y = Z[hs.x_index, 1:], Z[hs.y_index, 1:]
            lhs = r[:, :, 0] * x[:, None]
            lhs += r[:, :, 1] * y[:, None]
            np.subtract(r[:, :, 2], lhs, out=lhs)
            np.maximum(0.0, lhs.T, out=out[n_soft:])
        return out

    def _post_process(self, obs: Observation, zeta0: np.ndarray, res: SolveResult, solve_time: float) -> np.ndarray:
        lay = self.layout
        ok = res.ok
        if ok:
            assert res.Z is not None and res.U is not None  # an ok result carries its plan
            self._warm = res
            self._plan_age = 0
            u, fallback, source = res.U[:, 0].copy(), False, "solver"
        else:
            self.n_failures += 1
            u, source = self._fallback_input()
            fallback = True
            self._plan_age += 1

        u = np.minimum(np.maximum(u, self._u_lo), self._u_hi)  # np.clip, without its wrapper's cost
        finite = bool(np.isfinite(zeta0).all())
        extra: dict[str, Any] = {
            "iterations": res.iterations,
            "n_failures": self.n_failures,
            "n_solves": self.n_solves,
            "u_source": source,
            "sum_heat": float(np.add.reduce(zeta0[lay.xi])) if finite else math.nan,
            "solver_message": res.message,
            "linearise_s": res.linearise_s,
            "qp_s": res.qp_s,
        }
        if res.traceback is not None:
            extra["traceback"] = res.traceback
        if finite:
            extra.update(self.stage_cost(zeta0, u))
            extra["cost"] = extra["J"]  # the column the loop logs (sandbox/loop.py)
        if ok:
            extra["objective"] = res.objective / self.ocp.cost.scale  # the OCP's cost (3), paper's units
            if self.settings.log_plan:
                assert res.Z is not None and res.U is not None
                extra["plan_t_s"] = obs.t_s + self._plan_dt
                extra["plan_zeta"] = res.Z.T.copy()
                extra["plan_u"] = res.U.T.copy()
        self.info = ControllerInfo(solve_time_s=solve_time, status=res.status.value, fallback=fallback, extra=extra)
        return u

    # -------------------------------------------------------------------------------------------
    def _shift_cols(self, M: np.ndarray, n: int) -> np.ndarray:
        """Drop the first n columns, repeat the last one n times."""
        if n <= 0:
            return M.copy()
        n = min(n, M.shape[1])
        out = np.empty_like(M)
        out[:, : M.shape[1] - n] = M[:, n:]
        out[:, M.shape[1] - n :] = M[:, -1:]
        return out

    def _initial_guess(self, zeta0: np.ndarray) -> Guess:
        """Shifted previous solution (primal and dual); a hover guess at zeta0 without one."""
        N = self.N
        shift = self._nodes_since_plan()
        cold = self._warm is None
        if self.settings.warm_start and self._warm is not None and shift < N:
            w = self._warm

            def sh(M):
                return self._shift_cols(M, shift)

            Z = sh(w.Z)
            Z[:, 0] = zeta0
            lam_x = None if w.lam_x is None else tuple(sh(m) for m in w.lam_x)
            lam_g = None if w.lam_g is None else tuple(sh(m) for m in w.lam_g)
            return Guess(Z, sh(w.U), sh(w.S), lam_x, lam_g, cold=cold)
        Z = np.repeat(zeta0[:, None], N + 1, axis=1)
        Z[S.VX : S.PSI_DOT + 1, 1:] = 0.0  # hover: velocities and rates at rest
        Uk = np.repeat(self.u_hover[:, None], N, axis=1)
        return Guess(Z, Uk, np.zeros((self.ocp.constraints.n_slack, N)), cold=cold)

    def _nodes_since_plan(self) -> int:
        """Shooting nodes elapsed since the last successful solve, at the current solve."""
        return math.floor((self._plan_age + 1) * self.params.sim.control_period_s / self.dt + 1e-9)

    def _fallback_input(self) -> tuple[np.ndarray, str]:
        """The shifted previous plan while it lasts, then the hover input."""
        if self._warm is not None:
            k = self._nodes_since_plan()
            assert self._warm.U is not None  # only ok results are kept
            if k < self.N:
                return self._warm.U[:, k].copy(), "previous_plan"
        return self.u_hover.copy(), "hover"

    # -------------------------------------------------------------------------------------------
    def predicted(self) -> dict[str, np.ndarray] | None:
        """The last successful plan: times from its solve, zeta (N+1, nz), u (N, 4)."""
        if self._warm is None:
            return None
        assert self._warm.Z is not None and self._warm.U is not None  # only ok results are kept
        return {"t_s": self.dt * np.arange(self.N + 1), "zeta": self._warm.Z.T.copy(), "u": self._warm.U.T.copy()}


__all__ = ["NMPC", "NMPCSettings", "PRESETS", "SOLVERS", "preset_params", "SolveStatus"]
