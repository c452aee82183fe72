"""A seeded generator of parameter changes: each is refused by name, or flies finite and honestly.

Every numeric field of every params dataclass (found with `dataclasses.fields`, so a field added
later is covered without editing this file) is set to values across decades (1e-300 ... 1e300
times its default), 0 and negatives; a tuple field is scaled whole and one entry at a time, an
interval is swapped, collapsed and thinned. Where the scan crosses from accepted to refused, a
bisection finds the boundary and both of its sides are cases ("just past a physical limit").
Pairs that are only wrong together (min > max, sensor range < d_min, thrust bounds around m g,
a drone lighter than its inertia allows) and seeded random pairs of fields come on top, with
values a real user could mean (a 0.25 kg or a 5 kg drone, Mars and Moon gravity, the paper's
rate factor) that must keep flying.

Each case ends in exactly one of:

(a) refused when the params are built (`sandbox.params.override` on the scenario's params, which
    is what a scenario's [params] and `recon run --set` use): a ValueError (InvalidParameter or
    ParameterConflict) whose message names the key and the range it must keep; or
(b) a 2 s headless closed loop of the scenario's default controller whose states and inputs stay
    finite and whose verdict reads FAILED if the drone touched anything or left the floor's side.

The CLI test drives a seeded sample of the refused cases through `sandbox.cli.main` in-process:
one `recon: error:` line naming the key, exit status 2, nothing written. Docs: docs/model.md,
"Parameter ranges".
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import random
import re
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
import pytest

from sandbox.params import InvalidParameter, ParameterConflict, Params, override
from sandbox.scenario import load_scenario

SCENARIO = "conglomerate"
SEED = 20261215
FLIGHT_S = 2.0
#: decades a numeric field is scaled by (times its default; the value itself for a zero default)
DECADES = (1e-300, 1e-30, 1e-12, 1e-6, 1e-3, 0.1, 0.5, 2.0, 10.0, 1e3, 1e6, 1e12, 1e30, 1e300)
#: a refusal's message states a range: one of these words
RANGE_WORDS = re.compile(r"must (be|exceed|not exceed|lie)|needs|at (most|least)|in [\[(]|outside \S+ \[")
#: how many accepted random cases fly (on top of every boundary and plausible case)
RANDOM_FLIGHTS = 4
#: how many refused cases go through the CLI
CLI_CASES = 16


@dataclass(frozen=True)
class Case:
    """One change of the scenario's params: 'section.field' -> value, and where it comes from."""

    changes: tuple[tuple[str, Any], ...]
    origin: str

    @property
    def keys(self) -> list[str]:
        return [k for k, _ in self.changes]

    @property
    def label(self) -> str:
        return ", ".join(f"{k}={_text(v)}" for k, v in self.changes) + f" [{self.origin}]"


def _text(value: Any) -> str:
    """The value as `--set` reads it (TOML): floats by repr, tuples as lists."""
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_text(v) for v in value) + "]"
    return repr(value)


@cache
def base() -> Params:
    return load_scenario(SCENARIO).params


def numeric_fields(params: Params) -> list[tuple[str, Any]]:
    """(key, current value) of every field holding a number, an optional number or numbers."""
    out = []
    for sec in dataclasses.fields(params):
        part = getattr(params, sec.name)
        for f in dataclasses.fields(part):
            value = getattr(part, f.name)
            numbers = value if isinstance(value, tuple) else (value,)
            if all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in numbers):
                out.append((f"{sec.name}.{f.name}", value))
    return out


def reference(params: Params, key: str, value: Any) -> Any:
    """What an unset (None) field means, so that it can be scaled."""
    if value is not None:
        return value
    return {
        "drone.rotor_thrust_max_n": params.drone.rotor_max_n(),
        "bounds.thrust_max_n": 2 * params.drone.hover_thrust_n,
    }[key]


def scale(value: float, factor: float, like: Any) -> float | int | None:
    """`value` times `factor` (the factor itself for a zero value), an int for an int field."""
    out = value * factor if value != 0 else factor
    if isinstance(like, int) and not isinstance(like, bool):
        return int(out) if math.isfinite(out) and abs(out) < 1e15 and float(out).is_integer() else None
    return float(out)


def refusal(changes: dict[str, Any]) -> Exception | None:
    """The error `override` raises for these changes of the scenario's params, or None."""
    try:
        override(base(), changes)
    except (ValueError, TypeError) as exc:
        return exc
    return None


def _scalar_scan(key: str, ref: float, like: Any) -> list[Case]:
    """The decades, 0 and negatives, and both sides of every accepted/refused boundary."""
    cases, marks = [], []
    for factor in DECADES:
        v = scale(ref, factor, like)
        if v is not None:
            cases.append(Case(((key, v),), f"decade {factor:g}"))
            marks.append((factor, refusal({key: v}) is None))
    for v in {
        scale(ref, 0.0, like) if ref != 0 else 0,
        scale(ref, -1.0, like),
        -1e-300 if isinstance(like, float) else -1,
    }:
        if v is not None:
            cases.append(Case(((key, v),), "zero or negative"))
    if isinstance(like, int) and not isinstance(like, bool):
        return cases
    for (f0, ok0), (f1, ok1) in itertools.pairwise(marks):
        if ok0 == ok1:
            continue
        lo, hi = f0, f1  # in log space, until the two sides are 1e-9 apart
        for _ in range(200):
            mid = math.sqrt(lo * hi)
            if not lo < mid < hi or hi / lo < 1 + 1e-9:
                break
            if (refusal({key: scale(ref, mid, like)}) is None) == ok0:
                lo = mid
            else:
                hi = mid
        cases += [Case(((key, scale(ref, f, like)),), f"boundary, {side}") for f, side in ((lo, "lo"), (hi, "hi"))]
    return cases


def _tuple_scan(key: str, value: tuple, rng: random.Random) -> list[Case]:
    """A tuple scaled whole and one entry at a time; an interval swapped, collapsed, thinned."""
    cases = []
    for factor in DECADES + (0.0, -1.0):
        cases.append(Case(((key, tuple(scale(v, factor, 1.0) for v in value)),), f"all x {factor:g}"))
        i = rng.randrange(len(value))
        one = tuple(scale(v, factor, 1.0) if j == i else float(v) for j, v in enumerate(value))
        cases.append(Case(((key, one),), f"entry {i} x {factor:g}"))
    cases.append(Case(((key, ()),), "empty"))
    if len(value) == 2:
        lo, hi = map(float, value)
        cases.append(Case(((key, (hi, lo)),), "swapped"))
        cases.append(Case(((key, (lo, lo)),), "collapsed"))
        for factor in (1e-12, 1e-3, 0.01, 0.1):
            cases.append(Case(((key, (lo, lo + factor * (hi - lo))),), f"thinned to {factor:g}"))
    return cases


def _pairs(p: Params) -> list[Case]:
    """Pairs only wrong together, and pairs a real user could mean (these must fly)."""
    d = p.drone
    m_g = d.hover_thrust_n
    j = d.inertia_kg_m2

    def inertia(k: float) -> tuple[float, ...]:
        return tuple(v * k for v in j)

    wrong = [
        (("heat.sigma_min_m", 3.0), ("heat.sigma_max_m", 2.0)),
        (("bounds.d_min_m", 2.0), ("sensors.max_range_m", 1.5)),
        (("bounds.d_min_m", 0.4), ("sensors.max_range_m", 0.4)),
        (("bounds.thrust_max_n", m_g * 0.999), ("bounds.thrust_min_n", 0.0)),
        (("bounds.thrust_min_n", m_g * 1.001), ("bounds.thrust_max_n", 3 * m_g)),
        (("drone.rotor_thrust_max_n", m_g / 4 * 0.999), ("bounds.thrust_max_n", 2 * m_g)),
        (("bounds.thrust_min_n", 5.0), ("bounds.thrust_max_n", 4.0)),
        (("drone.mass_kg", 0.05), ("drone.arm_m", 0.1)),
        (("drone.arm_m", 0.05), ("drone.rotor_radius_m", 0.1)),
        (("drone.mass_kg", 1e-308), ("drone.inertia_kg_m2", inertia(1e-3))),
        (("bounds.z_m", (1.5, 1.52)), ("bounds.vz_m_s", 1.0)),
        (("sim.control_period_s", 5.0), ("sim.physics_hz", 240.0)),
        (("heat.rate_factor", 100.0), ("sim.control_period_s", 0.05)),
        (("heat.gaussian_normalised", True), ("heat.sigma_min_m", 1e-3)),
        (("bounds.tilt_rad", math.pi / 2), ("bounds.vxy_m_s", 1.0)),
        (("drone.gravity_m_s2", 1e6), ("drone.mass_kg", 1.0)),
    ]
    plausible = [
        (("drone.mass_kg", 0.25),),
        (("drone.mass_kg", 5.0),),
        (("drone.mass_kg", 5.0), ("drone.inertia_kg_m2", inertia(5.0 / d.mass_kg))),
        (("drone.mass_kg", 0.25), ("drone.inertia_kg_m2", inertia(0.25 / d.mass_kg))),
        (("drone.gravity_m_s2", 3.71),),
        (("drone.gravity_m_s2", 1.62),),
        (("heat.rate_factor", 1.0),),
        (("heat.rate_factor", 1.0), ("heat.gaussian_normalised", True)),
        (("bounds.vxy_m_s", 0.6),),
        (("bounds.z_m", (1.0, 3.0)), ("bounds.vz_m_s", 0.3)),
        (("bounds.tilt_rad", 0.3),),
        (("sim.physics_hz", 480.0), ("sim.control_period_s", 0.025)),
        (("sensors.angles_rad", tuple(np.linspace(0, 2 * np.pi, 16, endpoint=False))),),
        (("drone.arm_m", 0.15), ("drone.rotor_radius_m", 0.0635)),
    ]
    return [Case(c, "wrong together") for c in wrong] + [Case(c, "plausible") for c in plausible]


def _random_pairs(fields: list[tuple[str, Any]], rng: random.Random, n: int) -> list[Case]:
    """Two fields at once, each scaled by a random decade (seeded)."""
    out = []
    scalars = [(k, v) for k, v in fields if not isinstance(v, tuple)]
    for _ in range(n):
        (k1, v1), (k2, v2) = rng.sample(scalars, 2)
        vals = []
        for k, v in ((k1, v1), (k2, v2)):
            ref = reference(base(), k, v)
            vals.append(scale(ref, rng.choice(DECADES + (1.0, 1.0, 1.0)), v if v is not None else 1.0))
        if None not in vals:
            out.append(Case(((k1, vals[0]), (k2, vals[1])), "random pair"))
    return out


@cache
def cases() -> tuple[Case, ...]:
    rng = random.Random(SEED)
    fields = numeric_fields(base())
    out: list[Case] = []
    for key, value in fields:
        if isinstance(value, tuple):
            out += _tuple_scan(key, value, rng)
        else:
            out += _scalar_scan(key, reference(base(), key, value), value if value is not None else 1.0)
    out += _pairs(base())
    out += _random_pairs(fields, rng, 60)
    return tuple(dict.fromkeys(out))  # the same change from two routes is one case


@cache
def verdicts() -> dict[Case, Exception | None]:
    return {c: refusal(dict(c.changes)) for c in cases()}


def refused() -> list[Case]:
    return [c for c, e in verdicts().items() if e is not None]


def accepted() -> list[Case]:
    return [c for c, e in verdicts().items() if e is None]


# --- (a): refused by name -------------------------------------------------------------------
#: fields every finite value of which is valid, so that only their emptiness or NaN is refused
ANY_FINITE_VALUE = {"sensors.angles_rad": "any angle is a direction"}


def test_the_generator_covers_every_numeric_field_and_both_outcomes():
    """Every numeric field of every params section has accepted cases and refused ones."""
    keys = {k for k, _ in numeric_fields(base())}
    assert {"drone.mass_kg", "bounds.z_m", "heat.rate_factor", "sensors.max_range_m", "sim.physics_hz"} <= keys
    for key in keys:
        mine = [c for c in cases() if c.keys == [key]]
        numbers = [c for c in mine if c.changes[0][1] != ()]
        assert any(verdicts()[c] is None for c in mine), f"{key}: no accepted case"
        assert any(verdicts()[c] is not None for c in numbers) or key in ANY_FINITE_VALUE, f"{key}: no refused case"
    assert len(refused()) > 200 and len(accepted()) > 200


def test_every_refusal_is_a_value_error_naming_the_key_and_its_range():
    bad = []
    for case in refused():
        exc = verdicts()[case]
        msg = str(exc)
        if not isinstance(exc, (InvalidParameter, ParameterConflict, TypeError)):
            # TypeError: the type check's, for a tuple of the wrong length (the CLI prints it as
            # one line like the others)
            bad.append(f"{case.label}: {type(exc).__name__}: {msg}")
        elif not any(k in msg for k in case.keys):
            bad.append(f"{case.label}: the message names none of {case.keys}: {msg}")
        elif not RANGE_WORDS.search(msg):
            bad.append(f"{case.label}: the message states no range: {msg}")
        elif "\n" in msg:
            bad.append(f"{case.label}: a message of several lines: {msg!r}")
    assert not bad, f"{len(bad)} of {len(refused())} refusals:\n" + "\n".join(bad[:20])


def test_pairs_wrong_together_are_refused_and_plausible_ones_accepted():
    for case in _pairs(base()):
        exc = verdicts()[case]
        if case.origin == "wrong together":
            assert exc is not None, f"accepted: {case.label}"
        else:
            assert exc is None, f"a value a user could mean is refused: {case.label}: {exc}"


def test_the_brief_s_examples_are_refused_with_the_field_and_the_range():
    examples = {
        "drone.mass_kg": 1e-308,
        "drone.inertia_kg_m2": (1e-12, 1e-12, 1e-12),
        "drone.arm_m": 1e-9,
        "drone.gravity_m_s2": 1e6,
        "bounds.tilt_rad": 2.0,
        "heat.rate_factor": 1e3,
        "sensors.max_range_m": 0.3,
        "bounds.z_m": (1.5, 1.501),
    }
    for key, value in examples.items():
        exc = refusal({key: value})
        assert isinstance(exc, ValueError) and key in str(exc) and RANGE_WORDS.search(str(exc)), (key, exc)
    assert "drone.mass_kg must be at least 0.19 kg" in str(refusal({"drone.mass_kg": 1e-308}))


# --- (b): flies finite, honestly ---------------------------------------------------------------
def extremes() -> list[Case]:
    """Per scalar field, its smallest and largest accepted single-field values (a range open on
    one side has no boundary there: its extreme decade flies instead)."""
    out = []
    for key, _ in numeric_fields(base()):
        mine = [c for c in accepted() if c.keys == [key] and not isinstance(c.changes[0][1], tuple)]
        if mine:
            values = sorted(mine, key=lambda c: c.changes[0][1])
            out += [values[0], values[-1]]
    return out


def flight_cases() -> list[Case]:
    """Every accepted boundary side, extreme and plausible case, and a seeded sample of the other
    accepted ones."""
    pool = accepted()
    chosen = [c for c in pool if c.origin.startswith("boundary") or c.origin == "plausible"]
    chosen += [c for c in extremes() if c not in chosen]
    rest = [c for c in pool if c not in chosen]
    return chosen + random.Random(SEED + 1).sample(rest, min(RANDOM_FLIGHTS, len(rest)))


#: Accepted changes whose flight is refused later, by a controller's own setting, with a message
#: that names that setting but not the parameter: key -> (what the message says, why it is here).
KNOWN_DEFECTS = {
    "bounds.vxy_m_s": (
        "CompensationSettings.speed_backoff_m_s",
        (
            "below 0.05 m/s the default controller's compensation layer (sandbox/control/compensation.py) "
            "refuses the scenario's speed bound when it is reset, without naming bounds.vxy_m_s"
        ),
    ),
}


def fly(case: Case):
    from sandbox.control.registry import default_controller_name, make_controller, scenario_settings
    from sandbox.loop import run
    from sandbox.verdict import attach_verdict

    scenario = load_scenario(SCENARIO, dict(case.changes))
    name = default_controller_name(scenario.controller)
    controller = make_controller(name, scenario_settings(scenario.controller, name))
    data = run(scenario, controller, FLIGHT_S)
    return data, attach_verdict(data)


@pytest.mark.slow
def test_accepted_changes_fly_finite_and_the_verdict_is_honest():
    """~50 flights of 2 s (boundary sides, plausible values, a random sample): finite states and
    inputs, and a contact or a dive below the floor never reads OK."""
    from sandbox.scenario import ScenarioError

    bad, failed, known = [], 0, []
    for case in flight_cases():
        try:
            data, verdict = fly(case)
        except ScenarioError as exc:  # (a) after all: the POIs against the params (xi0 > xi_max)
            if not (any(k in str(exc) for k in case.keys) and RANGE_WORDS.search(str(exc))):
                bad.append(f"{case.label}: the scenario's refusal names no key or range: {exc}")
            continue
        except Exception as exc:  # noqa: BLE001 (the third outcome: accepted, yet no flight)
            reason = next((r for k, r in KNOWN_DEFECTS.items() if k in case.keys and r[0] in str(exc)), None)
            (known if reason else bad).append(f"{case.label}: {type(exc).__name__}: {exc}")
            continue
        flown = slice(0, len(data.t_s) - 1)  # the last row holds the final state, no input
        if not (np.isfinite(data.state).all() and np.isfinite(data.u_applied[flown]).all()):
            bad.append(f"{case.label}: non-finite states or inputs (verdict {verdict.label})")
        elif verdict.ok and (data.contact.any() or (data.state[:, 2] < 0).any()):
            bad.append(f"{case.label}: contact or below the floor, yet the verdict reads OK")
        failed += not verdict.ok
    assert not bad, f"{len(bad)} of {len(flight_cases())} flights:\n" + "\n".join(bad)
    # a known defect that stops showing is fixed: remove it from KNOWN_DEFECTS
    seen = {k for k in KNOWN_DEFECTS if any(line.startswith(f"{k}=") for line in known)}
    assert seen == {k for k in KNOWN_DEFECTS if any(c.keys == [k] for c in flight_cases())}, known


# --- the CLI -----------------------------------------------------------------------------------
def cli_cases() -> list[Case]:
    pool = [c for c in refused() if len(c.changes) == 1]
    return random.Random(SEED + 2).sample(pool, min(CLI_CASES, len(pool)))


@pytest.mark.parametrize("case", cli_cases(), ids=lambda c: c.label[:60])
def test_the_cli_prints_one_line_naming_the_key_and_exits_2(case, tmp_path, capsys):
    from sandbox.cli import main
    from sandbox.cli.common import EXIT_USER_ERROR

    out = tmp_path / "out"
    sets = [a for k, v in case.changes for a in ("--set", f"{k}={_text(v)}")]
    status = main(["run", SCENARIO, *sets, "--duration", "1", "--no-figures", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith("recon: warning:")]
    assert status == EXIT_USER_ERROR, err
    assert len(lines) == 1 and lines[0].startswith("recon: error: "), err
    assert "Traceback" not in err
    assert case.keys[0] in lines[0] and RANGE_WORDS.search(lines[0]), lines[0]
    assert not out.exists()


# --- the LQR's settings ------------------------------------------------------------------------
BAD_NUMBERS = (math.nan, math.inf, -math.inf, -1.0, 0.0, 1e-300, 1e300, [1.0, 2.0], "a", True, None)


@pytest.mark.parametrize("value", BAD_NUMBERS, ids=repr)
def test_lqr_weights_refuse_bad_values_naming_the_field(value):
    from sandbox.control.lqr import LQRWeights

    for f in dataclasses.fields(LQRWeights):
        with pytest.raises(ValueError, match=rf"LQRWeights\.{f.name} must be"):
            LQRWeights(**{f.name: value})


def test_lqr_weights_at_the_corners_of_their_range_give_a_finite_stabilising_gain():
    """Each weight at 1e-4 or 1e4, the others at the opposite corner (the widest ratio, 1e8)."""
    from sandbox.control.lqr import WEIGHT_RANGE, HoverLQR, LQRWeights

    p = base()
    names = [f.name for f in dataclasses.fields(LQRWeights)]
    for name, (one, rest) in itertools.product(names, [WEIGHT_RANGE, WEIGHT_RANGE[::-1]]):
        lqr = HoverLQR(p, LQRWeights(**{n: (one if n == name else rest) for n in names}))
        A, B = lqr.model.linearize(lqr.model.hover_state(), lqr.model.hover_input())
        Ad, Bd = lqr.model.discretize(A, B, p.sim.control_period_s, "zoh")
        assert np.isfinite(lqr.K).all(), name
        assert np.abs(np.linalg.eigvals(Ad - Bd @ lqr.K)).max() < 1.0, name


@pytest.mark.parametrize(
    "field, value",
    [
        *[(f, v) for f in ("speed_m_s", "tolerance_m", "accel_m_s2") for v in (math.nan, math.inf, -1.0, 0.0, "a")],
        ("loop_start", -1),
        ("loop_start", 1.5),
        ("loop", "yes"),
        ("weights", 3.0),
        ("waypoints_m", [[1.0, 2.0]]),
        ("waypoints_m", [[1.0, math.nan, 1.5]]),
        ("waypoints_m", []),
    ],
)
def test_waypoint_tracker_refuses_bad_settings_naming_the_field(field, value):
    from sandbox.control.lqr import WaypointTracker

    with pytest.raises(ValueError, match=rf"WaypointTracker\.{field} must be"):
        WaypointTracker(**{field: value})


@pytest.mark.parametrize("value", (math.nan, -0.5, 0.0, "far"), ids=repr)
def test_hover_lqr_refuses_a_bad_error_clip_naming_it(value):
    from sandbox.control.lqr import HoverLQR

    with pytest.raises(ValueError, match=r"HoverLQR\.max_pos_error_m must be"):
        HoverLQR(base(), max_pos_error_m=value)


def test_a_plant_may_be_overloaded_but_not_inconsistent():
    """validate(flyable=False), for a plant that differs from the model: a drone its rotors cannot
    lift is real (it falls, and the verdict says so); a drone lighter than its inertia allows is not."""
    heavy = dataclasses.replace(base().drone, mass_kg=3 * base().drone.mass_kg, rotor_thrust_max_n=6.29)
    plant = dataclasses.replace(base(), drone=heavy)
    assert plant.validate(flyable=False) is plant
    with pytest.raises(ParameterConflict, match=r"drone\.rotor_thrust_max_n leaves at most 25\.16 N"):
        plant.validate()
    feather = dataclasses.replace(plant, drone=dataclasses.replace(heavy, mass_kg=0.1))
    with pytest.raises(ParameterConflict, match=r"drone\.mass_kg must be at least 0\.19 kg"):
        feather.validate(flyable=False)


def test_a_scenario_may_set_both_clock_keys_together():
    """sim.physics_hz and sim.control_period_s are checked together once both apply: 1000 Hz with a
    20 ms period and 250 Hz with 40 ms load (each alone is not a multiple of the other default)."""
    from sandbox.scenario import ScenarioError, load_scenario

    for hz, period in ((1000, 0.02), (250, 0.04)):
        sc = load_scenario("conglomerate", {"sim.physics_hz": hz, "sim.control_period_s": period})
        assert (sc.params.sim.physics_hz, sc.params.sim.control_period_s) == (hz, period)
    with pytest.raises(ScenarioError, match=r"sim.control_period_s \(0.021\) must be a positive multiple"):
        load_scenario("conglomerate", {"sim.control_period_s": 0.021})
