"""Latency compensation and a vertical force bias observer: wrappers of any controller.

    obs(x_t) --> [ predictor: x_t, the k inputs sent ] --x_hat(t + k dt)--> [ inner ] --u--> (delay k) --> plant

With a known delay of k control periods, the input a controller returns at t reaches the plant
at t + k dt (the plant flies the k inputs sent before it first). A controller that plans from
x_t plans for a state that is gone by the time its input acts; with the NMPC, one period
(50 ms) of such a delay is enough to destabilise the attitude loop (docs/robustness.md). The
wrapper predicts

    x_hat(t + k dt) = Phi(u_{t-1}, Phi(u_{t-2}, ... Phi(u_{t-k}, x_t)))

with the shared model (sandbox/model/quadrotor.py, RK4 with `substeps` steps per period, each
input held for its period as the plant holds it) and the inputs already sent but not yet
applied, oldest first, and calls the inner controller with that state. This is the classic
predictor (Smith-predictor-like) for a pure input delay: exact when the model is.

k is a setting of the controller (the designer measured the latency), never read from the
scenario's `[disturbances]` table: `make_controller("comp-safe-nmpc", {"compensation":
{"latency_steps": 1}})`, or `--set controller.comp-safe-nmpc.compensation.latency_steps=1`; or
`latency_steps = "auto"`: k starts at 0 and is identified from the flight by comparing, each
period, the filter's innovation of the Euler-angle rates with what each candidate delay's input
would have given (sandbox/control/estimation.py, LatencyIdentifier: a switch needs evidence
beyond the noise model and a margin). On a switch the predictor queues the inputs the new k says
are still to land, and the filter runs again over the last 2 s of observations with the inputs
the new k says were flown.
Until k inputs have been sent, the queue holds the nominal hover input [m g, 0, 0, 0], which is
what the flight computer applies before the first command arrives (sandbox/sim/disturbances.py).

The observation's time, rays and heat are passed unchanged (the heat moves by a fraction of a
percent in k dt; the rays cannot be predicted without the map): only the state is predicted.

Vertical force bias (`bias_observer = true`). A plant lighter or heavier than the model (or a
constant vertical force) makes the model's vertical acceleration wrong by a bias d (m/s^2,
world z). Each period the wrapper predicts the vertical velocity the input it applied should
have given (one period of the model from the previous observed state, plus d_hat dt) and
updates the estimate with the innovation,

    d_hat <- clip(d_hat + bias_gain (vz_observed - vz_predicted) / dt, +-bias_max_m_s2),

a first-order disturbance observer (the offset-free MPC's constant-disturbance estimate, kept
outside the inner controller). The estimate is used twice: the prediction adds d_hat to the
model's vertical acceleration (exact for a constant additive acceleration: the model's z and vz
do not feed back into anything), and the thrust command is offset by -m d_hat / (cos phi cos theta)
at the predicted attitude, so the plant responds to the inner controller's thrust as its model
does. For a mass scale s the plant's bias at hover is g (1 - s) (+1.96 m/s^2 at s = 0.8).

Where the vertical estimate goes (`vertical_bias`): "thrust", the offset above; "model", the
NMPC's known-acceleration hook (z with x, y; no offset); "mass" (the measured configuration), a
mass scale s_hat = f_z / (f_z + m d_z) from the thrust f the plant flew (f_z its world-z part:
for a plant of mass s m the model's bias is f_z (1/s - 1) / m at any thrust, so s_hat = s), the
inner controller's thrust multiplied by s_hat and the mass error's planar part f R e3 (1/s_hat -
1) / m taken out of the planar known acceleration, so that the plant responds to the inner
controller as its nominal model does in every direction (docs/robustness.md, "Remedies, fifth
round": the offset leaves a 1/s gain on the thrust's changes, the hook a s x error on the tilt's
planar effect and a loop through the filter).

Horizontal force (`horizontal_observer = true`). The same observer on vx and vy estimates a
planar acceleration bias (a wind's drag / m, world frame). A horizontal bias cannot be undone
by offsetting the input (the thrust points along the body axis, which the attitude, a state,
sets), so the estimate is handed to the inner controller as a known acceleration in its model:
the NMPC's `known_acceleration` hook (NMPCSettings.known_acceleration, the model adds
q's accel entries to p_ddot), which the wrapper switches on in the first controller of its chain
that has one (`inner`, `inner.inner`, ...; ValueError naming the chain when none has). The
prediction adds it too. At steady state under a constant force F the estimate is F / m (tested).

Start (`bias_init = "first"`): the first update takes the whole innovation (the estimate
starts at the first measured bias, not at 0); the later ones take `bias_gain` of it.

State estimator (`estimator = "kalman"`): instead of the velocity-innovation observer above, an
extended Kalman filter on the shared model with the bias (x, y, z) as augmented states
(sandbox/control/estimation.py, settings `kalman = {...}`, `KalmanSettings`) estimates the state
and the bias from the observation and the input the plant flew; the inner controller then sees the
filtered state (predicted k periods ahead as above), and the bias is used as the observer's is
(the vertical one on the thrust with `bias_observer`, the planar one in the NMPC's model with
`horizontal_observer`). `bias_gain`, `horizontal_gain` and `bias_init` are the observer's and
unused by the filter, whose bandwidth its noise model sets.

Back-off (`speed_backoff_m_s`, `tilt_backoff_rad`): the inner controller is reset with the
planar speed and tilt bounds reduced by these fixed margins (the whole inner chain, the safety
layer's triggers included, sees the tightened bounds; its margins lie beyond them), so that what
the estimate misses (a gust's change within the observer's time constant, the drag's change with
the drone's own speed) can push the plant over the planned bound by that much and stay within
the true one.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np

from sandbox.control.base import ControllerInfo, Observation
from sandbox.control.estimation import (
    KalmanEstimator,
    KalmanSettings,
    LatencyIdentificationSettings,
    LatencyIdentifier,
    all_finite,
)
from sandbox.model.layout import EULER, N_INPUT, POS, VEL, S, U
from sandbox.model.quadrotor import QuadrotorModel
from sandbox.model.rotations import rotation_zyx
from sandbox.options import SettingError, settings_class
from sandbox.scenario import Scenario

#: latency_steps = "auto": how many of the last observations are filtered again under a new k (2 s).
_REPLAY_PERIODS = 40


@settings_class
@dataclass(frozen=True)
class CompensationSettings:
    """Settings of the latency compensation; every field is checked when the object is built.

    Attributes
    ----------
    latency_steps : int or "auto"
        k, the delay in control periods between the controller returning an input and the
        plant applying it (>= 0; 0, the default, passes the state through unpredicted), told by
        the user; or "auto": identified from the flight, starting at 0 (LatencyIdentifier of
        sandbox/control/estimation.py, settings `latency_identification`; needs the Kalman
        estimator, whose rate innovation it weighs).
    substeps : int
        RK4 steps per control period of the prediction (>= 1).
    bias_observer : bool
        Estimate a vertical acceleration bias (m/s^2) and offset the thrust by it (module
        docstring).
    bias_gain : float
        Fraction (0, 1] of the innovation the estimate takes per control period (a time
        constant of about dt / bias_gain).
    bias_max_m_s2 : float
        Bound on each axis of d_hat (m/s^2): an innovation from a collision or a recovery cannot
        drive it past this.
    horizontal_observer : bool
        Estimate the planar acceleration bias as well and hand it to the inner controller's
        known-acceleration hook (the NMPC's; module docstring).
    horizontal_gain : float or None
        The gain of the planar axes, in (0, 1]; None: bias_gain. (The planar innovation carries
        the observed attitude's noise times g, 0.17 m/s^2 per degree.)
    vertical_bias : {"thrust", "model", "mass"}
        Where the vertical estimate is used (with bias_observer): "thrust": the thrust command
        the inner controller returns is offset by -m d_z / (cos phi cos theta), clipped to the
        thrust bounds (the inner controller plans with the nominal drone's whole thrust
        authority, part of which the offset then spends); "model": d_z is handed to the inner
        controller's known-acceleration hook with the planar estimate (the NMPC then plans the
        thrust the heavier or lighter plant needs, within its own bounds; no offset; needs the
        hook in the inner chain); "mass" (the measured configuration): d_z read as a mass scale
        s_hat that multiplies the inner controller's thrust, its planar part taken out of the
        hook's estimate (module docstring).
    bias_init : {"first", "zero"}
        "first": the first update takes the whole innovation; "zero": the estimate starts at 0
        and every update takes bias_gain of it.
    speed_backoff_m_s : float
        The inner controller plans with the planar speed bound reduced by this, m/s (>= 0, below
        the bound).
    tilt_backoff_rad : float
        The inner controller plans with the tilt bound reduced by this, rad (>= 0, below the
        bound).
    estimator : {"observer", "kalman"}
        "observer": the velocity-innovation observer on the observed state (the inner controller
        sees the observation); "kalman": the EKF of sandbox/control/estimation.py (the inner
        controller sees its estimate; the bias comes from it).
    kalman : KalmanSettings
        The EKF's noise model (a table of KalmanSettings' fields in from_dict).
    latency_identification : LatencyIdentificationSettings
        The candidates and the switching test of latency_steps = "auto" (a table in from_dict).
    """

    latency_steps: int | Literal["auto"] = 0
    substeps: int = 4
    bias_observer: bool = False
    bias_gain: float = 0.3
    bias_max_m_s2: float = 4.0
    horizontal_observer: bool = False
    horizontal_gain: float | None = None
    vertical_bias: Literal["thrust", "model", "mass"] = "thrust"
    bias_init: Literal["first", "zero"] = "first"
    speed_backoff_m_s: float = 0.0
    tilt_backoff_rad: float = 0.0
    estimator: Literal["observer", "kalman"] = "observer"
    kalman: KalmanSettings = field(default_factory=KalmanSettings)
    latency_identification: LatencyIdentificationSettings = field(default_factory=LatencyIdentificationSettings)

    def __post_init__(self) -> None:
        for name, low in (("latency_steps", 0), ("substeps", 1)):
            value = getattr(self, name)
            if name == "latency_steps" and value == "auto":
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                extra = ' or "auto"' if name == "latency_steps" else ""
                raise ValueError(f"CompensationSettings.{name} must be an integer >= {low}{extra}, got {value!r}")
        if self.latency_steps == "auto" and self.estimator != "kalman":
            raise ValueError(
                'CompensationSettings.latency_steps = "auto" weighs the Kalman filter\'s rate innovation: '
                'set estimator = "kalman" (or tell the delay as an integer)'
            )
        if not isinstance(self.latency_identification, LatencyIdentificationSettings):
            raise ValueError(
                "CompensationSettings.latency_identification must be a LatencyIdentificationSettings, "
                f"got {self.latency_identification!r}"
            )
        for name in ("bias_observer", "horizontal_observer"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"CompensationSettings.{name} must be true or false, got {getattr(self, name)!r}")
        if self.horizontal_gain is not None and (
            isinstance(self.horizontal_gain, bool)
            or not (isinstance(self.horizontal_gain, (int, float)) and 0 < self.horizontal_gain <= 1)
        ):
            raise ValueError(
                f"CompensationSettings.horizontal_gain must be a number in (0, 1] or None, got {self.horizontal_gain!r}"
            )
        from sandbox.options import check_choice

        check_choice(self.bias_init, ("first", "zero"), "CompensationSettings.bias_init")
        check_choice(self.vertical_bias, ("thrust", "model", "mass"), "CompensationSettings.vertical_bias")
        check_choice(self.estimator, ("observer", "kalman"), "CompensationSettings.estimator")
        if not isinstance(self.kalman, KalmanSettings):
            raise ValueError(f"CompensationSettings.kalman must be a KalmanSettings, got {self.kalman!r}")
        for name in ("speed_backoff_m_s", "tilt_backoff_rad"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and 0 <= value < math.inf):
                raise ValueError(f"CompensationSettings.{name} must be a finite number >= 0, got {value!r}")
        if isinstance(self.bias_gain, bool) or not (
            isinstance(self.bias_gain, (int, float)) and 0 < self.bias_gain <= 1
        ):
            raise ValueError(f"CompensationSettings.bias_gain must be a number in (0, 1], got {self.bias_gain!r}")
        if isinstance(self.bias_max_m_s2, bool) or not (
            isinstance(self.bias_max_m_s2, (int, float)) and 0 < self.bias_max_m_s2 < math.inf
        ):
            raise ValueError(
                f"CompensationSettings.bias_max_m_s2 must be a finite number > 0, got {self.bias_max_m_s2!r}"
            )

    @classmethod
    def measured(cls, latency_steps: int | Literal["auto"] = 0) -> CompensationSettings:
        """The configuration measured on the robustness matrices (docs/robustness.md, "Remedies,
        third round", "Fourth round" and "Fifth round"): the EKF with its default noise model,
        both bias estimates, the vertical one read as a mass scale (vertical_bias = "mass"), a
        0.05 m/s speed back-off; latency_steps is the platform's measured delay in control
        periods, or "auto" to identify it from the flight."""
        return cls(
            latency_steps=latency_steps,
            bias_observer=True,
            horizontal_observer=True,
            vertical_bias="mass",
            speed_backoff_m_s=0.05,
            estimator="kalman",
        )

    @classmethod
    def from_dict(cls, table: dict[str, Any] | None) -> CompensationSettings:
        """Build from a TOML-like table; unknown keys raise ValueError listing the known ones."""
        from sandbox.options import check_known_keys

        table = check_known_keys(table, (f.name for f in fields(cls)), "compensation setting")
        for key, inner in (("kalman", KalmanSettings), ("latency_identification", LatencyIdentificationSettings)):
            if key in table and not isinstance(table[key], inner):
                if not isinstance(table[key], dict):
                    raise SettingError(
                        f"CompensationSettings.{key} must be a table of {inner.__name__} fields "
                        f"([...compensation.{key}]), got {table[key]!r}"
                    )
                table[key] = inner.from_dict(table[key])
        return cls(**table)


class DelayPredictor:
    """The k-step prediction through the shared model with the inputs sent but not yet applied.

    Parameters
    ----------
    model : QuadrotorModel
        The controllers' (nominal) model.
    dt_s : float
        The control period, s: each pending input is held for dt_s.
    latency_steps : int
        k, the number of pending inputs.
    substeps : int
        RK4 steps per period.
    """

    def __init__(self, model: QuadrotorModel, dt_s: float, latency_steps: int, substeps: int = 4):
        self.model, self.dt_s, self.k, self.substeps = model, float(dt_s), int(latency_steps), int(substeps)
        self.pending: deque[np.ndarray] = deque([model.hover_input()] * self.k, maxlen=max(self.k, 1))

    def set_pending(self, inputs: list[np.ndarray]) -> None:
        """A new delay: k = len(inputs), the inputs sent but not yet applied (oldest first)."""
        self.k = len(inputs)
        self.pending = deque((np.array(u, dtype=float) for u in inputs), maxlen=max(self.k, 1))

    def predict(self, x: np.ndarray, bias_m_s2: Any = 0.0) -> np.ndarray:
        """The state k periods after x under the pending inputs (oldest first), with a constant
        acceleration bias (m/s^2, world frame: a number for z alone, or (x, y, z)) added to the
        model's."""
        x = np.array(x, dtype=float)
        for u in list(self.pending)[: self.k]:
            x = self.step(x, u, bias_m_s2)
        return x

    def step(self, x: np.ndarray, u: np.ndarray, bias_m_s2: Any = 0.0) -> np.ndarray:
        """One control period of the model under u held, plus the bias (exact: position and
        velocity feed back into nothing in the model)."""
        h = self.dt_s / self.substeps
        for _ in range(self.substeps):
            x = self.model.step_rk4(x, u, h)
        bias = np.asarray(bias_m_s2, dtype=float)
        if bias.ndim == 0:
            bias = np.array([0.0, 0.0, float(bias)])
        if np.any(bias):
            x = np.array(x)
            x[POS] += 0.5 * bias * self.dt_s**2
            x[VEL] += bias * self.dt_s
        return x

    @property
    def landing(self) -> np.ndarray:
        """The input the plant applies in the coming period (the oldest pending one, before the
        input returned this period is `sent`)."""
        return self.pending[0]

    def sent(self, u: np.ndarray) -> None:
        """Record the input just returned to the plant (it lands k periods from now)."""
        if self.k > 0:
            self.pending.append(np.array(u, dtype=float))


class LatencyCompensation:
    """Any controller, given the state predicted k periods ahead (the Controller protocol).

    Parameters
    ----------
    inner
        The controller to wrap (bare, or behind the safety layer: the layer then judges the
        predicted state, the one its recovery input will land on).
    settings : CompensationSettings, optional
        k and the prediction's resolution.
    """

    def __init__(self, inner: Any, settings: CompensationSettings | None = None):
        self.inner = inner
        self.settings = settings or CompensationSettings()
        self.name = f"comp-{getattr(inner, 'name', type(inner).__name__)}"
        self.info = ControllerInfo()

    def reset(self, scenario: Scenario) -> None:
        params = scenario.params
        s = self.settings
        self.hook = None
        if s.horizontal_observer or self._vertical_in_model:
            self.hook = self._acceleration_hook()
            if not self.hook.settings.known_acceleration:
                self.hook.settings = dataclasses.replace(self.hook.settings, known_acceleration=True)
        self.inner.reset(self._backed_off(scenario))
        auto = s.latency_steps == "auto"
        self.predictor = DelayPredictor(
            QuadrotorModel(params.drone),
            params.sim.control_period_s,
            0 if auto else int(s.latency_steps),
            self.settings.substeps,
        )
        self.identifier = (
            LatencyIdentifier(
                s.latency_identification,
                params.sim.control_period_s,
                params.drone.inertia_kg_m2,
                self.predictor.model.hover_input(),
            )
            if auto
            else None
        )
        self.mass_kg = params.drone.mass_kg
        self._axes = np.array([s.horizontal_observer, s.horizontal_observer, s.bias_observer])  # x, y, z estimated
        self.fz_bounds = (float(params.u_lower()[U.FZ]), float(params.u_upper()[U.FZ]))
        self.bias = np.zeros(3)  # the estimate d_hat (x, y, z), m/s^2, world frame (the axes in use)
        self.kalman = (
            KalmanEstimator(
                self.predictor.model, self.predictor.dt_s, s.kalman, s.substeps, bias_max_m_s2=s.bias_max_m_s2
            )
            if s.estimator == "kalman"
            else None
        )
        self.n_updates = 0
        self.thrust_scale = 1.0  # vertical_bias = "mass": s_hat, the factor on the inner controller's thrust
        self.nonfinite_predictions = 0
        self.nonfinite_inputs = 0  # periods whose inner input was not finite (hover sent, a fallback)
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # (observed state, input it flew)
        # auto: the last observations and the inputs sent, to filter them again under a new k
        n_replay = _REPLAY_PERIODS
        self._observed: deque[np.ndarray] = deque(maxlen=n_replay)
        k_max = s.latency_identification.max_steps
        self._sent_log: deque[np.ndarray] = deque(
            [self.predictor.model.hover_input()] * (k_max + 1), maxlen=n_replay + k_max + 1
        )
        self.info = ControllerInfo()

    @property
    def _vertical_in_model(self) -> bool:
        """The vertical estimate goes to the inner controller's model (not to the thrust)."""
        return self.settings.bias_observer and self.settings.vertical_bias == "model"

    @property
    def bias_m_s2(self) -> float:
        """The vertical estimate, m/s^2 (world z)."""
        return float(self.bias[2])

    @property
    def horizontal_bias_m_s2(self) -> np.ndarray:
        """The planar estimate (x, y), m/s^2."""
        return self.bias[:2].copy()

    def _acceleration_hook(self) -> Any:
        """The first controller of the inner chain with a known-acceleration hook (the NMPC)."""
        chain, c = [], self.inner
        while c is not None:
            chain.append(getattr(c, "name", type(c).__name__))
            if hasattr(c, "known_acceleration_m_s2") and hasattr(getattr(c, "settings", None), "known_acceleration"):
                return c
            c = getattr(c, "inner", None)
        if self.settings.horizontal_observer:
            asking, fix = "horizontal_observer needs", "compensation.horizontal_observer = false"
        else:
            asking, fix = 'vertical_bias = "model" needs', 'compensation.vertical_bias = "thrust"'
        raise ValueError(
            f"{self.name}: {asking} a controller with a known-acceleration hook (the NMPC) "
            f"in its chain ({' -> '.join(chain)} has none): set {fix}"
        )

    def _backed_off(self, scenario: Scenario) -> Scenario:
        """The scenario with the speed and tilt bounds the inner controller plans with."""
        s = self.settings
        if not (s.speed_backoff_m_s or s.tilt_backoff_rad):
            return scenario
        b = scenario.params.bounds
        for name, margin, bound in (
            ("speed_backoff_m_s", s.speed_backoff_m_s, b.vxy_m_s),
            ("tilt_backoff_rad", s.tilt_backoff_rad, b.tilt_rad),
        ):
            if margin >= bound:
                raise ValueError(
                    f"CompensationSettings.{name} = {margin:g} leaves no bound (the scenario's: {bound:g})"
                )
        tight = dataclasses.replace(
            b, vxy_m_s=b.vxy_m_s - s.speed_backoff_m_s, tilt_rad=b.tilt_rad - s.tilt_backoff_rad
        )
        return dataclasses.replace(scenario, params=dataclasses.replace(scenario.params, bounds=tight))

    def _thrust_scale(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """vertical_bias = "mass": the vertical estimate read as a mass scale s_hat. The bias was
        measured with the thrust f the plant flew: d_z = f_z (1 / s - 1) / m (f_z = f cos phi cos
        theta, its world-z part), so s_hat = f_z / (f_z + m d_z), exact at any thrust. Returns
        s_hat (clipped to [0.5, 2]) and the acceleration the mass error gives at that input,
        f R e3 (1 / s_hat - 1) / m (world, m/s^2): the part of the bias estimate the scaled
        thrust removes."""
        f = float(self._last[1][U.FZ]) if self._last is not None else self.predictor.model.drone.hover_thrust_n
        R = rotation_zyx(float(x[S.PHI]), float(x[S.THETA]), float(x[S.PSI]))
        f_z = max(f * R[2, 2], 0.25 * self.predictor.model.drone.hover_thrust_n)
        denominator = f_z + self.mass_kg * self.bias_m_s2
        scale = min(max(f_z / denominator, 0.5), 2.0) if denominator > 0 else 2.0
        return scale, f * R[:, 2] * (1.0 / scale - 1.0) / self.mass_kg

    def _update_bias(self, x: np.ndarray) -> None:
        """The disturbance observer's step: the innovation of the last period's velocity prediction
        on the estimated axes (z with bias_observer, x and y with horizontal_observer)."""
        if self._last is None:
            return
        x_prev, u_prev = self._last
        v_pred = self.predictor.step(x_prev, u_prev, self.bias)[VEL]
        s = self.settings
        innovation = (x[VEL] - v_pred) / self.predictor.dt_s
        axes = np.array([s.horizontal_observer, s.horizontal_observer, s.bias_observer])
        if not np.all(np.isfinite(innovation)):
            return
        h_gain = s.bias_gain if s.horizontal_gain is None else s.horizontal_gain
        gain = np.array([h_gain, h_gain, s.bias_gain])
        if self.n_updates == 0 and s.bias_init == "first":
            gain = np.ones(3)
        self.bias = np.where(axes, np.clip(self.bias + gain * innovation, -s.bias_max_m_s2, s.bias_max_m_s2), 0.0)
        self.n_updates += 1

    def _refilter(self, x: np.ndarray) -> np.ndarray:
        """The filter's estimate had its predictions made with the inputs of the wrong delay: filter
        the last observations again (up to _REPLAY_PERIODS, from the first when the flight is that
        young: then exactly what the filter would have given had it known k) with the inputs of
        the new k; returns the estimate at x, the newest."""
        assert self.kalman is not None and self.identifier is not None
        observed, k = list(self._observed), self.identifier.k
        m = len(observed)
        self.kalman.initialise(observed[0])
        for i in range(1, m):
            self.kalman.update(observed[i], self._sent_log[-(m - i + k)])
        return self.kalman.state

    def act(self, obs: Observation) -> np.ndarray:
        s = self.settings
        x = np.asarray(obs.state, dtype=float)
        if self.identifier is not None:
            self._observed.append(x)
        axes = self._axes
        if self.kalman is not None:
            x_est = self.kalman.update(x, None if self._last is None else self._last[1])
            if self.identifier is not None and self._last is not None and self.kalman.rate_innovation is not None:
                assert self.kalman.z is not None and self.kalman.rate_whitener is not None
                if self.identifier.update(self.kalman.rate_innovation, self.kalman.rate_whitener, self.kalman.z[EULER]):
                    x_est = self._refilter(x)
                    self.predictor.set_pending(self.identifier.pending())
            model_bias = self.kalman.bias_m_s2  # what the plant will do: every axis, used or not
            self.bias = np.where(axes, model_bias, 0.0)
        else:
            if s.bias_observer or s.horizontal_observer:
                self._update_bias(x)
            x_est, model_bias = x, self.bias
        thrust_scale = self._thrust_scale(x_est) if (s.bias_observer and s.vertical_bias == "mass") else None
        self.thrust_scale = 1.0 if thrust_scale is None else thrust_scale[0]
        if self.hook is not None:
            known = np.array([self.bias[0], self.bias[1], self.bias[2] if self._vertical_in_model else 0.0])
            if thrust_scale is not None:
                known -= np.where(self._axes, thrust_scale[1], 0.0)
                known[2] = 0.0
            self.hook.known_acceleration_m_s2 = known
        k = self.predictor.k
        x_hat = self.predictor.predict(x_est, model_bias) if k > 0 else x_est
        if not all_finite(x_hat):  # a tumbling drone overflows the RK4: give the observed state
            self.nonfinite_predictions += 1
            x_hat = x_est
        inner_obs = Observation(t_s=obs.t_s, state=x_hat, distances_m=obs.distances_m, heat=obs.heat)
        u = np.array(self.inner.act(inner_obs), dtype=float)
        if u.shape != (N_INPUT,):
            raise ValueError(
                f"{self.name}: the inner controller returned an input of shape {u.shape}, not ({N_INPUT},)"
            )
        finite = all_finite(u)
        if thrust_scale is not None and finite:
            low, high = self.fz_bounds
            u[U.FZ] = min(max(thrust_scale[0] * float(u[U.FZ]), low), high)
        if s.bias_observer and s.vertical_bias == "thrust" and finite:
            tilt_cos = max(math.cos(x_hat[S.PHI]) * math.cos(x_hat[S.THETA]), 0.5)  # 60 deg: no blow-up
            low, high = self.fz_bounds
            u[U.FZ] = min(max(float(u[U.FZ]) - self.mass_kg * self.bias_m_s2 / tilt_cos, low), high)
        if not finite:  # the plant cannot fly a non-finite input: hover thrust, level torques, flagged
            # as a fallback below (a run of them is the verdict's fallback cascade, never a success)
            self.nonfinite_inputs += 1
            sent = np.zeros(N_INPUT)
            sent[U.FZ] = self.predictor.model.drone.hover_thrust_n
            u = sent.copy()
        else:
            sent = u
        # the input the plant flies in the coming period: the oldest pending one (k > 0), or this one
        self._last = (x, self.predictor.landing if k > 0 else sent)
        self.predictor.sent(sent)
        if self.identifier is not None:
            self.identifier.sent(sent)
            self._sent_log.append(np.array(sent, dtype=float))
        inner_info = getattr(self.inner, "info", ControllerInfo())
        extra = dict(inner_info.extra)
        extra["comp_latency_steps"] = k  # told, or identified so far (auto)
        if self.identifier is not None:
            extra["comp_latency_switches"] = len(self.identifier.switches)
        shift = x_hat[POS] - x[POS]
        extra["comp_shift_m"] = math.sqrt(float(shift @ shift))
        extra["comp_bias_m_s2"] = self.bias_m_s2
        extra["comp_thrust_scale"] = self.thrust_scale
        extra["comp_bias_x_m_s2"], extra["comp_bias_y_m_s2"] = float(self.bias[0]), float(self.bias[1])
        extra["comp_nonfinite_predictions"] = self.nonfinite_predictions
        extra["comp_nonfinite_inputs"] = self.nonfinite_inputs
        if self.kalman is not None:
            extra["comp_kalman_rejected"] = self.kalman.n_rejected
        self.info = ControllerInfo(
            solve_time_s=inner_info.solve_time_s,
            status=inner_info.status,
            fallback=inner_info.fallback or not finite,
            extra=extra,
        )
        return u


__all__ = ["CompensationSettings", "DelayPredictor", "LatencyCompensation"]
